"""The Ray backend of learner/engine/engine.py: the same jobs as Ray tasks, embedded or on a cluster.

Loaded only when a verb is given ``--engine ray`` (it imports ray at module top).
:class:`RayEngine` joins the cluster at ``address`` (``--ray-address``, else RAY_ADDRESS;
:func:`probe` tries one TCP connection of PROBE_S [s] first) or starts an embedded Ray of
``num_cpus`` CPUs bound to 127.0.0.1, quiet, its workers at nice WORKER_NICENESS, shut down by
:meth:`RayEngine.close`. A dead worker's job is retried (TASK_RETRIES); a job's exception is
raised as itself. A bad or unreachable address, a Ray that does not start or cannot be kept on
loopback, and a job Ray cannot run raise SpecError, one line. Why each choice, and the measured
costs: docs/fleet.md ("Ray on this machine", "Measured", "Decisions")."""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import ray
import ray._private.services as ray_services
import ray._private.worker as ray_worker
from ray.exceptions import RayError, RayTaskError

from dbc.errors import SpecError
from learner.engine.engine import POLL_S

PROBE_S = 3.0            # wall seconds to reach a cluster's address before giving up
TASK_RETRIES = 3         # a job whose worker died is run again this many times
IN_FLIGHT_PER_SLOT = 2   # jobs submitted ahead per slot
LOOPBACK = "127.0.0.1"
WORKER_NICENESS = 0      # Ray's default of 15 starves the jobs when anything else runs

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


@ray.remote(max_retries=TASK_RETRIES)
def _job(fn: Callable[[Any, Any], Any], shared: Any, index: int, item: Any) -> tuple[int, Any]:
    return index, fn(shared, item)


def _to_logger(data: dict, ignore_prefix: bool) -> None:
    """Ray's ``print_to_stdstream`` for the messages its processes publish to the driver (with
    ``log_to_driver=False`` nothing else is printed through it): to the ``ray`` logger."""
    for line in data.get("lines", []):
        logging.getLogger("ray").warning("(%s) %s", data.get("pid", "ray"), line)


def probe(address: str) -> None:
    """SpecError (one line) unless a TCP connection to ``address`` (HOST:PORT, optionally
    ``ray://``) opens within PROBE_S."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise SpecError(f"`address` '{address}': expected HOST:PORT (or ray://HOST:PORT)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_S).close()
    except OSError as exc:
        why = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc)).lower()
        raise SpecError(f"`address` {address}: cannot reach a Ray cluster there ({why} "
                        f"after at most {PROBE_S:g} s)") from None


class RayEngine:
    """Jobs as Ray tasks (module docstring). ``num_cpus``: CPUs of the embedded Ray (default
    all of this machine's); with a cluster, the cluster's CPUs are the slots."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        self.address = address or os.environ.get("RAY_ADDRESS") or None
        self.num_cpus = num_cpus
        self._started = False   # this engine started the Ray it uses (and shuts it down)

    def __reduce__(self):  # inside a task: the same settings, never the parent's Ray to stop
        return (RayEngine, (self.address, self.num_cpus))

    def start(self) -> None:
        """Join or start Ray (module docstring); a no-op once joined (an address is probed
        first all the same)."""
        if self.address and not self._started:
            probe(self.address)
        if ray.is_initialized():
            return
        main = threading.current_thread() is threading.main_thread()
        sigterm = signal.getsignal(signal.SIGTERM) if main else None
        try:
            self._init()
        except (RayError, ConnectionError, RuntimeError) as exc:
            raise SpecError(f"Ray did not start: {_first_line(exc)}") from None
        finally:  # ray.init installs its own SIGTERM handlers (an exit, a stack dump): undone
            if sigterm is not None:
                signal.signal(signal.SIGTERM, sigterm)
        self._started = True

    def _init(self) -> None:
        ray_worker.print_to_stdstream = _to_logger
        quiet = {"log_to_driver": False, "logging_level": logging.ERROR,
                 "configure_logging": True, "include_dashboard": False}
        if self.address:
            ray.init(address=self.address, **quiet)
        else:
            if not hasattr(ray_services, "resolve_ip_for_localhost"):  # never listen beyond it
                raise SpecError(f"Ray {ray.__version__}: cannot keep the embedded Ray on "
                                "loopback (the fleet extra is tested with Ray 2.61)")
            resolve = ray_services.resolve_ip_for_localhost
            ray_services.resolve_ip_for_localhost = lambda host: host   # keep 127.0.0.1
            try:
                ray.init(num_cpus=self.num_cpus, _node_ip_address=LOOPBACK,
                         _system_config={"worker_niceness": WORKER_NICENESS}, **quiet)
            finally:
                ray_services.resolve_ip_for_localhost = resolve

    def close(self) -> None:
        """Shut down the Ray this engine started (its processes end with it)."""
        if self._started:
            ray.shutdown()
            self._started = False

    def __enter__(self) -> RayEngine:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def slots(self) -> int:
        self.start()
        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def run(self, fn: Callable[[Any, Any], Any], items: Sequence, shared: Any = None,
            poll: Callable[[], None] | None = None) -> Iterator[tuple[int, Any]]:
        self.start()
        shared_ref = ray.put(shared)
        ahead = IN_FLIGHT_PER_SLOT * self.slots()
        todo = iter(enumerate(items))
        pending: list = []
        try:
            while True:
                while len(pending) < ahead and (nxt := next(todo, None)) is not None:
                    pending.append(_job.remote(fn, shared_ref, *nxt))
                if not pending:
                    return
                done, pending = ray.wait(pending, num_returns=1, timeout=POLL_S)
                if not done:
                    if poll is not None:
                        poll()
                    continue
                try:
                    pair = ray.get(done[0])
                except RayTaskError as exc:
                    raise exc.cause from None
                except RayError as exc:  # a worker lost past its retries, a job Ray cannot run
                    raise SpecError(f"Ray job failed: {_first_line(exc)}") from None
                yield pair
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)


def _first_line(exc: BaseException) -> str:
    """The first non-empty line of an exception's message (Ray's run to many lines)."""
    return next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)
