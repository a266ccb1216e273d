"""The bench itself on real SocketCAN: plant emulator, controller and recorder as separate OS
processes (`bench run --interface socketcan --nodes processes --mode lockstep`), checked against
`bench simulate`, an independent listener (candump), the kernel's own receive lists, and a
controller process killed with SIGKILL in the middle of a run.

Under qemu TCG every node process needs a minute or more to import numpy/scipy/numba and load its
kernels, so one module fixture runs everything and the tests only compare what it collected:

* `bench simulate` on the same wind, noise seed and controller (the offline reference): in the
  qemu guest of `bench vcan test` it was computed on the host before the boot (bench/guest/vcan.py,
  ``$BENCH_VM_OUT/vcan-reference.json``), elsewhere it runs here;
* on vcan1 (a separate bus) a `bench run` whose controller process (found through
  ``/proc/PID/cmdline``: the child of that `bench run` with ``--node controller``) is killed with
  SIGKILL once the plant reports tick KILL_TICK; a CAN_RAW listener keeps every CtrlCommand and
  PlantStatus frame;
* ``candump -L vcan0``, listening before anything else starts; once the vcan1 run has started
  its plant process, `bench run ... --log` on vcan0; when its plant's first PlantStatus is on the bus, a snapshot of
  ``/proc/net/can/rcvlist_*`` and of the node processes, then a burst of foreign frames (IDs in
  no DBC) that no node but the recorder should receive.

The two runs overlap only where one imports while the other ticks: see the fixture for why.
"""

from __future__ import annotations

import json
import math
import os
import queue
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import cantools
import pytest

from bench.guest import guest, vcan
from dbc.auth import load_key
from dbc.codec import Encoder
from dbc.database import (
    FAULT_BITS,
    MODE_CONTROLLER,
    MODE_DONE,
    MODE_PROTECTION,
    MODE_SAFE_LAW,
    value_table_kind,
)
from dbc.paramblock import param_block_frames
from dbc.protocol import SAFE_AFTER_TICKS
from tests.vcan.conftest import raw_can_socket

REPO = guest.REPO
DBC = REPO / "dbc" / "vawt.dbc"
CANDUMP = shutil.which("candump")

WIND, CONTROLLER, NOISE_SEED = vcan.VCAN_WIND, vcan.VCAN_CONTROLLER, vcan.VCAN_NOISE_SEED
DURATION_S = vcan.VCAN_DURATION_S      # 200 lockstep ticks of 10 ms
TICKS = 200
# The reference run must never time out a tick (a timeout steps with the held command and the
# energies would differ): the plant may wait this long for each command.
LOCKSTEP_TIMEOUT_S = 10.0
KILL_TICK = 60
KILL_LOCKSTEP_TIMEOUT_S = 1.0          # after the kill: 10 such waits, then the safe law
RUN_TIMEOUT_S = 900.0                  # every process of the fixture, from its start (under load
                                       # in the guest, imports alone took 150-300 s per process)
QUIET_S = 0.5
# the module fixture's processes may take RUN_TIMEOUT_S: pytest-timeout's 600 s default (setup
# included) must not cut them off first
pytestmark = [pytest.mark.vcan, pytest.mark.timeout(RUN_TIMEOUT_S + 120.0)]
ENERGY_KEYS = ("energy_star_J", "energy_aero_J", "energy_elec_J", "energy_error_J", "ke_end_J",
               "energy_friction_J", "energy_copper_J", "max_current_A", "max_voltage_V",
               "max_omega_rad_s", "efficiency_aero", "efficiency_elec")
PROBE_ID = 0x7FE
FOREIGN = ([(0x7E5, False, bytes([i] * 8)) for i in range(8)]
           + [(0x18FF_00E5, True, bytes([0xA0 + i] * 8)) for i in range(8)])

CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame
CAN_EFF_FLAG = 0x8000_0000
PLANT_STATUS, CTRL_COMMAND, CTRL_STATUS = 0x130, 0x110, 0x140
# the vcan1 run (the SIGKILL one) runs rlmcmc with a key file and gets, before the kill, a good
# push of version SHIPPED + 1, a good one of SHIPPED + 2, then the first one's frames replayed
# (a recorded push): at these plant status ticks, each once the previous push's version is
# reported (docs/bus.md, parameter block)
PUSH_TICKS = (10, 25, 40)
KILL_CONTROLLER = "rlmcmc"
RCVLISTS = ("rcvlist_all", "rcvlist_fil", "rcvlist_inv", "rcvlist_sff", "rcvlist_eff")
RCVLIST_ROW = re.compile(r"^\s*(\S+)\s+([0-9a-fA-F]+)\s+([0-9a-fA-F]+)\s+(\S+)\s+(\S+)\s+(\d+)"
                         r"\s+(\S+)\s*$")

I_MAX_A = 10.0  # plant-model.md (PlantParams.i_max_a; not imported: numpy costs a minute here)
F_CMD_TIMEOUT = FAULT_BITS["command_timeout"]


# ---- helpers: the kernel's view ------------------------------------------------------------------

Entry = tuple[str, int, int]  # (receive list, can_id, can_mask) as the kernel keeps them


def receive_lists(device: str) -> dict[str, list[Entry]]:
    """The CAN_RAW/BCM receivers registered on ``device``, by socket (the ``userdata`` column is
    the socket's ``struct sock``, hashed by %pK but stable within a boot)."""
    sockets: dict[str, list[Entry]] = defaultdict(list)
    for name in RCVLISTS:
        for line in Path("/proc/net/can", name).read_text().splitlines():
            row = RCVLIST_ROW.match(line)
            if row is None or row.group(1) != device:
                continue
            sockets[row.group(5)].append((name, int(row.group(2), 16), int(row.group(3), 16)))
    return dict(sockets)


def accepts(entries: list[Entry], can_id: int, extended: bool) -> bool:
    """Whether the kernel would queue a data frame with this ID on a socket with ``entries``."""
    word = can_id | (CAN_EFF_FLAG if extended else 0)
    for name, fid, mask in entries:
        if name == "rcvlist_all":
            return True
        hit = (word & mask) == (fid & mask)
        if hit != (name == "rcvlist_inv"):
            return True
    return False


CHILD_MODULES = {"bench.orchestration.child", "bench.recorder.recorder_child"}


def node_processes(parent: int) -> dict[str, int]:
    """PIDs of the `python -m bench.orchestration.child --node ROLE` children of ``parent`` (the
    recorder's: bench.recorder.recorder_child), by role."""
    found: dict[str, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except OSError:  # gone meanwhile
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        args = [a.decode(errors="replace") for a in argv]
        if ppid == parent and CHILD_MODULES & set(args) and "--node" in args:
            found[args[args.index("--node") + 1]] = int(entry)
    return found


def raw_sender(channel: str) -> socket.socket:
    """A CAN_RAW socket that only sends: its empty filter list receives nothing."""
    sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, b"")
    sock.bind((channel,))
    return sock


def send_raw(sock: socket.socket, can_id: int, data: bytes, extended: bool = False) -> None:
    sock.send(CAN_FRAME.pack(can_id | (CAN_EFF_FLAG if extended else 0), len(data),
                             data.ljust(8, b"\0")))


def key(msg: can.Message) -> tuple[int, bool, int, bytes]:
    return (msg.arbitration_id, msg.is_extended_id, msg.dlc, bytes(msg.data))


# ---- helpers: the listeners --------------------------------------------------------------------

class Candump:
    """``candump -L CHANNEL`` as its own process; its lines collected by a thread."""

    def __init__(self, channel: str) -> None:
        assert CANDUMP is not None
        self.proc = subprocess.Popen([CANDUMP, "-L", channel], stdout=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.status_seen = threading.Event()  # the plant's first PlantStatus went by
        self._new = queue.Queue[str]()
        threading.Thread(target=self._collect, daemon=True).start()

    def _collect(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            self._new.put(line)
            if f" {PLANT_STATUS:03X}#" in line:
                self.status_seen.set()

    def wait_listening(self, sock: socket.socket, timeout_s: float = 60.0) -> None:
        """Send probe frames until candump prints one: from then on it sees every frame."""
        deadline = time.monotonic() + timeout_s
        while self._new.empty():
            assert time.monotonic() < deadline, "candump never printed a probe frame"
            send_raw(sock, PROBE_ID, b"")
            time.sleep(0.1)

    def wait_quiet(self, quiet_s: float = QUIET_S, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        count = -1
        while count != len(self.lines) and time.monotonic() < deadline:
            count = len(self.lines)
            time.sleep(quiet_s)

    def stop(self) -> list[str]:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return list(self.lines)


class KillMonitor(threading.Thread):
    """On ``channel``: keeps every CtrlCommand and PlantStatus; SIGKILLs the controller child of
    the `bench run` process once a PlantStatus reports ``kill_tick``. A bare CAN_RAW socket (not
    python-can): under TCG it has to keep up with the run."""

    def __init__(self, channel: str, kill_tick: int) -> None:
        super().__init__(daemon=True)
        # a slow guest must not drop frames: room for the whole run in the socket's queue
        self.sock = raw_can_socket(channel, (CTRL_COMMAND, PLANT_STATUS, CTRL_STATUS))
        self.kill_tick = kill_tick
        self.run_pid: int | None = None
        self.frames: list[tuple[int, bytes]] = []
        self.killed_pid: int | None = None
        self.killed_at_tick: int | None = None
        self.killed_cmdline = ""
        self.kill_error: str | None = None
        self.target: int | None = None
        self.plant_started = threading.Event()
        self.done = threading.Event()
        # (status tick, the ParamVersion a CtrlStatus must have reported first or None, frames)
        self.pushes: list[tuple[int, int | None, list[can.Message]]] = []
        self.version_seen: int | None = None  # the last CtrlStatus.ParamVersion heard
        self.pushed_at: list[int] = []  # the status tick at which each push went out
        self.pushed_index: list[int] = []  # how many frames had been heard by then

    def _recv(self) -> tuple[int, bytes] | None:
        try:
            can_id, length, data = CAN_FRAME.unpack(self.sock.recv(CAN_FRAME.size))
        except (TimeoutError, BlockingIOError):
            return None
        return can_id, data[:length]

    def run(self) -> None:
        while not self.done.is_set():
            frame = self._recv()
            if frame is None:
                continue
            self.frames.append(frame)
            if frame[0] == CTRL_STATUS:
                self.version_seen = int.from_bytes(frame[1][6:8], "little")
            if (frame[0] == PLANT_STATUS and self.killed_pid is None and self.kill_error is None
                    and self.run_pid is not None):
                tick = int.from_bytes(frame[1][3:7], "little")
                self.plant_started.set()
                # a push goes once its tick has come and the controller has reported the
                # previous push's version (under TCG a status can lag a push by 10 ticks)
                while self.pushes and tick >= self.pushes[0][0] and (
                        self.pushes[0][1] in (None, self.version_seen)):
                    for msg in self.pushes.pop(0)[2]:
                        self.sock.send(CAN_FRAME.pack(msg.arbitration_id, msg.dlc,
                                                      bytes(msg.data).ljust(8, b"\0")))
                    self.pushed_at.append(tick)
                    self.pushed_index.append(len(self.frames))
                if self.target is None:
                    self._find_controller(tick)  # once, at the first status: the scan is slow
                elif tick >= self.kill_tick:
                    os.kill(self.target, signal.SIGKILL)
                    self.killed_pid, self.killed_at_tick = self.target, tick

    def _find_controller(self, tick: int) -> None:
        """The controller child of `bench run` (started before the plant, so there by now)."""
        pid = node_processes(self.run_pid).get("controller")
        if pid is None:
            self.kill_error = f"no controller child of bench run {self.run_pid} at tick {tick}"
            return
        self.killed_cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        self.target = pid

    def stop(self) -> list[tuple[int, bytes]]:
        self.done.set()
        self.join(10.0)
        self.sock.setblocking(False)
        while (frame := self._recv()) is not None:
            self.frames.append(frame)
        self.sock.close()
        return self.frames


# ---- the fixture -------------------------------------------------------------------------------

@dataclass
class Job:
    """One subprocess of the fixture, its stdout and stderr in files."""

    name: str
    argv: list[str]
    out_dir: Path
    proc: subprocess.Popen | None = None
    started: float = 0.0
    ended: float | None = None

    def start(self) -> Job:
        self.started = time.monotonic()
        with (self.out_dir / f"{self.name}.out").open("w") as out, \
                (self.out_dir / f"{self.name}.err").open("w") as err:
            self.proc = subprocess.Popen(self.argv, cwd=REPO, stdin=subprocess.DEVNULL,
                                         stdout=out, stderr=err)
        return self

    def poll(self) -> bool:
        """True once the process has ended."""
        assert self.proc is not None
        if self.proc.poll() is not None and self.ended is None:
            self.ended = time.monotonic()
        return self.ended is not None

    @property
    def wall_s(self) -> float:
        return (self.ended or time.monotonic()) - self.started

    def json(self) -> dict:
        assert self.proc is not None
        err = (self.out_dir / f"{self.name}.err").read_text()
        assert self.proc.returncode == 0, (
            f"{self.name} exited with {self.proc.returncode}: {err.strip()[-2000:]}")
        lines = (self.out_dir / f"{self.name}.out").read_text().strip().splitlines()
        assert lines, f"{self.name} printed nothing; stderr: {err.strip()[-2000:]}"
        return json.loads(lines[-1])

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def bench_run(name: str, channel: str, out_dir: Path, lockstep_timeout_s: float,
              log: bool, controller: str = CONTROLLER, key_file: Path | None = None) -> Job:
    argv = [sys.executable, "-m", "bench", "run", "--interface", "socketcan", "--channel", channel,
            "--nodes", "processes", "--mode", "lockstep", "--wind", WIND, "--controller",
            controller, "--duration", str(DURATION_S), "--seed", str(NOISE_SEED), "--noise", "on",
            "--lockstep-timeout", str(lockstep_timeout_s), "--json"]
    if key_file is not None:
        argv += ["--key-file", str(key_file)]
    if log:
        argv += ["--log", str(out_dir / f"{name}.mcap")]
    return Job(name, argv, out_dir)


@dataclass
class Collected:
    out_dir: Path
    reference: dict
    main: dict
    jobs: dict[str, Job]
    candump: list[str]
    baseline: dict[str, list[Entry]]
    during: dict[str, list[Entry]]
    children: dict[str, int]
    run_pid: int
    mem_available_mb: float | None
    kill: dict | None = None
    kill_frames: list[tuple[int, bytes]] = field(default_factory=list)
    killed_pid: int | None = None
    killed_at_tick: int | None = None
    kill_error: str | None = None
    pushed_at: list[int] = field(default_factory=list)
    pushed_index: list[int] = field(default_factory=list)
    killed_cmdline: str = ""
    fixture_wall_s: float = 0.0


def _mem_available_mb() -> float | None:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) / 1024
    return None


def _shipped_theta() -> tuple[list[float], int]:
    """The shipped rlmcmc theta and its version, read as JSON (controller/thetas.py would import
    numba into this light test process)."""
    doc = json.loads(max((REPO / "controller" / "data").glob("theta_S*.json")).read_text())
    return doc["theta"], int(doc["version"])


def _pushes(key) -> list[tuple[int, int | None, list[can.Message]]]:
    """Push A (version v + 1, freshness 1), push B (v + 2, freshness 2) once v + 1 is reported,
    then A's very frames again once v + 2 is: a recorded push replayed, which the controller
    must reject as stale."""
    theta, version = _shipped_theta()
    enc = Encoder()
    first = param_block_frames(enc, version + 1, theta, key=key, freshness=1)
    second = param_block_frames(enc, version + 2, theta, key=key, freshness=2)
    return list(zip(PUSH_TICKS, (None, version + 1, version + 2), (first, second, first)))


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Collected]:
    if CANDUMP is None:
        pytest.fail("candump is missing: apt-get install can-utils (the guest uses the host's)")
    t0 = time.monotonic()
    out_dir = tmp_path_factory.mktemp("bench")
    with_kill = guest.socketcan_problem("vcan1") is None
    sender = raw_sender("vcan0")
    dump = Candump("vcan0")
    jobs: dict[str, Job] = {}
    monitor: KillMonitor | None = None
    try:
        dump.wait_listening(sender)
        baseline = receive_lists("vcan0")
        if with_kill:
            monitor = KillMonitor("vcan1", KILL_TICK)
            key_file = out_dir / "param.key"
            key_file.write_bytes(os.urandom(32))
            key_file.chmod(0o600)
            monitor.pushes = _pushes(load_key(key_file))
            monitor.start()
        host_reference = vcan.host_reference()
        if host_reference is None:
            jobs["simulate"] = Job("simulate", [sys.executable, "-m", "bench",
                                                *vcan.reference_args()], out_dir).start()
        if monitor is not None:
            jobs["kill"] = bench_run("kill", "vcan1", out_dir, KILL_LOCKSTEP_TIMEOUT_S,
                                     log=False, controller=KILL_CONTROLLER,
                                     key_file=key_file).start()
            monitor.run_pid = jobs["kill"].proc.pid
        main_job = bench_run("main", "vcan0", out_dir, LOCKSTEP_TIMEOUT_S, log=True)
        during: dict[str, list[Entry]] | None = None
        children: dict[str, int] = {}
        mem = None
        deadline = t0 + RUN_TIMEOUT_S
        next_scan = 0.0
        while "main" not in jobs or not all(job.poll() for job in jobs.values()):
            # The vcan0 run starts once the vcan1 run's plant ticks (its node processes have
            # imported everything by then; bench run starts them all at once, so the mere plant
            # process says nothing): the vcan0 run's imports overlap the vcan1 run's seconds of
            # ticks, and the guest's 2 GB and 2 vCPUs never hold eight importing processes. (A
            # recorder that shares the guest's 2 vCPUs with busy processes falls behind the bus:
            # up to 1.2 s in CI, which overflowed the kernel's default ~200-frame socket queue
            # and lost 157 frames; its 8 MiB queue and its drain at close now keep them all.)
            if "main" not in jobs and time.monotonic() >= next_scan:
                next_scan = time.monotonic() + 1.0
                if (monitor is None or monitor.plant_started.is_set()
                        or jobs["kill"].poll()):
                    jobs["main"] = main_job.start()
            if (during is None and "main" in jobs and dump.status_seen.is_set()
                    and not jobs["main"].poll()):
                # the plant runs: every node of the vcan0 run has its socket open now
                during = receive_lists("vcan0")
                children = node_processes(jobs["main"].proc.pid)
                mem = _mem_available_mb()
                for can_id, extended, data in FOREIGN:
                    send_raw(sender, can_id, data, extended)
                    time.sleep(0.01)
            assert time.monotonic() < deadline, (
                f"still running after {RUN_TIMEOUT_S:g} s: "
                f"{[n for n, j in jobs.items() if not j.poll()]} (logs in {out_dir})")
            time.sleep(0.05)
        reference = host_reference or jobs["simulate"].json()
        main = jobs["main"].json()
        assert during is not None, "the vcan0 run ended before candump saw a PlantStatus frame"
        dump.wait_quiet()
        collected = Collected(
            out_dir=out_dir, reference=reference, main=main, jobs=jobs, candump=dump.stop(),
            baseline=baseline, during=during, children=children, run_pid=jobs["main"].proc.pid,
            mem_available_mb=mem)
        if monitor is not None:
            collected.kill_frames = monitor.stop()
            collected.kill = jobs["kill"].json()
            collected.killed_pid, collected.killed_at_tick = monitor.killed_pid, monitor.killed_at_tick
            collected.kill_error = monitor.kill_error
            collected.pushed_at = monitor.pushed_at
            collected.pushed_index = monitor.pushed_index
            collected.killed_cmdline = monitor.killed_cmdline
            monitor = None
        collected.fixture_wall_s = time.monotonic() - t0
        yield collected
    finally:
        for job in jobs.values():
            job.kill()  # only if still running (a failed fixture)
        if monitor is not None:
            monitor.stop()
        dump.stop()
        sender.close()


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC), strict=True)


def _dumped(lines: list[str], path: Path) -> list[can.Message]:
    """candump's frames in the order it received them, probes left out."""
    path.write_text("".join(lines))
    return [m for m in can.LogReader(path) if m.arbitration_id != PROBE_ID]


def _recorded(runs: Collected) -> list[can.Message]:
    from dbc.mcap_reader import read_raw, to_can_message

    return [to_can_message(frame) for _, frame in read_raw(runs.main["log"])]


def _missing(heard: list[can.Message], recorded: list[can.Message]) -> list[int]:
    """Indices into ``heard`` of the frames ``recorded`` lacks (matching each ID's frames in
    order: E2E counters and CRCs make consecutive frames of one ID differ)."""
    todo: dict[int, deque] = defaultdict(deque)
    for m in recorded:
        todo[m.arbitration_id].append(key(m))
    lost = []
    for i, m in enumerate(heard):
        queue_ = todo[m.arbitration_id]
        if queue_ and queue_[0] == key(m):
            queue_.popleft()
        else:
            lost.append(i)
    return lost


def _describe(heard: list[can.Message], lost: list[int]) -> str:
    """The lost frames as runs of consecutive positions: where, which IDs, how long before the
    last frame on the bus (a tail means the recorder stopped early, gaps a full socket queue)."""
    runs_, start = [], 0
    for j in range(1, len(lost) + 1):
        if j == len(lost) or lost[j] != lost[j - 1] + 1:
            runs_.append(lost[start:j])
            start = j
    end = heard[-1].timestamp
    parts = []
    for run in runs_[:8]:
        ids = Counter(f"{heard[i].arbitration_id:03X}" for i in run)
        parts.append(f"positions {run[0]}..{run[-1]} ({len(run)} frames, "
                     f"{end - heard[run[0]].timestamp:.2f} s before the last frame, {dict(ids)})")
    return "; ".join(parts) + (" ..." if len(runs_) > 8 else "")


# ---- 1. three processes in lockstep = bench simulate ---------------------------------------------

def test_three_node_processes_in_lockstep_equal_bench_simulate(
        runs: Collected, timing_note: Callable[[str], None]) -> None:
    main, ref = runs.main, runs.reference
    jobs = runs.jobs
    simulate = f"{jobs['simulate'].wall_s:.0f} s" if "simulate" in jobs else "on the host"
    timing_note(
        f"bench on vcan0 ({WIND}, {DURATION_S:g} s, {TICKS} lockstep ticks): `bench run` "
        f"{jobs['main'].wall_s:.0f} s wall ({main['wall_total_s']:.0f} s in run_bench, "
        f"{main['wall_s']:.1f} s of lockstep ticks: {main['wall_s'] / TICKS * 1e3:.0f} ms a tick,"
        f" command latency p50 {main['latency_ms']['p50']:.1f} ms, "
        f"p99 {main['latency_ms']['p99']:.1f} ms); `bench simulate` {simulate};"
        f" module fixture {runs.fixture_wall_s:.0f} s; MemAvailable during the run "
        f"{runs.mem_available_mb:.0f} MiB")
    assert main["bus"] == {"interface": "socketcan", "channel": "vcan0", "source": "arguments",
                           "nodes": "processes"}
    # three separate OS processes, children of `bench run`, none of them this test process
    pids = runs.children
    assert set(pids) == {"plant", "controller", "recorder"}, pids
    assert len(set(pids.values())) == 3 and not {os.getpid(), runs.run_pid} & set(pids.values())
    # the node processes loaded their numba kernels from the cache the host pre-warmed (bench vm
    # --prewarm): compiling under TCG would have cost them minutes
    jit = {n["role"]: (n["jit_cache_hits"], n["jit_cache_misses"]) for n in main["nodes"]
           if n["role"] in ("plant", "controller")}
    timing_note(f"numba kernels in the node processes (cache hits, misses): {jit}")
    assert all(hits > 0 and misses == 0 for hits, misses in jit.values()), jit

    assert main["ticks"] == TICKS and main["mode"] == "lockstep"
    assert main["commands_applied"] == main["applied_ticks"] == main["controller_steps"] == TICKS
    assert main["command_timeouts"] == 0, "a tick timed out: raise LOCKSTEP_TIMEOUT_S"
    assert main["faults"] == ref["faults"] == []

    diffs = {k: abs(main[k] - ref[k]) / max(abs(ref[k]), 1e-300) for k in ENERGY_KEYS}
    worst = max(diffs, key=diffs.get)
    exact = sum(main[k] == ref[k] for k in ENERGY_KEYS)
    where = "in this guest" if "simulate" in jobs else "on the host"
    timing_note(f"bench run (3 processes, vcan0) vs bench simulate {where}: "
                f"{exact}/{len(ENERGY_KEYS)} "
                f"metrics bit-identical, largest relative difference {diffs[worst]:.3g} ({worst}); "
                f"energy_elec_J {main['energy_elec_J']!r} vs {ref['energy_elec_J']!r}")
    for k in ENERGY_KEYS:
        assert math.isclose(main[k], ref[k], rel_tol=1e-3), (k, main[k], ref[k])
    assert exact == len(ENERGY_KEYS), {k: (main[k], ref[k]) for k in ENERGY_KEYS if main[k] != ref[k]}


# ---- 2. the recorder's MCAP = what candump heard -------------------------------------------------

def test_recorder_mcap_equals_what_candump_heard(runs: Collected, db, tmp_path: Path,
                                                 timing_note: Callable[[str], None]) -> None:
    from dbc.mcap_reader import file_status, read_decoded, read_metadata

    dumped = _dumped(runs.candump, tmp_path / "candump.log")
    recorded = _recorded(runs)
    files = runs.main["log"]
    assert [file_status(f).complete for f in files] == [True] * len(files)
    meta = read_metadata(files[0])["bench"]
    assert (meta["wind"], meta["controller"], meta["seed"]) == (WIND, CONTROLLER, str(NOISE_SEED))

    # same frames, same count
    n_bench = 3 * TICKS + 2 + TICKS + math.ceil(TICKS / 10)  # plant, DONE x2, commands, status
    assert len(dumped) == n_bench + len(FOREIGN), "candump did not hear the whole run"
    lost = _missing(dumped, recorded)
    assert not lost, f"the recorder lacks {len(lost)} of the {len(dumped)} frames candump heard: " \
        + _describe(dumped, lost)
    assert len(recorded) == len(dumped), "the recorder has frames candump did not hear"
    assert Counter(map(key, recorded)) == Counter(map(key, dumped))
    # the kernel stamps a frame once, so both receivers carry the same time: candump prints it
    # truncated to µs, python-can's float seconds carry about 0.24 µs
    by_time = sorted(dumped, key=lambda m: m.timestamp)
    assert [key(m) for m in recorded] == [key(m) for m in by_time]
    worst_us = max(abs(a.timestamp - b.timestamp) for a, b in zip(recorded, by_time)) * 1e6
    assert worst_us < 2.0, f"timestamps differ by up to {worst_us:.1f} µs"
    # same order per ID, in the order candump received them
    for can_id in {m.arbitration_id for m in dumped}:
        assert ([key(m) for m in recorded if m.arbitration_id == can_id]
                == [key(m) for m in dumped if m.arbitration_id == can_id]), hex(can_id)
    swapped = sum(a is not b for a, b in zip(dumped, by_time))
    timing_note(f"recorder vs candump on vcan0: {len(recorded)} frames equal (bytes, per-ID order,"
                f" kernel timestamps within {worst_us:.2f} µs); candump's arrival order differs "
                f"from timestamp order at {swapped} positions")

    # decoded: the recorder's JSON channels = cantools on candump's frames, message by message
    # (names for a VAL_ table of kind Names; Numbers and Bits tables stay numbers, docs/bus.md)
    for message in db.messages:
        named = {s.name for s in message.signals if value_table_kind(s) == "Names"}
        expected = []
        for m in dumped:
            if m.arbitration_id == message.frame_id and not m.is_extended_id:
                values = message.decode(bytes(m.data), decode_choices=True, scaling=True)
                expected.append({k: (str(v) if k in named else v.value) if isinstance(
                    v, cantools.database.namedsignalvalue.NamedSignalValue) else v
                    for k, v in values.items()})
        assert [v for _, v in read_decoded(files, message.name)] == expected, message.name
    stats = next(n for n in runs.main["nodes"] if n["role"] == "recorder")["recorder_stats"]
    assert stats["frames"] == len(dumped) and stats["unknown_id"] == len(FOREIGN)
    assert stats["decode_errors"] == 0 and stats["write_errors"] == 0


# ---- 3. kernel-side filters ----------------------------------------------------------------------

def _node_sockets(runs: Collected) -> dict[str, list[Entry]]:
    """The receivers that appeared on vcan0 with the run (this module's own were there before)."""
    return {s: e for s, e in runs.during.items() if s not in runs.baseline}


def _universe(db) -> list[tuple[int, bool]]:
    ids = [(m.frame_id, False) for m in db.messages]
    ids += [(m.frame_id, True) for m in db.messages]  # same numbers as extended IDs: not ours
    return ids + sorted({(i, e) for i, e, _ in FOREIGN})


def _show(entries: list[Entry]) -> str:
    return "+".join("any" if name == "rcvlist_all" else
                    f"{name.removeprefix('rcvlist_')}:{fid:03X}/{mask:X}"
                    for name, fid, mask in sorted(entries))


def test_every_node_has_its_own_socket_and_the_recorder_hears_everything(
        runs: Collected, db, timing_note: Callable[[str], None]) -> None:
    sockets = _node_sockets(runs)
    timing_note("kernel receive lists on vcan0 during the run, one entry per node socket: "
                + ", ".join(_show(e) for e in sockets.values()))
    assert all(set(s) != {"0"} for s in sockets), "the kernel hides socket pointers (kptr_restrict)"
    assert len(sockets) == 3, f"expected one CAN_RAW socket per node: {sockets}"
    universe = _universe(db)
    hears_all = [s for s, e in sockets.items() if all(accepts(e, i, x) for i, x in universe)]
    assert hears_all, "no node socket receives every frame: the recorder would miss some"
    recorder = next(n for n in runs.main["nodes"] if n["role"] == "recorder")
    timing_note(f"recorder on vcan0: receive queue {recorder['receive_buffer_bytes']} B, fell "
                f"up to {recorder['max_lag_s']:.2f} s behind, {recorder['frames_drained']} frames "
                "drained after the run")
    # as root (the guest) SO_RCVBUFFORCE grants the 8 MiB asked for (reported doubled); others
    # get SO_RCVBUF up to net.core.rmem_max
    assert recorder["receive_buffer_bytes"] >= (8 * 1024 * 1024 if os.geteuid() == 0 else 1)
    heard = _dumped(runs.candump, runs.out_dir / "all.log")
    assert recorder["frames_received"] == len(heard), (
        f"the recorder node received {recorder['frames_received']} of {len(heard)} frames: "
        + _describe(heard, _missing(heard, _recorded(runs))))


def test_plant_and_controller_receive_only_their_frames_through_kernel_filters(
        runs: Collected, db) -> None:
    universe = _universe(db)
    wanted = {role: {(m.frame_id, False) for m in db.messages if role.capitalize() in m.receivers}
              for role in ("plant", "controller")}
    problems = []
    accepted = sorted((sorted(k for k in universe if accepts(e, *k)) for e in
                       _node_sockets(runs).values()), key=len)
    if accepted != sorted([sorted(wanted["plant"]), sorted(wanted["controller"]),
                           sorted(universe)], key=len):
        problems.append("kernel receive lists of the node sockets on vcan0: " + ", ".join(
            _show(e) for e in _node_sockets(runs).values()))
    heard = _dumped(runs.candump, runs.out_dir / "filters.log")
    for role in ("plant", "controller"):
        node = next(n for n in runs.main["nodes"] if n["role"] == role)
        on_bus = sum((m.arbitration_id, m.is_extended_id) in wanted[role] for m in heard)
        foreign = node["frames_rejected_by_reason"]["unknown_id"]
        # the last frames of a run may come after a node closed its bus
        if foreign or not on_bus - 2 <= node["frames_received"] <= on_bus:
            problems.append(f"the {role} received {node['frames_received']} frames, {on_bus} of "
                            f"its IDs were on the bus, {foreign} unknown_id rejects")
    assert not problems, "; ".join(problems)


# ---- 4. a controller killed with SIGKILL ---------------------------------------------------------

def test_sigkilled_controller_process_leaves_the_plant_in_its_safe_law(
        runs: Collected, vcan1: str, db, timing_note: Callable[[str], None]) -> None:
    assert runs.kill is not None, "the vcan1 run did not take place"
    assert runs.kill_error is None, runs.kill_error
    assert runs.killed_pid is not None and "--node controller" in runs.killed_cmdline
    run = runs.kill
    # the run completes: every tick, the plant's DONE, exit status 0 (Job.json checked it)
    assert run["ticks"] == TICKS and run["bus"]["channel"] == vcan1
    assert "command_timeout" in run["faults"]
    assert not any(n["role"] == "controller" for n in run["nodes"]), "the killed controller reported"

    decoded = [(can_id, db.decode_message(can_id, data, decode_choices=False))
               for can_id, data in runs.kill_frames]
    commands = [s["TickEcho"] for i, s in decoded if i == CTRL_COMMAND]
    status = [s for i, s in decoded if i == PLANT_STATUS]
    last = max(commands)
    assert last + SAFE_AFTER_TICKS + 1 < TICKS, f"the kill came too late to be mid-run: {last}"
    assert last >= KILL_TICK - 1 and commands == list(range(last + 1)), "commands lost before"
    ticks = [s["Tick"] for s in status if s["PlantMode"] != MODE_DONE]
    assert ticks == list(range(TICKS)), "the plant skipped or repeated a status frame"
    assert [s["PlantMode"] for s in status[TICKS:]] == [MODE_DONE, MODE_DONE]
    safe = [s["Tick"] for s in status[:TICKS]
            if s["PlantMode"] in (MODE_SAFE_LAW, MODE_PROTECTION) and s["Faults"] & F_CMD_TIMEOUT]
    assert safe, "no PlantStatus ever reported the safe law after the kill"
    first = safe[0]
    # the plant applies its safe law in the 10th period without a command (first_safe_tick) and
    # the next PlantStatus says so; from then on every status frame does
    timing_note(f"SIGKILL of the controller (pid {runs.killed_pid}) at plant tick "
                f"{runs.killed_at_tick}: last command answered tick {last}, safe law from tick "
                f"{run['first_safe_tick']} (PlantStatus {first}: SAFE_LAW + command-timeout bit),"
                f" {run['safe_law_ticks']} ticks under it; run {runs.jobs['kill'].wall_s:.0f} s")
    assert run["first_safe_tick"] - last <= SAFE_AFTER_TICKS
    assert first == run["first_safe_tick"] + 1
    assert safe == list(range(first, TICKS))
    assert all(s["PlantMode"] == MODE_CONTROLLER and not s["Faults"] & F_CMD_TIMEOUT
               for s in status[1:first]), "safe mode before the controller fell silent"
    assert run["safe_law_ticks"] == TICKS - run["first_safe_tick"]
    assert run["safe_law_entries"] == 1
    assert run["max_current_A"] <= I_MAX_A + 1e-9


# ---- 6. authenticated pushes over vcan1: a good one applies, a replayed one does not ----------

def test_a_pushed_theta_runs_and_a_replayed_push_is_rejected_on_socketcan(
        runs: Collected, timing_note: Callable[[str], None]) -> None:
    """The SIGKILL run's rlmcmc controller (a node process with a key file) gets two good pushes
    (versions v + 1, v + 2) and then the first push's frames again; CtrlStatus.ParamVersion, as
    the controller reports it on the bus, goes v -> v + 1 -> v + 2 and never back to v + 1."""
    if runs.kill is None:
        pytest.skip("vcan1 is not up: no second run")
    _, shipped = _shipped_theta()
    assert len(runs.pushed_at) == len(PUSH_TICKS), f"pushes sent at {runs.pushed_at}"
    versions = [int.from_bytes(data[6:8], "little") for can_id, data in runs.kill_frames
                if can_id == CTRL_STATUS]
    changes = [v for i, v in enumerate(versions) if i == 0 or v != versions[i - 1]]
    after_replay = [int.from_bytes(data[6:8], "little")
                    for can_id, data in runs.kill_frames[runs.pushed_index[-1]:]
                    if can_id == CTRL_STATUS]
    timing_note(f"pushes on vcan1 at status ticks {runs.pushed_at} (the third replays the first):"
                f" CtrlStatus.ParamVersion {changes} over {len(versions)} status frames, "
                f"{after_replay} after the replay")
    assert changes == [shipped, shipped + 1, shipped + 2], changes
    assert after_replay and set(after_replay) == {shipped + 2}, after_replay
