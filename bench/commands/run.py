"""`bench run`: the plant emulator, the controller and the recorder as nodes on a CAN bus.

The bus comes from dbc/bus.py (arguments, python-can config, vcan0, else `virtual`). On
`virtual` the nodes are threads of this process (one notice line on stderr); on any other
interface they are separate OS processes (``--nodes`` overrides). The supervisor starts the
controller and the recorder, then the plant; the run ends when the wind ends (the plant reports
DONE) or on Ctrl-C, and prints the metrics of `bench simulate` plus the bus figures.

Library use: :func:`run_bench` (with a :class:`BenchSpec`, a bus and optional :class:`Fault`
list) is what the command and the tests call.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from bench.commands.common import add_scenario_args, positive_seconds, print_metrics

SUPERVISOR_ACTIONS = ("kill_controller", "restart_controller")
FAULT_ACTIONS = ("kill_controller", "restart_controller", "corrupt_crc", "bad_dlc", "unknown_id",
                 "out_of_range", "replay", "flood", "corrupt_meas", "param_block")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("run", help="plant, controller and recorder on a CAN bus",
                                   description=__doc__)
    parser.add_argument("--interface", metavar="NAME",
                        help="python-can interface (socketcan, virtual, pcan, kvaser, slcan, ...)")
    parser.add_argument("--channel", metavar="CH", help="python-can channel (e.g. vcan0)")
    add_scenario_args(parser, duration_default=None)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep: simulated time advances per answered tick (default); "
                             "realtime: the plant runs against the wall clock")
    parser.add_argument("--log", metavar="FILE.mcap", help="record the bus (bench/recorder.py)")
    parser.add_argument("--nodes", choices=("auto", "threads", "processes"), default="auto",
                        help="auto: threads on 'virtual', separate processes otherwise")
    parser.add_argument("--lockstep-timeout", type=positive_seconds, default=0.25, metavar="S",
                        help="lockstep: wall seconds the plant waits for a tick's command "
                             "(default 0.25; raise it on slow machines)")
    parser.set_defaults(func=run)


@dataclass(frozen=True)
class BenchSpec:
    """One bus run's inputs (picklable: processes rebuild their node from it)."""

    wind: str
    controller: str
    duration_s: float
    plant: str = ""
    noise: str = "on"
    seed: int = 0
    mode: str = "lockstep"
    lockstep_timeout_s: float = 0.25
    safe_wait_s: float = 0.01

    def plant_params(self):
        from plant_emulator.params import PlantParams

        return PlantParams.from_knobs(self.plant, noise=self.noise == "on")

    def scenario(self):
        from learner.simulator import Scenario

        return Scenario(self.wind, self.duration_s, self.plant_params(), seed=self.seed)


@dataclass(frozen=True)
class Fault:
    """Fault injection: ``action`` (one of FAULT_ACTIONS) when the plant reports ``tick``."""

    tick: int
    action: str
    count: int = 1
    payload: tuple = ()  # param_block: (version, theta values, crc32 override or None)

    def __post_init__(self):
        if self.action not in FAULT_ACTIONS:
            raise ValueError(f"unknown fault action {self.action}")


# ---- node factories (also run inside child processes) ------------------------------------------

def make_plant_node(spec: BenchSpec, bus, scenario=None, tick_hook=None):
    from plant_emulator.node import PlantNode
    from plant_emulator.plant import Plant

    scenario = scenario or spec.scenario()
    plant = Plant(scenario.plant, scenario.u, noise_seed=spec.seed)
    return PlantNode(bus, plant, mode=spec.mode, timeout_s=spec.lockstep_timeout_s,
                     safe_wait_s=spec.safe_wait_s, tick_hook=tick_hook)


def make_controller_node(spec: BenchSpec, bus, scenario=None, policy=None):
    from controller.node import ControllerNode
    from controller.runtime import ControllerRuntime

    if policy is None:
        scenario = scenario or spec.scenario()
        policy = scenario.bind(spec.controller)
    return ControllerNode(bus, ControllerRuntime(policy, spec.plant_params()))


def make_recorder_node(bus, path: str, metadata: dict):
    """A Node around bench/recorder.py's McapRecorder (every raw frame + decoded channels)."""
    from bench.recorder import McapRecorder, RecorderListener
    from dbc.database import database
    from dbc.node import Node

    class RecorderNode(Node):
        role = "recorder"

        def __init__(self):
            super().__init__(bus)
            self.recorder = McapRecorder(path, database(), metadata, flush_seconds=1.0)
            self.listener = RecorderListener(self.recorder)  # a full disk never stops the bench

        def on_message_received(self, msg):  # records everything; validates nothing
            self.decoder.received += 1
            self.listener.on_message_received(msg)

        def close(self, drain_s: float = 1.0):
            """Record what is still queued on the socket (a recorder that fell behind), for at
            most drain_s of wall time, then close the bus and finish the MCAP."""
            if self._notifier is not None:
                self._notifier.stop(timeout=1.0)
                self._notifier = None
            deadline = time.monotonic() + drain_s
            while self._bus is not None and time.monotonic() < deadline:
                msg = self._bus.recv(timeout=0.05)
                if msg is None:
                    break
                self.on_message_received(msg)
            super().close()
            self.recorder.close()

        def result(self):
            return {"files": [str(f) for f in self.recorder.files],
                    "recorder_stats": self.recorder.stats.as_dict(),
                    "write_errors": self.recorder.stats.write_errors}

    return RecorderNode()


# ---- fault injector ----------------------------------------------------------------------------

class Injector:
    """A node (built lazily to keep imports light) that injects faults when the plant reaches a tick."""

    @staticmethod
    def make(bus, faults: list[Fault], supervisor):
        import can

        from dbc.node import Node

        class _Injector(Node):
            role = "injector"
            consumes = frozenset({"PlantStatus"})

            def __init__(self):
                super().__init__(bus)
                self.plan: dict[int, list[Fault]] = {}
                for f in faults:
                    self.plan.setdefault(f.tick, []).append(f)
                self.last_cmd: can.Message | None = None
                self.last_meas: can.Message | None = None
                self.injected: Counter[str] = Counter()
                self.rng = random.Random(1)
                self.cmd_id = self.encoder.frame_id("CtrlCommand")
                self.meas_id = self.encoder.frame_id("PlantMeasA")

            def kernel_filters(self):
                return None  # on_raw copies commands and measurements: hear every frame

            def on_raw(self, msg):
                if msg.arbitration_id == self.cmd_id and not msg.is_extended_id:
                    self.last_cmd = msg
                elif msg.arbitration_id == self.meas_id and not msg.is_extended_id:
                    self.last_meas = msg

            def on_frame(self, name, s, msg):
                for f in self.plan.pop(s["Tick"], ()):
                    for _ in range(f.count):
                        self._inject(f.action, s["Tick"], f.payload)
                    self.injected[f.action] += f.count

            def _copy(self, msg, data=None, **kw):
                return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                   data=bytes(msg.data if data is None else data), **kw)

            def _inject(self, action, tick, payload):
                if action == "param_block":
                    from dbc.paramblock import param_block_frames

                    version, theta, crc = payload
                    for frame in param_block_frames(self.encoder, version, theta, crc=crc):
                        self.send_raw(frame)
                elif action == "kill_controller":
                    supervisor.kill_controller()
                elif action == "restart_controller":
                    supervisor.restart_controller()
                elif action == "corrupt_crc" and self.last_cmd is not None:
                    d = bytearray(self.last_cmd.data)
                    d[2] ^= 0x5A
                    self.send_raw(self._copy(self.last_cmd, d))
                elif action == "corrupt_meas" and self.last_meas is not None:
                    d = bytearray(self.last_meas.data)
                    d[3] ^= 0x11
                    self.send_raw(self._copy(self.last_meas, d))
                elif action == "bad_dlc" and self.last_cmd is not None:
                    self.send_raw(self._copy(self.last_cmd, bytes(self.last_cmd.data)[:7]))
                elif action == "unknown_id":
                    self.send_raw(can.Message(arbitration_id=0x7E5, is_extended_id=False,
                                              data=bytes(self.rng.randrange(256) for _ in range(8))))
                elif action == "out_of_range":
                    self.send_raw(self.encoder.encode(
                        "CtrlCommand", {"I_L_ref": 31.5, "TickEcho": tick}, strict=False))
                elif action == "replay" and self.last_cmd is not None:
                    self.send_raw(self._copy(self.last_cmd))
                elif action == "flood":
                    self.send(
                        "CtrlCommand", {"I_L_ref": self.rng.randrange(0, 10001) * 0.001,
                                        "TickEcho": self.rng.randrange(0, max(tick, 1))})

            def result(self):
                return {"injected": dict(self.injected)}

        return _Injector()


def make_tick_watcher(bus, tick_hook: Callable[[int], None]):
    """A node that calls ``tick_hook(k)`` for every PlantStatus it hears: the tick hook of a plant
    that runs in another process (called from this node's Notifier thread)."""
    from dbc.node import Node

    class _TickWatcher(Node):
        role = "tick_watcher"
        consumes = frozenset({"PlantStatus"})

        def on_frame(self, name, s, msg):
            tick_hook(s["Tick"])

    return _TickWatcher(bus)


# ---- supervisors -------------------------------------------------------------------------------

class _OneCpu:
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


class _ThreadSupervisor:
    """All nodes as threads of this process (python-can's `virtual` bus), on one CPU (_OneCpu).

    Kills and restarts of the controller run in the plant's tick hook, before tick k is
    published, so they happen exactly at tick k (from the injector's thread they landed one to
    three ticks late, depending on the scheduler); frame faults go through the injector node.
    With node processes the injector does both, as asynchronously as a real SIGKILL.
    """

    def __init__(self, spec: BenchSpec, bus, log: str | None, metadata: dict,
                 tick_hook: Callable[[int], None] | None = None, scenario=None):
        self.spec, self.bus = spec, bus
        self.tick_hook = tick_hook
        self.scenario = scenario or spec.scenario()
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
                self.reports[id(node)] = {"role": node.role, "error": repr(exc)}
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
        with _OneCpu() as self.cpu:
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
        self._start(make_controller_node(self.spec, self.bus, policy=self.policy))
        if self.log:
            self._start(make_recorder_node(self.bus, self.log, self.metadata))
        if on_bus:
            self._start(Injector.make(self.bus, on_bus, self))
        plant = make_plant_node(self.spec, self.bus, self.scenario, self._on_tick)
        interrupted = False
        plant_done = self._start(plant)
        try:
            while not plant_done.wait(0.2):
                pass
        except KeyboardInterrupt:
            interrupted = True
            plant.stop()
            plant_done.wait(10.0)
        time.sleep(0.02)  # let the last frames reach every listener
        for node, _ in self.nodes:
            node.stop()
        for _, done in self.nodes:
            done.wait(10.0)
        plant_report = self.reports.get(id(plant), {})
        others = [self.reports[id(n)] for n, _ in self.nodes
                  if n is not plant and id(n) in self.reports]
        if self._done:
            others.append({"role": "supervisor", "injected": dict(self._done)})
        return plant_report, others, interrupted


def _child_main(role: str) -> int:
    """``python -m bench.commands.run --node ROLE``: one node as its own OS process.

    Protocol on the pipes (no multiprocessing, so `python -m bench` is never re-executed): the
    parent writes one JSON line (spec, bus, log, metadata); the child answers ``READY`` once its
    bus is open, runs until its main() returns or stdin closes / says STOP, then writes one line
    ``REPORT <json>``. SIGINT is ignored: the supervisor stops children through stdin.
    """
    import json

    from dbc.bus import BusConfig

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conf = json.loads(sys.stdin.readline())
    spec = BenchSpec(**conf["spec"])
    b = conf["bus"]
    bus = BusConfig(b["interface"], b["channel"], b["source"], kwargs=b.get("kwargs", {}))
    out = sys.stdout
    sys.stdout = sys.stderr  # nothing but the protocol on the pipe
    if role == "plant":
        node = make_plant_node(spec, bus)
    elif role == "controller":
        node = make_controller_node(spec, bus)
    else:
        node = make_recorder_node(bus, conf["log"], conf["metadata"])

    def watch_stdin():
        for line in sys.stdin:
            if line.strip() == "STOP":
                break
        node.stop()

    node.start()
    node.started.set()
    threading.Thread(target=watch_stdin, daemon=True).start()
    out.write("READY\n")
    out.flush()
    try:
        node.main()
    finally:
        node.stopping.set()
        node.close()
    out.write("REPORT " + json.dumps(node.report(), default=float) + "\n")
    out.flush()
    return 0


class _ProcessSupervisor:
    """Plant, controller and recorder as separate OS processes (SocketCAN or a real adapter)."""

    def __init__(self, spec: BenchSpec, bus, log: str | None, metadata: dict,
                 tick_hook: Callable[[int], None] | None = None, scenario=None):
        """``scenario`` is not used: each node process builds its own from ``spec``."""
        import dataclasses
        import json

        self.spec, self.bus, self.log, self.metadata = spec, bus, log, metadata
        self.tick_hook = tick_hook
        self.conf = json.dumps({"spec": dataclasses.asdict(spec),
                                "bus": {"interface": bus.interface, "channel": bus.channel,
                                        "source": bus.source, "kwargs": bus.kwargs},
                                "log": log, "metadata": metadata}, default=str)
        self.procs: list[tuple[str, object]] = []
        self._lock = threading.Lock()

    def _spawn(self, role: str):
        import subprocess
        from pathlib import Path

        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        proc = subprocess.Popen([sys.executable, "-m", "bench.commands.run", "--node", role],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                                start_new_session=True)
        proc.stdin.write(self.conf + "\n")
        proc.stdin.flush()
        self.procs.append((role, proc))
        line = proc.stdout.readline()  # blocks until READY (imports, JIT load, bus open)
        if line.strip() != "READY":
            raise RuntimeError(f"{role} process failed to start (exit {proc.poll()})")
        return proc

    def kill_controller(self) -> None:
        with self._lock:
            for role, proc in self.procs:
                if role == "controller" and proc.poll() is None:
                    proc.kill()
                    proc.wait(5.0)

    def restart_controller(self) -> None:
        with self._lock:
            self._spawn("controller")

    @staticmethod
    def _report(proc) -> dict | None:
        import json

        try:
            for line in proc.stdout:
                if line.startswith("REPORT "):
                    return json.loads(line[7:])
        except (OSError, ValueError):
            pass
        return None

    def _stop(self, proc) -> None:
        try:
            proc.stdin.write("STOP\n")
            proc.stdin.close()
        except (OSError, ValueError):
            pass

    def run(self, faults: list[Fault]) -> tuple[dict, list[dict], bool]:
        interrupted = False
        injector = watcher = None
        try:
            if self.tick_hook is not None:
                watcher = make_tick_watcher(self.bus, self.tick_hook)
                watch_thread = threading.Thread(target=watcher.run, daemon=True)
                watch_thread.start()
                watcher.started.wait(10.0)
            self._spawn("controller")
            if self.log:
                self._spawn("recorder")
            if faults:
                injector = Injector.make(self.bus, faults, self)
                inj_thread = threading.Thread(target=injector.run, daemon=True)
                inj_thread.start()
                injector.started.wait(10.0)
            plant = self._spawn("plant")
            plant_report = None
            try:
                plant_report = self._report(plant)  # returns when the plant ends
            except KeyboardInterrupt:
                interrupted = True
                self._stop(plant)
                plant_report = self._report(plant)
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
            self._stop(proc)
            rep = self._report(proc)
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


# ---- the run -----------------------------------------------------------------------------------

def run_bench(spec: BenchSpec, bus, faults: list[Fault] | None = None, log: str | None = None,
              nodes: str = "auto", tick_hook: Callable[[int], None] | None = None,
              scenario=None) -> dict:
    """One bus run; returns the --json object (metrics of `bench simulate` + bus figures).

    ``scenario``: ``spec.scenario()`` when the caller has built it already (thread nodes use it
    instead of sampling the wind again).

    ``tick_hook(k)`` is called at the start of every plant tick k (10 ms simulated): inside the
    plant node with threads, from a PlantStatus listener in this process with processes.
    """
    threads = bus.node_threads(nodes)
    from bench import __version__

    metadata = {"wind": spec.wind, "seed": spec.seed, "controller": spec.controller,
                "project_version": __version__,
                "duration_s": spec.duration_s, "plant": spec.plant, "noise": spec.noise,
                "mode": spec.mode, "bus": bus.describe()}
    sup_cls = _ThreadSupervisor if threads else _ProcessSupervisor
    t0 = time.perf_counter()
    sup = sup_cls(spec, bus, log, metadata, tick_hook, scenario)
    plant_rep, others, interrupted = sup.run(list(faults or ()))
    wall_total = time.perf_counter() - t0
    if "metrics" not in plant_rep:
        raise RuntimeError(f"the plant node failed: {plant_rep.get('error', 'no report')}")
    counted = [plant_rep] + [r for r in others if r.get("role") not in ("injector", "recorder")]
    by_reason: Counter[str] = Counter()
    for r in counted:
        by_reason.update(r.get("frames_rejected_by_reason", {}))
    ctrl = [r for r in others if r.get("role") == "controller"]
    injected: Counter[str] = Counter()
    for r in others:
        injected.update(r.get("injected", {}))
    out = dict(plant_rep["metrics"])
    out.update({
        "wind": spec.wind, "seed": spec.seed, "noise": spec.noise,
        "controller": (ctrl[0].get("policy") if ctrl else spec.controller),
        "mode": spec.mode,
        "frames_sent": sum(r.get("frames_sent", 0) for r in counted),
        "frames_received": sum(r.get("frames_received", 0) for r in counted),
        "frames_recorded": sum(r.get("frames_received", 0) for r in others
                               if r.get("role") == "recorder"),
        "frames_rejected": sum(by_reason.values()),
        "frames_rejected_by_reason": {k: v for k, v in sorted(by_reason.items())},
        "command_timeouts": plant_rep["command_timeouts"],
        "deadline_misses": plant_rep["deadline_misses"],
        "latency_ms": plant_rep["latency_ms"],
        "wake_late_ms": plant_rep["wake_late_ms"],
        "overruns": plant_rep["overruns"],
        "ticks": plant_rep["ticks"],
        "commands_applied": plant_rep["commands_applied"],
        "applied_ticks": plant_rep["applied_ticks"],
        "controller_steps": sum(r.get("steps", 0) for r in ctrl),
        "safe_law_ticks": plant_rep["safe_law_ticks"],
        "safe_law_entries": plant_rep["safe_law_entries"],
        "first_safe_tick": plant_rep["first_safe_tick"],
        "param_version": ctrl[-1].get("param_version") if ctrl else None,
        "faults_injected": dict(injected),
        "log": next((r.get("files") for r in others if r.get("role") == "recorder"), None),
        "wall_s": plant_rep["run_wall_s"],
        "wall_total_s": wall_total,
        "speedup": (plant_rep["ticks"] * spec.plant_params().dt_control_s / plant_rep["run_wall_s"]
                    if plant_rep["run_wall_s"] else None),
        "bus": dict(bus.as_json(), nodes="threads" if threads else "processes",
                    **({"cpu": sup.cpu} if threads else {})),
        "interrupted": interrupted,
        "nodes": [plant_rep | {"metrics": None}] + others,
    })
    return out


def run(args: argparse.Namespace) -> int:
    from controller.specs import parse_controller
    from dbc.bus import resolve_bus

    bus = resolve_bus(args.interface, args.channel)
    spec = BenchSpec(args.wind, args.controller, args.duration, args.plant, args.noise, args.seed,
                     args.mode, lockstep_timeout_s=args.lockstep_timeout)
    parse_controller(args.controller)  # bad specs: one line, exit 2, before any node starts
    scenario = spec.scenario()
    threads = bus.node_threads(args.nodes)
    if bus.notice:
        sys.stderr.write(bus.notice + "\n")
    elif threads:
        sys.stderr.write(f"bench run: nodes run as threads of this process on {bus.describe()}\n")
    result = run_bench(spec, bus, log=args.log, nodes=args.nodes, scenario=scenario)
    if not args.json:
        result = {k: v for k, v in result.items() if k != "nodes"}
    print_metrics(result, args.json)
    return 130 if result["interrupted"] else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--node":
        raise SystemExit(_child_main(sys.argv[2]))
    raise SystemExit("usage: python -m bench.commands.run --node plant|controller|recorder")
