"""Plant, controller and recorder as separate OS processes (SocketCAN or a real adapter).

Each node process speaks the pipe protocol of bench/orchestration/protocol.py; the fault injector
and the tick watcher run as threads of this process. A ``c:`` controller spec starts the C node
(controller/c/child.py, docs/c-controller.md) as the controller process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from bench.orchestration.injector import Injector, make_tick_watcher
from bench.orchestration.protocol import child_command, encode_conf, read_report, send_stop
from bench.orchestration.spec import BenchSpec, Fault
from dbc.bus import BusConfig
from dbc.errors import SpecError
from dbc.protocol import ERROR, READY

REPO = Path(__file__).resolve().parents[2]
C_NODE_COMMAND = [sys.executable, "-m", "controller.c.child"]  # the controller of a c: spec


class ProcessSupervisor:
    """Plant, controller and recorder as separate OS processes (SocketCAN or a real adapter)."""

    threads = False  # nodes as threads of this process (the --json 'nodes' figure)

    def __init__(self, spec: BenchSpec, bus: BusConfig, log: str | None, metadata: dict,
                 tick_hook: Callable[[int], None] | None = None, scenario=None):
        """``scenario`` is not used: each node process builds its own from ``spec``."""
        self.spec, self.bus, self.log, self.metadata = spec, bus, log, metadata
        self.tick_hook = tick_hook
        self.conf = encode_conf(spec, bus, log, metadata)
        self.procs: list[tuple[str, object]] = []
        self._lock = threading.Lock()
        self._injector = self._watcher = None

    def _launch(self, role: str) -> subprocess.Popen:
        """Start the node process of ``role``: it imports its modules (the slow part: seconds on a
        host, a minute or more under qemu TCG), then waits for its configuration line."""
        env = dict(os.environ)
        paths = [str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
        env["PYTHONPATH"] = os.pathsep.join(paths)
        c_node = role == "controller" and self.spec.controller.startswith("c:")
        proc = subprocess.Popen(C_NODE_COMMAND if c_node else child_command(role),
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                                start_new_session=True)
        self.procs.append((role, proc))
        return proc

    def _spawn(self, role: str, proc: subprocess.Popen | None = None) -> subprocess.Popen:
        """Configure the node process of ``role`` (``proc``, launched earlier, or a new one) and
        wait until it is READY: its bus is open, and a plant starts its run at once."""
        proc = proc or self._launch(role)
        proc.stdin.write(self.conf + "\n")
        proc.stdin.flush()
        line = proc.stdout.readline()  # blocks until READY (imports, JIT load, bus open)
        if line.strip() != READY:
            if line.startswith(ERROR):  # bad input the node found (protocol.serve)
                raise SpecError(line[len(ERROR):].strip())
            try:
                code = proc.wait(5.0)
            except subprocess.TimeoutExpired:
                code = None
            raise RuntimeError(f"{role} process failed to start (exit {code})")
        return proc

    def _kill_all(self) -> None:
        """Start failure: no node process is left running."""
        for _, proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                pass

    def kill_controller(self) -> None:
        with self._lock:
            for role, proc in self.procs:
                if role == "controller" and proc.poll() is None:
                    proc.kill()
                    proc.wait(5.0)

    def restart_controller(self) -> None:
        with self._lock:
            self._spawn("controller")

    def run(self, faults: list[Fault]) -> tuple[dict, list[dict], bool]:
        """Start the nodes, wait for the plant's end (or Ctrl-C / SIGTERM), stop the others.
        If any node fails to start, every process started so far is killed first."""
        try:
            return self._run(faults)
        except BaseException:
            self._kill_all()
            for node in (self._injector, self._watcher):
                if node is not None:
                    node.stop()
            raise

    def _run(self, faults: list[Fault]) -> tuple[dict, list[dict], bool]:
        interrupted = False
        injector = watcher = None
        try:
            if self.tick_hook is not None:
                watcher = self._watcher = make_tick_watcher(self.bus, self.tick_hook)
                watch_thread = threading.Thread(target=watcher.run, daemon=True)
                watch_thread.start()
                watcher.started.wait(10.0)
            # every node process imports at once (on 2 CPUs the imports overlap), then each is
            # configured in turn: controller and recorder READY before the plant's first tick
            roles = ["controller"] + (["recorder"] if self.log else []) + ["plant"]
            launched = {role: self._launch(role) for role in roles}
            self._spawn("controller", launched["controller"])
            if self.log:
                self._spawn("recorder", launched["recorder"])
            if faults:
                injector = self._injector = Injector(self.bus, faults, self)
                inj_thread = threading.Thread(target=injector.run, daemon=True)
                inj_thread.start()
                injector.started.wait(10.0)
            plant = self._spawn("plant", launched["plant"])
            plant_report = None
            try:
                plant_report = read_report(plant)  # returns when the plant ends
            except KeyboardInterrupt:
                interrupted = True
                send_stop(plant)
                plant_report = read_report(plant)
        except KeyboardInterrupt:
            interrupted = True
            plant_report = None
        time.sleep(0.05)
        others = []
        for role, proc in self.procs:
            if role == "plant":
                continue
            if proc.poll() is not None and proc.returncode != 0:
                continue  # killed (fault injection)
            send_stop(proc)
            rep = read_report(proc)
            if rep:
                others.append(rep)
        for _, proc in self.procs:
            try:
                proc.wait(10.0)
            except Exception:  # noqa: BLE001
                proc.kill()
        if injector is not None:
            injector.stop()
            inj_thread.join(5.0)
            others.append(injector.report())
        if watcher is not None:
            watcher.stop()
            watch_thread.join(5.0)
        return plant_report or {}, others, interrupted
