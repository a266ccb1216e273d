"""The C controller node (controller/c/, docs/c-controller.md) on real SocketCAN: `bench run
--controller c:kw2` with the plant emulator as its own process, in lockstep.

Two runs at once, one module fixture (under qemu TCG the plant process alone imports for a minute
or more, the C node starts in milliseconds):

* on vcan0 a 200-tick run of the test_vcan_bench.py scenario (WIND, NOISE_SEED, DURATION_S),
  whose energies must be within 0.1 % of `bench simulate` with kw2 (REFERENCE below: the figures
  `bench simulate` gives on the host, which tests/test_c_controller.py checks are still what it
  gives, so they cannot go stale; running `bench simulate` here would cost minutes of imports);
* on vcan1 the same run whose C node process is killed with SIGKILL once the plant reports
  KILL_TICK: the plant's safe law must take over after 10 silent periods, as with the Python node.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bench import guest

REPO = guest.REPO
WIND, NOISE_SEED, DURATION_S, TICKS = "dryden:seed=3", 5, 2.0, 200  # test_vcan_bench.py's run
# `bench simulate --wind dryden:seed=3 --controller kw2 --duration 2 --seed 5 --json` on the host
REFERENCE_FILE = Path(__file__).with_name("c_node_reference.json")
ENERGY_TOLERANCE = 1e-3  # the 0.1 %
LOCKSTEP_TIMEOUT_S = 10.0  # the reference run must never time out a tick
KILL_TICK = 60
KILL_LOCKSTEP_TIMEOUT_S = 1.0
SAFE_AFTER_TICKS = 10  # docs/bus.md: 10 silent periods, then the plant's safe law
RUN_TIMEOUT_S = 600.0
PLANT_STATUS = 0x130
CAN_FRAME = struct.Struct("=IB3x8s")
pytestmark = [pytest.mark.vcan, pytest.mark.timeout(RUN_TIMEOUT_S + 60.0)]


def c_node_pid(parent: int) -> int | None:
    """The PID of the C node among the children of ``parent`` (after its exec the process runs
    the built program ``.cache/cnode/.../node``)."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            argv0 = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")[0].decode()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == parent and argv0.endswith("/node") \
                and "cnode" in argv0:
            return int(entry)
    return None


class Killer(threading.Thread):
    """On ``channel``: SIGKILLs the C node of the `bench run` ``run_pid`` at plant tick
    ``kill_tick`` (a bare CAN_RAW socket that hears only PlantStatus)."""

    def __init__(self, channel: str, kill_tick: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        self.sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER,
                             struct.pack("=II", PLANT_STATUS, 0x7FF | 0x8000_0000))
        self.sock.settimeout(0.2)
        self.sock.bind((channel,))
        self.kill_tick = kill_tick
        self.run_pid: int | None = None
        self.killed: tuple[int, int, int] | None = None  # (pid, tick, exit signal)
        self.error: str | None = None
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set() and self.killed is None and self.error is None:
            try:
                _, _, data = CAN_FRAME.unpack(self.sock.recv(CAN_FRAME.size))
            except (TimeoutError, BlockingIOError):
                continue
            tick = int.from_bytes(data[3:7], "little")
            if tick >= self.kill_tick and self.run_pid is not None:
                pid = c_node_pid(self.run_pid)
                if pid is None:
                    self.error = f"no C node child of bench run {self.run_pid} at tick {tick}"
                    return
                os.kill(pid, signal.SIGKILL)
                self.killed = (pid, tick, signal.SIGKILL)

    def stop(self) -> None:
        self.done.set()
        self.join(10.0)
        self.sock.close()


def bench_run(channel: str, lockstep_timeout_s: float, out: Path) -> subprocess.Popen:
    argv = [sys.executable, "-m", "bench", "run", "--interface", "socketcan", "--channel",
            channel, "--wind", WIND, "--controller", "c:kw2", "--duration", str(DURATION_S),
            "--seed", str(NOISE_SEED), "--noise", "on", "--lockstep-timeout",
            str(lockstep_timeout_s), "--json"]
    with out.with_suffix(".out").open("w") as stdout, out.with_suffix(".err").open("w") as err:
        return subprocess.Popen(argv, cwd=REPO, stdin=subprocess.DEVNULL, stdout=stdout,
                                stderr=err)


def result(proc: subprocess.Popen, out: Path) -> dict:
    assert proc.returncode == 0, (f"bench run exited {proc.returncode}: "
                                  f"{out.with_suffix('.err').read_text()[-2000:]}")
    return json.loads(out.with_suffix(".out").read_text())


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Both runs at once: {"main", "kill", "killed", "wall_s"}."""
    guest_dir = tmp_path_factory.mktemp("cnode")
    t0 = time.monotonic()
    killer = Killer("vcan1", KILL_TICK)
    killer.start()
    procs = {"main": bench_run("vcan0", LOCKSTEP_TIMEOUT_S, guest_dir / "main"),
             "kill": bench_run("vcan1", KILL_LOCKSTEP_TIMEOUT_S, guest_dir / "kill")}
    killer.run_pid = procs["kill"].pid
    try:
        for name, proc in procs.items():
            proc.wait(timeout=max(1.0, RUN_TIMEOUT_S - (time.monotonic() - t0)))
    finally:
        killer.stop()
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
    assert killer.error is None, killer.error
    return {"main": result(procs["main"], guest_dir / "main"),
            "kill": result(procs["kill"], guest_dir / "kill"), "killed": killer.killed,
            "wall_s": time.monotonic() - t0}


def test_c_kw2_lockstep_energies_match_simulate(runs: dict, timing_note) -> None:
    main = runs["main"]
    reference = json.loads(REFERENCE_FILE.read_text())
    node = next(n for n in main["nodes"] if n.get("role") == "controller")
    assert node["implementation"] == "c" and node["policy"] == "c:kw2"
    assert main["ticks"] == TICKS and main["command_timeouts"] == 0
    assert node["steps"] == TICKS and main["frames_rejected"] == 0
    assert main["safe_law_ticks"] == 0
    worst = 0.0
    for key in ("energy_star_J", "energy_aero_J", "energy_elec_J", "energy_friction_J",
                "energy_copper_J", "ke_end_J"):
        rel = abs(main[key] - reference[key]) / abs(reference[key])
        worst = max(worst, rel)
        assert rel <= ENERGY_TOLERANCE, (key, main[key], reference[key])
    timing_note(f"C node (c:kw2) on vcan0, 200 lockstep ticks: energies vs bench simulate "
                f"max relative difference {worst:.2e}; both C node runs {runs['wall_s']:.0f} s")


def test_c_node_sigkill_plant_safe_law_takes_over(runs: dict) -> None:
    kill = runs["kill"]
    assert runs["killed"] is not None, "the C node was never killed"
    _, killed_tick, _ = runs["killed"]
    assert kill["ticks"] == TICKS
    assert kill["safe_law_entries"] == 1
    first = kill["first_safe_tick"]
    # the command of the kill tick may still have gone out; then 10 silent periods
    assert killed_tick + SAFE_AFTER_TICKS - 1 <= first <= killed_tick + SAFE_AFTER_TICKS + 2, (
        first, killed_tick)
    assert kill["safe_law_ticks"] == TICKS - first
    assert "command_timeout" in kill["faults"]
    assert not any(n.get("role") == "controller" for n in kill["nodes"])  # killed: no report
