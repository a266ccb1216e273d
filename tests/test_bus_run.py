"""`bench run` end to end on python-can's virtual bus (nodes as threads), with fault injection.

Every suite takes its bus from the ``bus`` fixture (python-can's back2back style): here always
``virtual``; the vcan tests run the same flows on SocketCAN in the qemu guest.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading

import pytest

from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec, Fault
from controller.policies import THETA_S0
from dbc.bus import resolve_bus
from dbc.database import H_PARAM_REJECTED
from learner.sim.simulator import Scenario
from tests.actor_files import random_actor

ENERGY_KEYS = ("energy_star_J", "energy_aero_J", "energy_elec_J", "energy_error_J", "ke_end_J",
               "max_current_A", "max_voltage_V", "max_omega_rad_s", "efficiency_aero",
               "efficiency_elec")


@pytest.fixture
def bus():
    return resolve_bus("virtual")


@pytest.fixture
def theta_file(tmp_path):
    path = tmp_path / "theta.json"
    path.write_text(json.dumps({"policy": "rbf-paper", "theta": list(THETA_S0), "version": 3}))
    return path


@pytest.fixture
def actor_file(tmp_path):
    return random_actor(tmp_path / "actor.json")


def offline(spec: BenchSpec) -> dict:
    return Scenario(spec.wind, spec.duration_s, spec.plant_params(), seed=spec.seed).run(
        spec.controller).metrics


def node(result: dict, role: str) -> dict:
    return next(n for n in result["nodes"] if n["role"] == role)


def assert_same_energies(bus_metrics: dict, ref: dict) -> None:
    for key in ENERGY_KEYS:
        assert bus_metrics[key] == ref[key], key  # exact: same draws, same rounding
        assert math.isclose(bus_metrics[key], ref[key], rel_tol=1e-3)
    assert bus_metrics["faults"] == ref["faults"]


@pytest.mark.parametrize("wind,controller,noise", [
    ("step:10", "kw2", "on"),
    ("sine:9,2,0.5", "mppt1", "on"),
    ("dryden:seed=3", "kw2", "off"),
    ("step:9", "rbf", "on"),
    ("dryden:seed=3", "ddpg", "on"),  # the DDPG actor's numba kernel (docs/ddpg.md)
])
def test_lockstep_equals_offline_and_no_frame_lost_or_double_applied(bus, theta_file, actor_file,
                                                                     wind, controller, noise):
    ctrl = {"rbf": f"rbf:{theta_file}", "ddpg": f"ddpg:{actor_file}"}.get(controller, controller)
    spec = BenchSpec(wind, ctrl, 4.0, noise=noise, seed=5)
    result = run_bench(spec, bus)
    assert_same_energies(result, offline(spec))
    n = 400
    assert result["ticks"] == n
    assert result["commands_applied"] == result["applied_ticks"] == n
    assert result["controller_steps"] == n
    assert result["command_timeouts"] == 0 and result["frames_rejected"] == 0
    plant, ctl = node(result, "plant"), node(result, "controller")
    assert plant["frames_sent"] == 3 * n + 2           # MeasA, MeasB, Status per tick + DONE x2
    assert ctl["frames_sent"] == n + math.ceil(n / 10)  # command per tick + status per 100 ms
    assert plant["frames_received"] == ctl["frames_sent"]
    assert ctl["frames_received"] == plant["frames_sent"]
    assert plant["listener_errors"] == ctl["listener_errors"] == 0
    if controller == "rbf":
        assert result["param_version"] == 3
        assert plant["controller_status"]["ParamVersion"] == 3


def test_every_rejected_frame_is_counted_by_reason_and_never_applied(bus):
    spec = BenchSpec("step:10", "kw2", 3.0, seed=2)
    faults = [Fault(50, "corrupt_crc", 3), Fault(60, "bad_dlc", 2), Fault(70, "unknown_id", 4),
              Fault(80, "out_of_range", 5), Fault(90, "replay", 2), Fault(100, "corrupt_meas", 3)]
    result = run_bench(spec, bus, faults=faults)
    plant, ctl = node(result, "plant")["frames_rejected_by_reason"], \
        node(result, "controller")["frames_rejected_by_reason"]
    assert plant["bad_crc"] == 3 and plant["bad_dlc"] == 2 and plant["out_of_range"] == 5
    assert plant["bad_counter"] == 2  # replays
    assert plant["unknown_id"] == 4 and ctl["unknown_id"] == 4
    assert ctl["bad_crc"] == 3
    assert result["frames_rejected"] == 3 + 2 + 5 + 2 + 4 + 4 + 3
    assert result["frames_rejected_by_reason"]["unknown_id"] == 8
    assert result["faults_injected"]["out_of_range"] == 5
    # the genuine traffic was untouched: same numbers as offline, every tick answered once
    assert_same_energies(result, offline(spec))
    assert result["applied_ticks"] == result["ticks"] == 300 and result["command_timeouts"] == 0


def test_killed_controller_leaves_the_plant_in_its_safe_law_within_100_ms(bus):
    spec = BenchSpec("step:10", "kw2", 4.0, seed=1, lockstep_timeout_s=0.25, safe_wait_s=0.002)
    result = run_bench(spec, bus, faults=[Fault(150, "kill_controller")])
    assert result["ticks"] == 400                    # the run completes
    assert "command_timeout" in result["faults"]     # the fault is recorded
    last = node(result, "plant")
    first_safe = result["first_safe_tick"]
    assert first_safe is not None
    # thread nodes: the kill happens exactly before tick 150 is published, so ticks 0..149 are
    # answered and the 10th silent period (tick 159, 100 ms) enters the safe law
    assert result["applied_ticks"] == 150 and last["last_command_tick"] == 149
    assert first_safe == 159 and result["faults_injected"] == {"kill_controller": 1}
    assert result["safe_law_ticks"] == 400 - first_safe
    assert result["max_current_A"] <= spec.plant_params().i_max_a + 1e-9
    assert last["listener_errors"] == 0


def test_restarted_controller_takes_over_again(bus):
    spec = BenchSpec("step:10", "kw2", 5.0, seed=1, lockstep_timeout_s=0.25, safe_wait_s=0.002)
    result = run_bench(spec, bus, faults=[Fault(100, "kill_controller"),
                                          Fault(250, "restart_controller")])
    assert result["ticks"] == 500
    assert result["safe_law_entries"] == 1 and node(result, "plant")["safe_law_exits"] == 1
    assert "command_timeout" in result["faults"]
    plant = node(result, "plant")
    assert plant["last_command_tick"] == 499  # the restarted controller answers to the end
    assert result["applied_ticks"] + result["command_timeouts"] == 500
    assert result["safe_law_ticks"] < 400


def test_command_flood_never_crashes_or_leaves_limits(bus):
    spec = BenchSpec("step:12", "kw2", 3.0, seed=4, lockstep_timeout_s=0.05)
    faults = [Fault(t, "flood", 20) for t in range(20, 280, 20)]
    result = run_bench(spec, bus, faults=faults)
    plant = node(result, "plant")
    assert result["ticks"] == 300
    assert plant["listener_errors"] == 0
    assert plant["frames_rejected"] > 0
    p = spec.plant_params()
    assert result["max_current_A"] <= p.i_max_a + 1e-9


def test_parameter_block_applied_whole_and_a_bad_block_leaves_theta(bus, theta_file):
    theta = [20.0] * 6 + [-3.0] * 6  # drives I_L_ref to 0: visibly different energies
    spec = BenchSpec("step:9", f"rbf:{theta_file}", 3.0, seed=1)
    ok = run_bench(spec, bus, faults=[Fault(100, "param_block", 1, (4, tuple(theta), None))])
    assert ok["param_version"] == 4
    assert node(ok, "controller")["params_applied"] == 1
    assert node(ok, "plant")["controller_status"]["ParamVersion"] == 4
    assert ok["energy_elec_J"] != offline(spec)["energy_elec_J"]  # the new theta took effect
    bad = run_bench(spec, bus, faults=[Fault(100, "param_block", 1, (5, tuple(theta), 99)),
                                       Fault(150, "param_block", 1, (2, tuple(theta), None))])
    assert bad["param_version"] == 3  # bad CRC, then an old version: both rejected
    ctl = node(bad, "controller")
    assert ctl["param_rejects"] == {"bad_crc": 1, "stale": 1}  # dbc.paramblock's reasons
    assert node(bad, "plant")["controller_status"]["Health"] & H_PARAM_REJECTED  # reported
    assert_same_energies(bad, offline(spec))


def test_realtime_reports_latency_and_deadline_misses(bus):
    spec = BenchSpec("step:10", "kw2", 1.0, seed=1, mode="realtime")
    result = run_bench(spec, bus)
    assert result["ticks"] == 100
    # how late the commands are, and so how many miss their deadline, is the host's speed: only
    # their consistency is asserted (the figures are measured by `bench perf`, docs/performance.md)
    latency = result["latency_ms"]
    assert latency["n"] >= 90
    assert 0 < latency["p50"] <= latency["p99"] <= latency["max"]
    assert 0 <= result["deadline_misses"] <= result["ticks"]
    assert result["wall_s"] > 0.9  # realtime: never faster than its clock


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", "run", *args], check=False,
                          capture_output=True, text=True, timeout=300)


def test_cli_json_has_the_simulate_keys_and_the_bus_keys(tmp_path):
    out = _bench("--wind", "step:10", "--controller", "kw2", "--duration", "1", "--json",
                 "--interface", "virtual", "--channel", "cli-test", "--log", str(tmp_path / "r.mcap"))
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    for key in ("duration_s", "energy_star_J", "energy_aero_J", "energy_elec_J", "efficiency_aero",
                "efficiency_elec", "energy_error_J", "ke_end_J", "max_current_A", "max_voltage_V",
                "max_omega_rad_s", "faults", "frames_sent", "frames_received", "frames_rejected",
                "command_timeouts", "wall_s", "bus"):
        assert key in doc, key
    assert doc["bus"]["interface"] == "virtual" and doc["bus"]["nodes"] == "threads"
    lines = out.stderr.strip().splitlines()  # the thread-nodes notice, the no-key notice
    assert len(lines) == 2 and "threads" in lines[0] and "no parameter key" in lines[1], out.stderr


@pytest.mark.parametrize("args,needle", [
    (("--interface", "udp_multicast", "--channel", "x"), "udp_multicast"),
    (("--wind", "gale:3"), "wind"),
    (("--controller", "nope"), "controller"),
])
def test_cli_bad_input_is_one_line_exit_2(cli, args, needle):
    base = {"--wind": "step:10", "--controller": "kw2", "--duration": "1"}
    argv = []
    given = dict(zip(args[::2], args[1::2]))
    for k, v in {**base, **given}.items():
        argv += [k, v]
    status, out, err = cli("run", *argv)
    assert status == 2
    assert len(err.strip().splitlines()) == 1 and needle in err.lower()


def test_ctrl_c_stops_cleanly_with_partial_metrics(tmp_path, plant_ticking):
    import signal
    import time

    log = tmp_path / "run.mcap"
    # SIGINT handled here while the child starts, so exec gives it SIGINT's default: a suite
    # started in the background by a non-interactive shell has SIGINT ignored (POSIX), and every
    # `bench run` it starts would inherit that
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "bench", "run", "--wind", "step:10",
                                 "--controller", "kw2", "--duration", "100", "--mode", "realtime",
                                 "--json", "--interface", "virtual", "--log", str(log)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    plant_ticking(log, proc)  # Ctrl-C once the plant ticks
    time.sleep(1.0)  # a second more of realtime ticks
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    doc = json.loads(out)
    assert doc["interrupted"] is True and 0 < doc["ticks"] < 10000


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this OS")
def test_thread_nodes_share_one_cpu_and_the_callers_cpus_come_back(bus):
    """Threads on `virtual` share one GIL: they run on one CPU (no cross-core hand-offs)."""
    from bench.orchestration.threads import OneCpu

    before = os.sched_getaffinity(0)
    seen = []
    with OneCpu() as cpu:
        t = threading.Thread(target=lambda: seen.append(os.sched_getaffinity(0)))
        t.start()
        t.join()
    assert cpu in before and seen == [{cpu}]
    assert os.sched_getaffinity(0) == before
    result = run_bench(BenchSpec("step:10", "kw2", 0.2), bus)
    assert result["bus"]["cpu"] in before and os.sched_getaffinity(0) == before


def test_a_recorder_that_fell_behind_records_every_frame_before_it_closes(bus, tmp_path):
    """Frames still queued when the run ends are drained into the MCAP (every frame stamped before
    close(), within the recorder's drain limit), and the report says how far behind it fell."""
    import time

    from bench.recorder.recorder_node import make_recorder_node
    from dbc import mcap_reader
    from dbc.codec import Encoder

    path = tmp_path / "slow.mcap"
    rec = make_recorder_node(bus, str(path), {"test": "slow recorder"})
    write = rec.recorder.write

    def slow_write(msg):  # 2 ms a frame: 200 frames take 0.4 s, far behind the sender
        time.sleep(0.002)
        write(msg)

    rec.recorder.write = slow_write
    t = threading.Thread(target=rec.run, daemon=True)
    t.start()
    assert rec.started.wait(10)
    sender, enc = bus.open(), Encoder()
    try:
        for k in range(200):
            sender.send(enc.encode("PlantStatus", {"PlantMode": 1, "Faults": 0, "Tick": k,
                                                   "TimingMode": 1}))
    finally:
        sender.shutdown()
    rec.stop()  # at once: most frames are still queued
    t.join(10)
    ticks = [s["Tick"] for _, s in mcap_reader.read_decoded(path, "PlantStatus")]
    assert ticks == list(range(200))
    report = rec.report()
    assert report["frames_received"] == 200
    assert 0 < report["frames_drained"] <= 200 and report["max_lag_s"] > 0.1
    assert report["receive_buffer_bytes"] is None  # the virtual bus has an unbounded queue


def test_latency_histogram_percentiles_within_one_bin_of_the_exact_ones():
    import numpy as np

    from plant_emulator.node import DurationHistogram

    rng = np.random.default_rng(3)
    x = np.concatenate([rng.lognormal(np.log(3e-4), 0.8, 20000), [0.35, 0.5]])  # two beyond 0.2 s
    h = DurationHistogram()
    for v in x:
        h.add(float(v))
    s = h.summary_ms()
    assert s["n"] == x.size and s["max"] == x.max() * 1e3
    for q in (50, 99):
        exact = np.percentile(x, q, method="inverted_cdf") * 1e3
        assert 0.0 <= s[f"p{q}"] - exact <= 0.01, q  # upper bin edge: at most 10 us above
    assert h.percentile_s(100) == x.max()


def test_the_process_supervisor_and_the_cli_load_no_plant_or_controller_code():
    """`bench run` with node processes (and `bench --help`) import no numba, scipy, filterpy,
    plant or controller modules: under qemu TCG each of those costs the guest tens of seconds
    (bench/orchestration/__init__.py)."""
    code = ("import sys; import bench.cli, bench.commands.run, bench.orchestration.result, "
            "bench.orchestration.processes, bench.recorder.recorder_node; "
            "bench.cli.build_parser(); "
            "heavy = ('numba', 'scipy', 'filterpy', 'learner', 'plant_emulator.plant', "
            "'plant_emulator.winds.wind', 'controller'); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy "
            "or m in heavy))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, timeout=120).stdout
    assert out.strip() == "[]", out
