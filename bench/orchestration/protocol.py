"""The pipe protocol between the process supervisor (processes.py) and its node processes.

``python -m bench.orchestration.child --node plant|controller`` and ``python -m
bench.recorder.recorder_child --node recorder`` (:data:`CHILD_MODULES`) run one node as an
OS process, without multiprocessing (so `python -m bench` is never re-executed). The children
import their modules at once; the parent then writes each one JSON line (spec, bus, log,
metadata); the child answers ``READY`` once its bus is open, runs until its main() returns or
stdin closes or says STOP, then writes ``REPORT <json>``; stopped before its configuration, it
exits quietly. On bad input (a SpecError: its bus does not open) it answers ``ERROR <message>``
and exits 1, and the parent raises the SpecError. SIGINT is ignored: stop goes through stdin."""

from __future__ import annotations

import dataclasses
import json
import signal
import sys
import threading
from collections.abc import Callable

from dbc.bus import BusConfig
from dbc.errors import SpecError
from dbc.node import Node
from dbc.protocol import ERROR, READY, REPORT, STOP

CHILD_MODULES = {"plant": "bench.orchestration.child",
                 "controller": "bench.orchestration.child",
                 "recorder": "bench.recorder.recorder_child"}


# ---- parent side -------------------------------------------------------------------------------

def child_command(role: str) -> list[str]:
    """The argv of the node process of ``role``."""
    return [sys.executable, "-m", CHILD_MODULES[role], "--node", role]


def encode_conf(spec, bus: BusConfig, log: str | None, metadata: dict) -> str:
    """The JSON line the parent writes first (``spec``: a BenchSpec)."""
    return json.dumps({"spec": dataclasses.asdict(spec),
                       "bus": {"interface": bus.interface, "channel": bus.channel,
                               "source": bus.source, "kwargs": bus.kwargs},
                       "log": log, "metadata": metadata}, default=str)


def read_report(proc) -> dict | None:
    """The child's ``REPORT`` object (reads its stdout to the end), or None."""
    try:
        for line in proc.stdout:
            if line.startswith(REPORT):
                return json.loads(line[len(REPORT):])
    except (OSError, ValueError):
        pass
    return None


def send_stop(proc) -> None:
    """Ask the child to stop: ``STOP`` and end of stdin."""
    try:
        proc.stdin.write(STOP + "\n")
        proc.stdin.close()
    except (OSError, ValueError):
        pass


# ---- child side --------------------------------------------------------------------------------

def node_role(argv: list[str], roles: tuple[str, ...], module: str) -> str:
    """ROLE of ``--node ROLE`` (one of ``roles``); exits with the usage line otherwise."""
    if len(argv) == 2 and argv[0] == "--node" and argv[1] in roles:
        return argv[1]
    raise SystemExit(f"usage: python -m {module} --node {'|'.join(roles)}")


def serve(build: Callable[[dict, BusConfig], Node]) -> int:
    """The child's side of the protocol: ``build(conf, bus)`` makes the node; returns 0."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    first = sys.stdin.readline()
    if first.strip() in ("", STOP):  # stopped (or the parent gone) before it was configured
        return 0
    conf = json.loads(first)
    b = conf["bus"]
    bus = BusConfig(b["interface"], b["channel"], b["source"], kwargs=b.get("kwargs", {}))
    out = sys.stdout
    sys.stdout = sys.stderr  # nothing but the protocol on the pipe
    try:
        node = build(conf, bus)
        node.start()
    except SpecError as exc:  # bad input (a bus that does not open): the parent says it, once
        out.write(f"{ERROR}{exc}\n")
        out.flush()
        return 1

    def watch_stdin():
        for line in sys.stdin:
            if line.strip() == STOP:
                break
        node.stop()

    node.started.set()
    threading.Thread(target=watch_stdin, daemon=True).start()
    out.write(READY + "\n")
    out.flush()
    try:
        try:
            node.main()
        finally:
            node.stopping.set()
            node.close()
        report = node.report()
    except SpecError as exc:  # e.g. a plant whose figures are not finite: an error, not a result
        report = failure_report(node.role, exc)
    out.write(REPORT + json.dumps(report, default=float) + "\n")
    out.flush()
    return 0


def failure_report(role: str, exc: Exception) -> dict:
    """The report of a node that failed: ``error``, and ``spec_error`` (its one line) when the
    failure is a SpecError, which run_bench raises again."""
    report = {"role": role, "error": repr(exc)}
    if isinstance(exc, SpecError):
        report["spec_error"] = str(exc)
    return report
