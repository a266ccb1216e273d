"""The C controller node (controller/c/, docs/c-controller.md) under `bench run --controller
c:kw2` on real SocketCAN: the process supervisor's path, the plant emulator as its own process.

Opt-in (marker ``c_node_bench_run``, not ``vcan``): the default guest suite checks the C node
itself in tests/vcan/test_vcan_controller_node.py (lockstep energies of kw2 and rlmcmc bit for
bit, faulty frames, pushes, stale measurements, SIGKILL), with the plant emulator as a thread of
the test process; these runs add a plant process whose imports take minutes under qemu TCG
(docs/c-controller.md). ``bench vcan test -- -m "vcan or c_node_bench_run" -k c_node`` runs them.

Two runs at once, one module fixture (the C node starts in milliseconds):

* on vcan0 a 200-tick run of the test_vcan_bench.py scenario (bench/guest/vcan.py: VCAN_WIND,
  VCAN_NOISE_SEED, VCAN_DURATION_S), whose energies must be within 0.1 % of `bench simulate`
  with kw2: the reference `bench vcan test` computed on the host before the boot
  (bench.guest.vcan.host_reference), or, run elsewhere, `bench simulate` run here;
* on vcan1 the same run whose C node process is killed with SIGKILL once the plant reports
  KILL_TICK: the plant's safe law must take over after 10 silent periods, as with the Python
  node.

Then, on its own, `bench soak --controller c:kw2 --faults standard` on vcan0 for one fault cycle
(SOAK_HOURS): the soak's fault plan kills and restarts the C node.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bench.guest import guest, vcan
from bench.soak.soak_resources import is_c_node, parent_pid
from dbc.protocol import SAFE_AFTER_TICKS
from tests.vcan.conftest import raw_can_socket

REPO = guest.REPO
WIND, NOISE_SEED, DURATION_S = vcan.VCAN_WIND, vcan.VCAN_NOISE_SEED, vcan.VCAN_DURATION_S
TICKS = 200
C_CONTROLLER = f"c:{vcan.VCAN_CONTROLLER}"  # the C twin of the reference's controller (kw2)
ENERGY_TOLERANCE = 1e-3  # the 0.1 %
LOCKSTEP_TIMEOUT_S = 10.0  # the reference run must never time out a tick
KILL_TICK = 60
KILL_LOCKSTEP_TIMEOUT_S = 1.0
RUN_TIMEOUT_S = 600.0
PLANT_STATUS, CTRL_COMMAND = 0x130, 0x110
CAN_FRAME = struct.Struct("=IB3x8s")
KILL_TEST = "test_c_node_sigkill_plant_safe_law_takes_over"
pytestmark = pytest.mark.timeout(RUN_TIMEOUT_S + 60.0)


def c_node_pid(parent: int) -> int | None:
    """The PID of the C node among the children of ``parent`` (after its exec the process runs
    the built program ``<cache>/cnode/.../node``, controller.c.build.cache_dir)."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        if parent_pid(int(entry)) != parent:
            continue
        try:
            argv0 = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")[0].decode()
        except OSError:
            continue
        if is_c_node(argv0):
            return int(entry)
    return None


class Killer(threading.Thread):
    """On ``channel``: finds the C node of the `bench run` ``run_pid`` at the plant's first
    PlantStatus, SIGKILLs it once a PlantStatus reports ``kill_tick``, and keeps the TickEcho of
    every CtrlCommand (a bare CAN_RAW socket: under TCG it has to keep up with the run)."""

    def __init__(self, channel: str, kill_tick: int) -> None:
        super().__init__(daemon=True)
        self.sock = raw_can_socket(channel, (PLANT_STATUS, CTRL_COMMAND))
        self.kill_tick = kill_tick
        self.run_pid: int | None = None
        self.target: int | None = None
        self.killed_at_tick: int | None = None
        self.echoes: list[int] = []  # CtrlCommand.TickEcho, in order
        self.error: str | None = None
        self.done = threading.Event()

    def _recv(self) -> tuple[int, bytes] | None:
        try:
            can_id, _, data = CAN_FRAME.unpack(self.sock.recv(CAN_FRAME.size))
        except (TimeoutError, BlockingIOError):
            return None
        return can_id, data

    def run(self) -> None:
        while not self.done.is_set():
            frame = self._recv()
            if frame is None:
                continue
            can_id, data = frame
            if can_id == CTRL_COMMAND:
                self.echoes.append(int.from_bytes(data[4:8], "little"))
                continue
            if self.killed_at_tick is not None or self.error is not None or self.run_pid is None:
                continue
            tick = int.from_bytes(data[3:7], "little")
            if self.target is None:  # once, at the first status: the scan is slow under TCG
                self.target = c_node_pid(self.run_pid)
                if self.target is None:
                    self.error = f"no C node child of bench run {self.run_pid} at tick {tick}"
            elif tick >= self.kill_tick:
                os.kill(self.target, signal.SIGKILL)
                self.killed_at_tick = tick

    def stop(self) -> None:
        self.done.set()
        self.join(10.0)
        self.sock.setblocking(False)
        while (frame := self._recv()) is not None:
            if frame[0] == CTRL_COMMAND:
                self.echoes.append(int.from_bytes(frame[1][4:8], "little"))
        self.sock.close()


def bench_run(channel: str, lockstep_timeout_s: float, out: Path) -> subprocess.Popen:
    argv = [sys.executable, "-m", "bench", "run", "--interface", "socketcan", "--channel",
            channel, "--wind", WIND, "--controller", C_CONTROLLER, "--duration", str(DURATION_S),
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
def runs(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The selected runs at once: {"main", "kill", "killed_at_tick", "echoes", "wall_s" (each
    run's, from the start of both)}; the SIGKILL run only when its test is selected."""
    selected = {item.name for item in request.session.items}
    with_main = "test_c_kw2_lockstep_energies_match_simulate" in selected
    with_kill = KILL_TEST in selected
    for channel in ("vcan0",) * with_main + ("vcan1",) * with_kill:
        problem = guest.socketcan_problem(channel)
        if problem is not None:
            if os.environ.get(guest.GUEST_ENV) == "1":
                pytest.fail(f"the bench vm guest must have {channel}, but: {problem}")
            pytest.skip(f"needs SocketCAN: {problem}; in the qemu guest: bench vcan test -- -m "
                        "'vcan or c_node_bench_run' -k c_node")
    guest_dir = tmp_path_factory.mktemp("cnode")
    t0 = time.monotonic()
    procs, killer = {}, None
    if with_main:
        procs["main"] = bench_run("vcan0", LOCKSTEP_TIMEOUT_S, guest_dir / "main")
    if with_kill:
        killer = Killer("vcan1", KILL_TICK)
        killer.start()
        procs["kill"] = bench_run("vcan1", KILL_LOCKSTEP_TIMEOUT_S, guest_dir / "kill")
        killer.run_pid = procs["kill"].pid
    wall = {}
    try:
        while len(wall) < len(procs):
            for name, proc in procs.items():
                if name not in wall and proc.poll() is not None:
                    wall[name] = time.monotonic() - t0
            assert time.monotonic() - t0 < RUN_TIMEOUT_S, f"still running after {RUN_TIMEOUT_S} s"
            time.sleep(0.2)
    finally:
        if killer is not None:
            killer.stop()
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
    out = {name: result(proc, guest_dir / name) for name, proc in procs.items()}
    if killer is not None:
        assert killer.error is None, killer.error
        out.update(killed_at_tick=killer.killed_at_tick, echoes=killer.echoes)
    return dict(out, wall_s=wall)


@pytest.mark.c_node_bench_run
def test_c_kw2_lockstep_energies_match_simulate(runs: dict, timing_note) -> None:
    main = runs["main"]
    reference = vcan.host_reference() or json.loads(subprocess.run(
        [sys.executable, "-m", "bench", *vcan.reference_args()], cwd=REPO, check=True,
        capture_output=True, text=True).stdout)
    node = next(n for n in main["nodes"] if n.get("role") == "controller")
    assert node["implementation"] == "c" and node["policy"] == C_CONTROLLER
    assert main["ticks"] == TICKS and main["command_timeouts"] == 0
    assert node["steps"] == TICKS and main["frames_rejected"] == 0
    assert main["safe_law_ticks"] == 0
    worst = 0.0
    for key in ("energy_star_J", "energy_aero_J", "energy_elec_J", "energy_friction_J",
                "energy_copper_J", "ke_end_J"):
        rel = abs(main[key] - reference[key]) / abs(reference[key])
        worst = max(worst, rel)
        assert rel <= ENERGY_TOLERANCE, (key, main[key], reference[key])
    beside = (f" (the SIGKILL run beside it {runs['wall_s']['kill']:.0f} s)"
              if "kill" in runs["wall_s"] else "")
    timing_note(f"C node (c:kw2) on vcan0, 200 lockstep ticks: energies vs bench simulate "
                f"max relative difference {worst:.2e}; bench run {runs['wall_s']['main']:.0f} s"
                + beside)


@pytest.mark.c_node_bench_run
def test_c_node_sigkill_plant_safe_law_takes_over(runs: dict, timing_note) -> None:
    kill = runs["kill"]
    assert runs["killed_at_tick"] is not None, "the C node was never killed"
    echoes = runs["echoes"]
    last = max(echoes)  # the last tick the C node answered before it died
    assert echoes == list(range(last + 1)), "commands lost before the kill"
    assert KILL_TICK - 1 <= last and last + SAFE_AFTER_TICKS + 1 < TICKS, last
    assert kill["ticks"] == TICKS and kill["safe_law_entries"] == 1
    # as with the Python node (test_vcan_bench.py): the safe law within 10 silent periods
    assert 0 < kill["first_safe_tick"] - last <= SAFE_AFTER_TICKS, (kill["first_safe_tick"], last)
    assert kill["safe_law_ticks"] == TICKS - kill["first_safe_tick"]
    assert "command_timeout" in kill["faults"]
    assert not any(n.get("role") == "controller" for n in kill["nodes"])  # killed: no report
    timing_note(f"C node SIGKILLed at plant tick {runs['killed_at_tick']}: last command answered "
                f"tick {last}, safe law from tick {kill['first_safe_tick']}; bench run "
                f"{runs['wall_s']['kill']:.0f} s")


SOAK_HOURS = 0.02  # 72 simulated seconds: one fault cycle of bench/soak/soak_faults.py


@pytest.mark.c_node_bench_run
def test_c_node_soak_with_standard_faults_recovers_and_is_sampled(tmp_path, timing_note) -> None:
    """`bench soak --controller c:kw2 --faults standard` on vcan0 (node processes): the injected
    frames are rejected, the C node is SIGKILLed and restarted and the plant's safe law hands
    back to it, no command is applied twice, the only lost ticks are the flood's (the alive
    counter it resynchronises, bench/soak/soak.py), the offline reference is the Python kw2, and the
    resource sampler follows the C node's processes (both, before and after the restart)."""
    problem = guest.socketcan_problem("vcan0")
    if problem is not None:
        if os.environ.get(guest.GUEST_ENV) == "1":
            pytest.fail(f"the bench vm guest must have vcan0, but: {problem}")
        pytest.skip(f"needs SocketCAN: {problem}; in the qemu guest: bench vcan test -- -m "
                    "'vcan or c_node_bench_run' -k c_node")
    t0 = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "bench", "soak", "--hours", str(SOAK_HOURS), "--controller",
         C_CONTROLLER, "--faults", "standard", "--interface", "socketcan", "--channel", "vcan0",
         "--out", str(tmp_path / "soak"), "--json"],
        cwd=REPO, stdin=subprocess.DEVNULL, capture_output=True, text=True,
        timeout=RUN_TIMEOUT_S)
    wall = time.monotonic() - t0
    assert done.returncode == 0, done.stderr[-2000:]
    res = json.loads(done.stdout)
    assert res["controller"] == C_CONTROLLER and res["bus"]["nodes"] == "processes"
    rec = res["faults_recovered"]
    assert rec["controller_kills"] == rec["controller_kills_recovered"] == 1
    assert rec["safe_law_entries"] == rec["safe_law_exits"] == 1
    assert res["commands_double_applied"] == 0
    assert res["commands_lost"] == res["commands"]["lost_after_floods"] <= 2
    assert res["commands"]["controllers_started"] == 2
    assert res["frames_rejected_by_reason"]["bad_crc"] >= 3  # the corrupted commands and more
    controllers = [name for name in res["resources"] if name.startswith("controller:")]
    assert len(controllers) == 2, res["resources"]  # the C node, then its restart
    for name in controllers:  # the C node's own process, not Python's (1.2 MiB measured)
        assert res["resources"][name]["rss_end_mb"] < 16.0, res["resources"][name]
    assert abs(res["energy_rel_diff_vs_offline"]) < 1e-3  # the kill's second of safe law only
    assert (tmp_path / "soak" / "resources.csv").exists()
    timing_note(f"bench soak c:kw2 on vcan0, {SOAK_HOURS * 3600:.0f} simulated s, faults "
                f"standard: kill recovered, {res['commands_lost']} lost (flood), energy vs "
                f"offline {res['energy_rel_diff_vs_offline']:+.1e}; {wall:.0f} s")
