"""The resource side of `bench soak` (decisions: docs/cli.md "bench soak", "Decisions"): samples
of every node process's RSS and open file descriptors, taken by the plant's tick hook, and their
growth from the baseline to the end."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from controller.c.build import cache_dir
from learner.progress import progress_bar

SAMPLE_EVERY_S = 60.0      # resource sample period [simulated s], at most (run / 100 if shorter)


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


def baseline_s(duration_s: float) -> float:
    """Simulated time [s] of the resource-growth baseline (docs/cli.md "bench soak",
    "Resources")."""
    return min(3600.0, max(0.1 * duration_s, duration_s - 3600.0))


def node_processes(threads: bool) -> list[tuple[str, int]]:
    """(node name, pid) of every process that runs bench nodes: with processes, this one
    (``supervisor``) and its children ``... --node ROLE`` and the C node (``controller``)."""
    me = os.getpid()
    if threads:
        return [("bench", me)]
    found = [("supervisor", me)]
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        if parent_pid(int(entry.name)) != me:
            continue
        try:
            with open(f"/proc/{entry.name}/cmdline", "rb") as f:
                argv = f.read().decode(errors="replace").split("\0")
        except OSError:
            continue  # gone meanwhile
        if "--node" in argv[:-1]:
            found.append((f"{argv[argv.index('--node') + 1]}:{entry.name}", int(entry.name)))
        elif is_c_node(argv[0]):
            found.append((f"controller:{entry.name}", int(entry.name)))
    return found


def parent_pid(pid: int) -> int | None:
    """The parent of process ``pid`` (None once it is gone): field 4 of /proc/PID/stat, read
    after the command name's closing parenthesis (a name may hold spaces and parentheses)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


def is_c_node(program: str) -> bool:
    """True for the C controller node's program: controller.c.child replaces itself (execv)
    with the build's ``<cache>/cnode/<build>/node`` (controller.c.build.cache_dir), so its argv[0]
    is that path."""
    path = Path(program)
    return path.name == "node" and path.parent.parent == cache_dir()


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
        self.n_ticks, self.dt_s, self.threads = n_ticks, dt_s, threads
        self.every = max(1, min(int(round(SAMPLE_EVERY_S / dt_s)), n_ticks // 100))
        self.samples: list[Sample] = []
        self._next_sample = 0
        self._last_sampled = -1
        self._t0 = time.perf_counter()
        self.bar = progress_bar(total=round(n_ticks * dt_s), unit="sim-s", desc="soak",
                                disable=not progress, mininterval=1.0)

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
    """Per node: first / baseline / last RSS [MiB] and fds; growth from the baseline sample to
    the node's last one, for nodes alive at the baseline and to the run's end: at its last
    sample or the one before (the C node ends as soon as the plant reports DONE, before the
    last tick's sample); None otherwise (e.g. a controller killed mid-run)."""
    if not samples:
        return {}
    ticks = sorted({s.tick for s in samples})
    end_tick = ticks[-1]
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
        last = mine[-1].tick
        to_the_end = last == end_tick or (len(ticks) > 1 and last == ticks[-2] > base)
        if base in at and to_the_end:
            b, e = at[base], mine[-1]
            row.update(rss_growth_mb=e.rss_mb - b.rss_mb, fd_growth=e.fds - b.fds)
            if e.sim_s > b.sim_s:
                row["rss_growth_mb_per_h"] = row["rss_growth_mb"] * 3600.0 / (e.sim_s - b.sim_s)
        out[node] = row
    return out


def largest(rows: dict[str, dict], key: str):
    values = [r[key] for r in rows.values() if r[key] is not None]
    return max(values) if values else None
