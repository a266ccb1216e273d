"""Every node as a thread of this process (python-can's `virtual` bus), pinned to one CPU."""

from __future__ import annotations

import os
import threading
import time
from collections import Counter
from collections.abc import Callable

from bench.orchestration.injector import Injector
from bench.orchestration.nodes import make_controller_node, make_plant_node, run_scenario
from bench.orchestration.protocol import failure_report
from bench.orchestration.spec import SUPERVISOR_ACTIONS, BenchSpec, Fault
from bench.recorder.recorder_node import make_recorder_node
from dbc.bus import BusConfig


class OneCpu:
    """Context manager: the calling thread, and every thread it starts, on one CPU.

    Decision: the node threads share one GIL, so a second core buys them nothing; it only turns
    every frame hand-off into a cross-core wake-up. Measured on this 2-core machine, 150 s Dryden
    lockstep: 21x real time on both cores, 65x on one. The CPU is ``pid mod n`` of the allowed
    ones, so parallel runs spread out; the calling thread's CPU set is restored on exit. No-op
    where the OS has no ``sched_setaffinity``.
    """

    def __enter__(self) -> int | None:
        self._saved = None
        if not hasattr(os, "sched_setaffinity"):
            return None
        self._saved = os.sched_getaffinity(0)
        cpu = sorted(self._saved)[os.getpid() % len(self._saved)]
        os.sched_setaffinity(0, {cpu})
        return cpu

    def __exit__(self, *exc) -> None:
        if self._saved is not None:
            os.sched_setaffinity(0, self._saved)


class ThreadSupervisor:
    """All nodes as threads of this process (python-can's `virtual` bus), on one CPU (OneCpu).

    Kills and restarts of the controller run in the plant's tick hook, before tick k is
    published, so they happen exactly at tick k (from the injector's thread they landed one to
    three ticks late, depending on the scheduler); frame faults go through the injector node.
    With node processes the injector does both, as asynchronously as a real SIGKILL.
    """

    threads = True  # nodes as threads of this process (the --json 'nodes' figure)

    def __init__(self, spec: BenchSpec, bus: BusConfig, log: str | None, metadata: dict,
                 tick_hook: Callable[[int], None] | None = None, scenario=None):
        self.spec, self.bus = spec, bus
        self.tick_hook = tick_hook
        self.scenario = scenario or run_scenario(spec)
        self.policy = self.scenario.bind(spec.controller)
        self.log, self.metadata = log, metadata
        # every node started, with an event set once its report is stored: waited on instead of
        # Thread.join, which a Ctrl-C can interrupt into reporting a live thread as finished
        # (Python 3.11; seen in CI as a missing plant report)
        self.nodes: list[tuple[object, threading.Event]] = []
        self.reports: dict[int, dict] = {}
        self._lock = threading.Lock()

    def _start(self, node) -> threading.Event:
        """Run the node in a daemon thread once its bus is open; returns its finished event."""
        done = threading.Event()

        def target():
            try:
                self.reports[id(node)] = node.run()
            except Exception as exc:  # noqa: BLE001 - reported, the run goes on
                self.reports[id(node)] = failure_report(node.role, exc)
                node.started.set()
            finally:
                done.set()

        self.nodes.append((node, done))
        threading.Thread(target=target, name=f"bench-{node.role}", daemon=True).start()
        if not node.started.wait(30.0):
            raise RuntimeError(f"{node.role} node did not start")
        return done

    def kill_controller(self) -> None:
        with self._lock:
            for node, done in self.nodes:
                if node.role == "controller" and not done.is_set():
                    node.kill()
                    done.wait(5.0)

    def restart_controller(self) -> None:
        with self._lock:
            self._start(make_controller_node(self.spec, self.bus, policy=self.policy))

    def run(self, faults: list[Fault]) -> tuple[dict, list[dict], bool]:
        with OneCpu() as self.cpu:
            return self._run(faults)

    def _on_tick(self, k: int) -> None:
        for f in self._actions.pop(k, ()):
            for _ in range(f.count):
                (self.kill_controller if f.action == "kill_controller"
                 else self.restart_controller)()
            self._done[f.action] += f.count
        if self.tick_hook is not None:
            self.tick_hook(k)

    def _run(self, faults: list[Fault]) -> tuple[dict, list[dict], bool]:
        self._actions: dict[int, list[Fault]] = {}
        self._done: Counter[str] = Counter()
        for f in faults:
            if f.action in SUPERVISOR_ACTIONS:
                self._actions.setdefault(f.tick, []).append(f)
        on_bus = [f for f in faults if f.action not in SUPERVISOR_ACTIONS]
        interrupted = False
        plant = None
        try:  # Ctrl-C or SIGTERM while the nodes start: the ones started stop as below
            self._start(make_controller_node(self.spec, self.bus, policy=self.policy))
            if self.log:
                self._start(make_recorder_node(self.bus, self.log, self.metadata))
            if on_bus:
                self._start(Injector(self.bus, on_bus, self))
            plant = make_plant_node(self.spec, self.bus, self.scenario, self._on_tick)
            plant_done = self._start(plant)
            while not plant_done.wait(0.2):
                pass
        except KeyboardInterrupt:
            interrupted = True
            if plant is not None:
                plant.stop()
                for node, done in self.nodes:
                    if node is plant:
                        done.wait(10.0)
        time.sleep(0.02)  # let the last frames reach every listener
        for node, _ in self.nodes:
            node.stop()
        for _, done in self.nodes:
            done.wait(10.0)
        plant_report = self.reports.get(id(plant), {}) if plant is not None else {}
        others = [self.reports[id(n)] for n, _ in self.nodes
                  if n is not plant and id(n) in self.reports]
        if self._done:
            others.append({"role": "supervisor", "injected": dict(self._done)})
        return plant_report, others, interrupted
