"""`bench soak`: a long lockstep run on the bus that looks for leaks and lost or doubled commands.

:func:`soak` runs one :func:`bench.orchestration.runner.run_bench` over ``hours`` of simulated
time, with the plant's tick hook feeding a progress bar and a resource sampler, compares its
energy with the offline simulator, and returns the ``--json`` object of docs/cli.md
(bench/soak_report.py writes the files). Decisions, where docs/cli.md leaves them open:

Run
    Lockstep only (realtime would measure the wall clock, not leaks). Defaults: wind
    ``dryden:seed=1`` (the paper's realistic wind) generated for the whole run, controller
    ``rlmcmc``, sensor noise on, noise seed 1, the bus of dbc/bus.py (``virtual`` with thread
    nodes here; SocketCAN or a real adapter with node processes). ``wall_s`` is the bus run's wall
    time [s], ``wall_total_s`` the whole command's. The offline reference (``Scenario.run``, no
    faults) runs first, on the same Scenario the thread nodes then use: the wind is sampled once
    and one copy of it is alive (node processes each sample their own).

Resources
    Sampled in simulated time by the tick hook, every ``min(60 s, run / 100)`` simulated and at the
    last tick: per node process, VmRSS of /proc/PID/status [MiB, reported as ``_mb``] and the
    entries of /proc/PID/fd. With thread nodes every node is this one process (node ``bench``).
    With processes: this process (``supervisor``: fault injector, tick watcher) and each child
    ``python -m bench.orchestration.child --node ROLE`` (the recorder's:
    ``python -m bench.orchestration.recorder_child --node recorder``), as ``ROLE:PID``; a
    restarted controller is a new series. Growth = last sample - baseline sample, per node alive
    at both; ``rss_growth_mb`` and ``fd_growth`` are the largest over nodes. Baseline: the first
    sample at or after ``min(1 h, max(10 % of the run, run - 1 h))``, i.e. hour 1 for runs of 2 h
    or more (docs/cli.md), the last hour for runs of 1.1 to 2 h, and after the first 10 %
    (warm-up) for shorter runs; ``rss_growth_mb_per_h`` scales the growth to one hour for
    comparing short and long runs.

Commands (lockstep: every tick is stepped once, by the command answering it or by a timeout)
    ``commands_lost``: timed-out ticks while a controller was alive, i.e. every tick of the
    plant's ``timeout_spans`` except the spans that begin during a controller outage of the fault
    plan (from a kill's tick to its restart's tick); an excused span ends when the restarted
    controller's commands are applied again (``takeover_ticks_max`` after the restart). Lost
    ticks within 5 ticks of a flood are also counted in ``lost_after_floods``: 2 or more foreign
    frames with valid CRCs resynchronise the plant's alive-counter check (dbc/codec.py), so
    the genuine controller's next command fails as bad_counter and its tick times out.
    ``commands_double_applied``: commands applied to a tick other than the one they answer
    (applied - applied_ticks), ticks stepped twice (applied_ticks + timeouts - ticks), and
    commands applied beyond what the controllers sent (applied - controller steps: an injected,
    replayed or flooded frame was applied; only when every controller reported, which a SIGKILLed
    controller process cannot).

Faults (``--faults``)
    ``none``; ``standard``: the run is cut into equal cycles of 5 to 10 simulated minutes (one
    cycle if it is shorter) and every cycle injects, at fixed fractions of it, CRC-corrupted commands, 7-byte
    commands, unknown IDs, out-of-range commands, replayed commands, corrupted measurements, a
    burst of 20 foreign commands with valid CRCs (flood), a theta block with a wrong CRC-32, then
    kills the controller and restarts it 1 s (simulated) later. ``faults_recovered``: kills after
    which the plant entered its safe law and left it again on the restarted controller's
    commands; injected frames counted as rejected by the node they target, under the reasons
    they must fail with (replay and flood: bad_counter or stale_tick; on SocketCAN, unknown IDs
    never pass the nodes' kernel receive filters and count as rejected); theta blocks rejected.
    With node processes a SIGKILLed controller's counters die with it: its rejects are missing
    from ``bad_frames_rejected`` and ``commands_sent`` is None.

Bounds of ``--hours``
    Memory grows with the run by design: the wind is sampled at 1 ms for the whole run (28.8 MB
    per simulated hour, and its generation's temporaries, which the allocator keeps), plus the
    noise draws (11.5 MB/h); measured here, one scenario raises the peak RSS by about 190 MB per
    simulated hour. (The plant node kept one latency per tick, 12 MB/h of ``rss_growth_mb``,
    until the soak found it; latencies are now a fixed-size histogram.) :data:`MB_PER_SIM_HOUR` = 200 per scenario copy (one
    with threads, three with processes); :func:`validate` refuses a run that does not fit in
    80 % of MemAvailable (about 95 simulated hours on 24 GiB with threads). Wall time: about
    80 s per simulated hour on the virtual bus here (45x real time), plus about 6 s per fault
    cycle (a controller kill costs 10 lockstep timeouts and the safe law's short waits until the
    restart, a flood one lost tick's timeout, and the injector is one more listener on the bus).
"""

from __future__ import annotations

import math
import os
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec, Fault
from controller.policies import THETA_S0
from controller.specs import parse_controller
from dbc.errors import SpecError
from dbc.paramblock import block_crc32
from plant_emulator.node import SAFE_AFTER_TICKS
from plant_emulator.params import PlantParams
from plant_emulator.wind import parse_wind

PROFILES = ("none", "standard")
CYCLE_S = 300.0            # standard profile: one fault cycle per 5 simulated minutes
RESTART_AFTER_S = 1.0      # standard profile: simulated seconds from a kill to its restart
MB_PER_SIM_HOUR = 200.0    # peak memory per simulated hour and scenario copy [MB] (docstring)
SAMPLE_EVERY_S = 60.0      # resource sample period [simulated s], at most (run / 100 if shorter)
FLOOD_AFTERMATH_TICKS = 5  # a timeout this soon after a flood is counted in lost_after_floods

# standard profile: (fraction of the cycle, action, count); kill and restart come last
_STANDARD_CYCLE = (
    (0.10, "corrupt_crc", 3), (0.15, "bad_dlc", 3), (0.20, "unknown_id", 3),
    (0.25, "out_of_range", 3), (0.30, "replay", 3), (0.35, "corrupt_meas", 3),
    (0.40, "flood", 20), (0.45, "param_block", 1), (0.60, "kill_controller", 1),
)
# an injected frame -> (the node role that must reject it, the reasons it may be counted under)
_REJECTED_AS = {
    "corrupt_crc": ("plant", ("bad_crc",)),
    "bad_dlc": ("plant", ("bad_dlc",)),
    "unknown_id": ("plant", ("unknown_id",)),
    "out_of_range": ("plant", ("out_of_range",)),
    "replay": ("plant", ("bad_counter", "stale_tick")),
    "flood": ("plant", ("bad_counter", "stale_tick")),
    "corrupt_meas": ("controller", ("bad_crc",)),
}


@dataclass(frozen=True)
class Sample:
    """One node's resources at one tick: simulated and wall time [s], VmRSS [MiB], open fds."""

    tick: int
    sim_s: float
    wall_s: float
    node: str
    pid: int
    rss_mb: float
    fds: int


# ---- inputs ------------------------------------------------------------------------------------

def validate(hours: float, wind: str, controller: str, plant: str, threads: bool) -> None:
    """Check every input before anything long starts; SpecError (one line) if one is bad.

    ``hours``: > 0, and the run's memory (``MB_PER_SIM_HOUR`` per simulated hour in each process
    that holds the scenario: one with thread nodes; plant, controller and this one with
    processes) must fit in 80 % of MemAvailable.
    """

    if not (math.isfinite(hours) and hours > 0):
        raise SpecError(f"--hours must be a positive number of simulated hours, got {hours}")
    need_mb = hours * MB_PER_SIM_HOUR * (1 if threads else 3)
    avail_mb = _mem_available_mb()
    if avail_mb is not None and need_mb > 0.8 * avail_mb:
        raise SpecError(f"--hours {hours:g} needs about {need_mb / 1024:.1f} GiB "
                        f"({MB_PER_SIM_HOUR:.0f} MB per simulated hour and scenario copy: the 1 ms "
                        f"wind and its temporaries, noise draws, latency record); this machine "
                        f"has {avail_mb / 1024:.1f} GiB available")
    parse_wind(wind)
    parse_controller(controller)
    PlantParams.from_knobs(plant)


def _mem_available_mb() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def fault_plan(profile: str, n_ticks: int, dt_s: float) -> list:
    """The :class:`~bench.orchestration.spec.Fault` list of a profile for a run of ``n_ticks``."""

    if profile not in PROFILES:
        raise SpecError(f"unknown fault profile '{profile}' ({', '.join(PROFILES)})")
    if profile == "none":
        return []
    cycle = n_ticks // max(1, n_ticks // int(round(CYCLE_S / dt_s)))  # whole cycles, >= 5 min
    restart = int(round(RESTART_AFTER_S / dt_s))
    plan = []
    for start in range(0, n_ticks - cycle + 1, cycle):
        for frac, action, count in _STANDARD_CYCLE:
            tick = start + int(frac * cycle)
            payload = _bad_theta_block() if action == "param_block" else ()
            plan.append(Fault(tick, action, count, payload))
            if action == "kill_controller":
                plan.append(Fault(min(tick + restart, n_ticks - 1), "restart_controller"))
    return plan


def _bad_theta_block() -> tuple:
    """A well-formed 12-value theta block (version 65535) whose CRC-32 is off by one bit."""

    theta = tuple(float(v) for v in THETA_S0)
    crc = block_crc32(65535, 4, struct.pack("<12d", *theta)) ^ 1
    return (65535, theta, crc)


def baseline_s(duration_s: float) -> float:
    """Simulated time [s] of the resource-growth baseline (module docstring)."""
    return min(3600.0, max(0.1 * duration_s, duration_s - 3600.0))


# ---- resources ---------------------------------------------------------------------------------

def node_processes(threads: bool) -> list[tuple[str, int]]:
    """(node name, pid) of every process that runs bench nodes."""
    me = os.getpid()
    if threads:
        return [("bench", me)]
    found = [("supervisor", me)]
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid != me:
                continue
            with open(f"/proc/{entry.name}/cmdline", "rb") as f:
                argv = f.read().decode(errors="replace").split("\0")
        except (OSError, IndexError, ValueError):
            continue  # gone meanwhile
        if "--node" in argv[:-1]:
            found.append((f"{argv[argv.index('--node') + 1]}:{entry.name}", int(entry.name)))
    return found


def read_resources(pid: int) -> tuple[float, int] | None:
    """(VmRSS [MiB], open fds) of a process, or None if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            rss_kb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
        return rss_kb / 1024.0, len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, StopIteration, ValueError):
        return None


class TickMonitor:
    """The plant's tick hook: a tqdm bar over simulated time and the resource samples.

    Robust to missed or repeated ticks (with node processes it hears PlantStatus frames). The
    bar counts whole simulated seconds; its rate is the speed-up over real time.
    """

    def __init__(self, n_ticks: int, dt_s: float, threads: bool, progress: bool = True):
        from tqdm import tqdm

        self.n_ticks, self.dt_s, self.threads = n_ticks, dt_s, threads
        self.every = max(1, min(int(round(SAMPLE_EVERY_S / dt_s)), n_ticks // 100))
        self.samples: list[Sample] = []
        self._next_sample = 0
        self._last_sampled = -1
        self._t0 = time.perf_counter()
        self.bar = tqdm(total=round(n_ticks * dt_s), unit="sim-s", desc="soak", file=sys.stderr,
                        disable=not progress, mininterval=1.0, dynamic_ncols=True)

    def __call__(self, k: int) -> None:
        done_s = round(min(k + 1, self.n_ticks) * self.dt_s)
        if done_s > self.bar.n:
            self.bar.update(done_s - self.bar.n)
        k = min(k, self.n_ticks - 1)
        if k > self._last_sampled and (k >= self._next_sample or k == self.n_ticks - 1):
            self.sample(k)
            self._next_sample = (k // self.every + 1) * self.every

    def sample(self, tick: int) -> None:
        wall = time.perf_counter() - self._t0
        for node, pid in node_processes(self.threads):
            got = read_resources(pid)
            if got is not None:
                self.samples.append(Sample(tick, tick * self.dt_s, wall, node, pid, *got))
        self._last_sampled = tick

    def close(self) -> None:
        self.bar.close()


def resource_growth(samples: list[Sample], base_tick: int) -> dict[str, dict]:
    """Per node: first / baseline / last RSS [MiB] and fds; growth for nodes alive at both the
    baseline sample and the run's last sample (None otherwise)."""
    if not samples:
        return {}
    end_tick = max(s.tick for s in samples)
    ticks = sorted({s.tick for s in samples})
    base = next((t for t in ticks if t >= base_tick), end_tick)
    out: dict[str, dict] = {}
    for node in dict.fromkeys(s.node for s in samples):
        mine = [s for s in samples if s.node == node]
        at = {s.tick: s for s in mine}
        row = {"pid": mine[0].pid, "first_sim_h": mine[0].sim_s / 3600.0,
               "last_sim_h": mine[-1].sim_s / 3600.0, "rss_first_mb": mine[0].rss_mb,
               "rss_max_mb": max(s.rss_mb for s in mine), "rss_end_mb": mine[-1].rss_mb,
               "fds_end": mine[-1].fds, "rss_growth_mb": None, "fd_growth": None,
               "rss_growth_mb_per_h": None}
        if base in at and end_tick in at:
            b, e = at[base], at[end_tick]
            row.update(rss_growth_mb=e.rss_mb - b.rss_mb, fd_growth=e.fds - b.fds)
            if e.sim_s > b.sim_s:
                row["rss_growth_mb_per_h"] = row["rss_growth_mb"] * 3600.0 / (e.sim_s - b.sim_s)
        out[node] = row
    return out


def _largest(rows: dict[str, dict], key: str):
    values = [r[key] for r in rows.values() if r[key] is not None]
    return max(values) if values else None


# ---- commands and faults -----------------------------------------------------------------------

def outages(plan: list) -> list[tuple[int, int]]:
    """(kill tick, restart tick) of every controller outage of a fault plan."""
    kills = sorted(f.tick for f in plan if f.action == "kill_controller")
    restarts = sorted(f.tick for f in plan if f.action == "restart_controller")
    return [(k, next((r for r in restarts if r >= k), math.inf)) for k in kills]


def _node_reports(result: dict, role: str) -> list[dict]:
    return [n for n in result["nodes"] if n.get("role") == role]


def command_accounting(result: dict, plan: list) -> dict:
    """Lost and double-applied commands from the plant's and controllers' counters (docstring)."""
    plant = _node_reports(result, "plant")[0]
    ctrls = _node_reports(result, "controller")
    ticks, applied = result["ticks"], result["commands_applied"]
    applied_ticks, timeouts = result["applied_ticks"], result["command_timeouts"]
    windows = outages(plan)
    floods = [f.tick for f in plan if f.action == "flood"]
    lost = excused = after_flood = 0
    takeovers: list[int] = []
    for first, n in plant["timeout_spans"]:
        window = next(((k, r) for k, r in windows if k <= first <= r), None)
        if window is None:
            lost += n
            if any(f <= first <= f + FLOOD_AFTERMATH_TICKS for f in floods):
                after_flood += n
        else:
            excused += n
            if first + n < ticks and window[1] != math.inf:
                takeovers.append(max(0, first + n - window[1]))
    n_controllers = 1 + sum(f.count for f in plan if f.action == "restart_controller")
    sent = result["controller_steps"] if len(ctrls) == n_controllers else None
    foreign = max(0, applied - sent) if sent is not None else 0
    double = max(0, applied - applied_ticks) + max(0, applied_ticks + timeouts - ticks) + foreign
    return {"commands_lost": lost, "commands_double_applied": double,
            "ticks": ticks, "commands_applied": applied, "applied_ticks": applied_ticks,
            "command_timeouts": timeouts, "timeouts_during_outages": excused,
            "lost_after_floods": after_flood,
            "timeout_spans": len(plant["timeout_spans"]), "commands_sent": sent,
            "controller_reports": len(ctrls), "controllers_started": n_controllers,
            "takeover_ticks_max": max(takeovers) if takeovers else None}


def fault_recovery(result: dict, plan: list) -> dict:
    """What the bench recovered from: kills (via the safe law), rejected frames and theta blocks."""

    plant = _node_reports(result, "plant")[0]
    ticks = result["ticks"]
    recovered = 0
    for kill, restart in outages(plan):
        span = next(((f, n) for f, n in plant["timeout_spans"] if kill <= f <= restart), None)
        if span is not None and span[1] >= SAFE_AFTER_TICKS and span[0] + span[1] < ticks:
            recovered += 1
    injected: Counter[tuple] = Counter()
    for f in plan:
        if f.action in _REJECTED_AS:
            injected[_REJECTED_AS[f.action]] += f.count
    kernel_filtered = result["bus"]["interface"] == "socketcan"  # dbc/node.py kernel_filters
    rejected = 0
    for (role, reasons), n in injected.items():
        if kernel_filtered and reasons == ("unknown_id",):
            rejected += n  # the nodes' kernel receive filters drop them before any decoder
            continue
        seen = sum(r.get("frames_rejected_by_reason", {}).get(reason, 0)
                   for r in _node_reports(result, role) for reason in reasons)
        rejected += min(n, seen)
    blocks = sum(r.get("param_rejects", {}).get("block_crc", 0)
                 for r in _node_reports(result, "controller"))
    return {"controller_kills": sum(f.count for f in plan if f.action == "kill_controller"),
            "controller_kills_recovered": min(recovered, plant["safe_law_exits"]),
            "safe_law_entries": plant["safe_law_entries"],
            "safe_law_exits": plant["safe_law_exits"],
            "bad_frames_injected": sum(injected.values()), "bad_frames_rejected": rejected,
            "theta_blocks_injected": sum(f.count for f in plan if f.action == "param_block"),
            "theta_blocks_rejected": blocks}


# ---- the soak ----------------------------------------------------------------------------------

def soak(hours: float, bus, wind: str = "dryden:seed=1", controller: str = "rlmcmc",
         faults: str = "none", seed: int = 1, noise: str = "on", plant: str = "",
         lockstep_timeout_s: float = 0.25, nodes: str = "auto", progress: bool = True) -> dict:
    """Run the soak; returns the ``bench soak --json`` object (plus ``samples``, a list of
    :class:`Sample`, which the report writes to resources.csv and takes out of the JSON)."""

    t_start = time.perf_counter()
    threads = bus.node_threads(nodes)
    validate(hours, wind, controller, plant, threads)
    spec = BenchSpec(wind, controller, hours * 3600.0, plant, noise, seed, "lockstep",
                     lockstep_timeout_s=lockstep_timeout_s)
    dt = spec.plant_params().dt_control_s
    scenario = spec.scenario()
    n_ticks = scenario.n_ticks
    plan = fault_plan(faults, n_ticks, dt)
    offline = scenario.run(controller).metrics
    monitor = TickMonitor(n_ticks, dt, threads, progress)
    try:  # thread nodes reuse the scenario: the wind is sampled once
        result = run_bench(spec, bus, faults=plan, nodes=nodes, tick_hook=monitor,
                           scenario=scenario)
    finally:
        monitor.close()
    growth = resource_growth(monitor.samples, int(math.ceil(baseline_s(spec.duration_s) / dt)))
    commands = command_accounting(result, plan)
    complete = result["ticks"] == n_ticks
    return {
        "sim_hours": result["ticks"] * dt / 3600.0,
        "wall_s": result["wall_s"],
        "rss_growth_mb": _largest(growth, "rss_growth_mb"),
        "fd_growth": _largest(growth, "fd_growth"),
        "commands_lost": commands["commands_lost"],
        "commands_double_applied": commands["commands_double_applied"],
        "energy_rel_diff_vs_offline": (result["energy_elec_J"] / offline["energy_elec_J"] - 1.0
                                       if complete else None),
        "faults_injected": result["faults_injected"],
        "faults_recovered": fault_recovery(result, plan),
        "rss_growth_mb_per_h": _largest(growth, "rss_growth_mb_per_h"),
        "baseline_sim_h": baseline_s(spec.duration_s) / 3600.0,
        "resources": growth,
        "commands": commands,
        "energy_elec_J": result["energy_elec_J"],
        "offline_energy_elec_J": offline["energy_elec_J"],
        "frames_sent": result["frames_sent"], "frames_received": result["frames_received"],
        "frames_rejected": result["frames_rejected"],
        "frames_rejected_by_reason": result["frames_rejected_by_reason"],
        "faults": result["faults"],
        "hours": hours, "wind": wind, "controller": result["controller"], "seed": seed,
        "noise": noise, "plant": plant, "fault_profile": faults, "mode": "lockstep",
        "lockstep_timeout_s": lockstep_timeout_s, "speedup": result["speedup"],
        "wall_total_s": time.perf_counter() - t_start, "bus": result["bus"],
        "interrupted": result["interrupted"],
        "samples": monitor.samples,
    }


def writable_dir(path: str | Path) -> Path:
    """Create ``path`` if needed and prove it writable (before a long run); SpecError if not."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".soak-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise SpecError(f"cannot write to --out {path}: {exc.strerror or exc}") from None
    return out
