"""`bench relearn`: windows from a real bus log, the wind behind the noisy anemometer, relearning
that improves a poor theta, the guard, determinism, and one-line errors (exit 2, nothing written).

One 60 s lockstep run on the virtual bus (training wind dryden:seed=1000, rlmcmc) with the
controller killed at 25 s and restarted at 27 s (so the plant spends ~2 s in its safe law) is
logged once for the whole module; relearning uses 20 s windows and 50-60 iterations.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from controller.policies import THETA_S0
from controller.thetas import load_theta, shipped_theta_path
from dbc.database import MODE_PROTECTION, THETA_SIZES
from learner.logs.logwindows import _full_ticks, cut_windows, denoise_wind, group_logs, read_run
from learner.mh.diagnostics import param_names
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams

WIND = "dryden:seed=1000"
SENSOR_SD = PlantParams().noise.u_w_m_s   # 0.2 m/s
FAST = ["--window", "20", "--iterations", "60", "--chains", "2", "--no-progress"]
SHIPPED = load_theta(shipped_theta_path())[1]  # what rlmcmc runs and relearning starts from


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    from bench.orchestration.runner import run_bench
    from bench.orchestration.spec import BenchSpec, Fault
    from dbc.bus import resolve_bus

    path = tmp_path_factory.mktemp("relearn") / "field.mcap"
    spec = BenchSpec(WIND, "rlmcmc", 60.0, lockstep_timeout_s=0.05, safe_wait_s=0.002)
    result = run_bench(spec, resolve_bus("virtual"), log=str(path),
                       faults=[Fault(2500, "kill_controller"), Fault(2700, "restart_controller")])
    assert result["ticks"] == 6000 and result["safe_law_ticks"] > 0
    return path


@pytest.fixture(scope="module")
def s0_theta(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("theta") / "theta_S0.json"
    path.write_text(json.dumps({"policy": "rbf-paper", "theta": THETA_S0.tolist(), "version": 0}))
    return path


def relearn(*args: str) -> dict:
    assert main(["relearn", *args]) == 0
    out = Path(args[args.index("--out") + 1])
    return json.loads(out.read_text())


def rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def test_log_becomes_windows_with_the_true_wind_and_the_logged_start_state(log):
    run = read_run(group_logs([log])[0])
    assert run.first_tick == 0 and run.n_ticks == 6000 and run.complete
    assert run.param_versions == [SHIPPED["version"]] and run.metadata["wind"] == WIND
    cut = cut_windows(run, 0, 20.0)
    # the safe law (controller killed at tick 2500) costs the window 20..40 s, and only it
    assert [w.start_s for w in cut.windows] == [0.0, 40.0]
    assert len(cut.skipped) == 1 and cut.skipped[0]["start_s"] == 20.0
    assert cut.skipped[0]["reasons"]["safe_law_ticks"] > 0
    true_u = Scenario(WIND, 60.0, PlantParams()).u          # what the plant saw, at 1 ms
    readings_err = rms(run.u_w_m_s, true_u[::10][:6000])
    assert 0.9 * SENSOR_SD < readings_err < 1.1 * SENSOR_SD   # the log is noisy
    assert rms(cut.wind_m_s, true_u[::10][:6000]) < 0.4 * SENSOR_SD
    assert abs(np.std(cut.wind_m_s) / np.std(true_u) - 1) < 0.02
    late = cut.windows[1]                                      # at the plant step, 40..60 s
    assert rms(late.wind.sample(20.0, 1e-3), true_u[40_000:60_001]) < 0.4 * SENSOR_SD
    assert late.omega0_rad_s == pytest.approx(run.omega_rad_s[4000]) and late.omega0_rad_s > 15
    assert cut.residual_sd_m_s(run) == pytest.approx(SENSOR_SD, rel=0.25)


def test_gusty_wind_keeps_its_gusts_and_loses_the_noise():
    sc = Scenario("kaimal:mean=7,ti=0.3,seed=1001", 120.0, PlantParams(), seed=3)
    z = sc.run("kw2", record=True).column("z_u_w_m_s")       # the anemometer, as on the bus
    true_u = sc.u[::10][: z.size]
    spectral = denoise_wind(z, 0.01, SENSOR_SD, 0.01, "spectral")
    assert rms(spectral, true_u) < 0.9 * rms(z, true_u)
    assert abs(np.std(spectral) / np.std(true_u) - 1) < 0.01
    wiener = denoise_wind(z, 0.01, SENSOR_SD, 0.01, "wiener")
    assert rms(wiener, true_u) <= rms(spectral, true_u) and np.std(wiener) < np.std(spectral)


def test_windows_skip_missing_ticks_protection_and_fault_latches(log):
    run = read_run(group_logs([log])[0])
    run.mode[:] = 1
    run.u_w_m_s[1500] = np.nan        # window 10..20 s: a tick lost
    run.mode[3200:3210] = MODE_PROTECTION
    run.faults[:] = 0
    run.faults[4500:] = 2             # overvoltage latched at 45 s, stays set
    cut = cut_windows(run, 0, 10.0)
    assert [w.start_s for w in cut.windows] == [0.0, 20.0, 50.0]
    reasons = {s["start_s"]: s["reasons"] for s in cut.skipped}
    assert reasons == {10.0: {"missing_ticks": 1}, 30.0: {"protection_ticks": 10},
                       40.0: {"fault_latched": 1}}


def test_ticks_unwrap_past_16_bits_even_when_status_frames_are_lost():
    ticks = np.arange(65_000, 67_000)
    meas_ns = ticks * 10
    status = ticks[ticks % 7 != 0]                    # every 7th status frame lost
    got = _full_ticks(meas_ns, ticks % 65_536, status * 10 + 5, status)
    assert np.array_equal(got, ticks)


def test_rotated_and_cut_logs_give_the_same_windows(log, tmp_path):
    from bench.recorder.recorder import McapRecorder
    from dbc.database import database
    from dbc.mcap_reader import read_metadata, read_raw, to_can_message

    with McapRecorder(tmp_path / "rot.mcap", database(), read_metadata(log)["bench"],
                      rotate_bytes=400_000) as rec:
        for _, frame in read_raw(log):
            rec.write(to_can_message(frame))
    groups = group_logs([tmp_path / "rot-001.mcap", tmp_path / "rot.mcap"])
    assert len(groups) == 1 and len(groups[0]) >= 3
    whole, parts = read_run(group_logs([log])[0]), read_run(groups[0])
    assert np.array_equal(whole.u_w_m_s, parts.u_w_m_s) and np.array_equal(whole.mode, parts.mode)
    data = log.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])   # a killed recorder
    cut = read_run(group_logs([tmp_path / "cut.mcap"])[0])
    assert not cut.complete and 1000 < cut.n_ticks < 6000
    assert np.array_equal(cut.u_w_m_s, whole.u_w_m_s[: cut.n_ticks])


def test_relearn_writes_a_loadable_theta_of_the_next_version(log, tmp_path):
    out = tmp_path / "new.json"
    doc = relearn("--log", str(log), "--theta", "rlmcmc", "--out", str(out), *FAST, "--seed", "3")
    n = THETA_SIZES[SHIPPED["policy"]]
    assert doc["policy"] == SHIPPED["policy"] and len(doc["theta"]) == n
    assert doc["version"] == SHIPPED["version"] + 1 and doc["parent_version"] == SHIPPED["version"]
    assert doc["reward"] == "energy" and doc["seed"] == 3
    assert doc["windows"] == [{"run": 0, "start_s": 0.0}, {"run": 0, "start_s": 40.0}]
    assert doc["logs"] == [[str(log)]] and doc["command"].startswith("bench relearn --log")
    assert doc["log_J"] >= doc["log_J_theta0"]                    # the guard's promise
    report_dir = tmp_path / "new.report"
    report = json.loads((report_dir / "report.json").read_text())
    assert report["windows_used"] == 2 and report["windows_skipped"] == 1
    assert set(report["diagnostics"]["rhat"]) == set(param_names(n))
    for png in ("windows.png", "trace.png"):
        assert (report_dir / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert np.load(report_dir / "chains.npz")["samples"].shape == (2, 61, n)
    sim = subprocess.run([sys.executable, "-m", "bench", "simulate", "--controller",
                          f"rbf:{out}", "--wind", "dryden:seed=1", "--duration", "30", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert sim.returncode == 0, sim.stderr
    assert json.loads(sim.stdout)["energy_elec_J"] > 0


def test_relearning_from_theta_s0_beats_it_on_the_logged_windows(log, s0_theta, tmp_path):
    doc = relearn("--log", str(log), "--theta", str(s0_theta), "--out", str(tmp_path / "s0.json"),
                  *FAST, "--seed", "3", "--step", "1")
    assert doc["version"] == 1 and doc["guard"]["passed"]
    # theta_S0 loads the generator with I_max and stalls the rotor; the relearned theta does not
    assert doc["log_J"] > 1.5 * doc["log_J_theta0"]
    assert doc["energy_gain"] > 0.5
    assert not np.allclose(doc["theta"], THETA_S0)


def test_same_seed_same_theta_whatever_the_processes(log, tmp_path):
    common = ["--log", str(log), "--theta", "rlmcmc", *FAST, "--iterations", "50", "--seed", "5"]
    a = relearn(*common, "--out", str(tmp_path / "a.json"), "--processes", "2")
    b = relearn(*common, "--out", str(tmp_path / "b.json"), "--processes", "1")
    assert a["theta"] == b["theta"] and a["log_J"] == b["log_J"]


def test_relearn_on_ray_gives_the_local_theta(log, tmp_path, ray_engine):
    common = ["--log", str(log), "--theta", "rlmcmc", *FAST, "--iterations", "50", "--seed", "5",
              "--twin", "nominal"]
    a = relearn(*common, "--out", str(tmp_path / "a.json"))
    b = relearn(*common, "--out", str(tmp_path / "b.json"), "--engine", "ray")
    assert a["theta"] == b["theta"] and a["log_J"] == b["log_J"]
    assert "--engine ray" in b["command"]


def test_guard_keeps_the_input_theta_when_the_candidate_is_worse(log, tmp_path, monkeypatch):
    import learner.relearn.relearn as rl

    monkeypatch.setattr(rl, "select_chain", lambda target, chains: (0, THETA_S0.copy(), [0.0]))
    doc = relearn("--log", str(log), "--theta", "rlmcmc", "--out", str(tmp_path / "g.json"),
                  *FAST, "--iterations", "50", "--chains", "1")
    assert doc["theta"] == SHIPPED["theta"] and doc["version"] == SHIPPED["version"] + 1
    assert doc["guard"]["kept_input"] and "kept the input" in doc["guard"]["note"]
    assert doc["log_J_candidate"] < doc["log_J_theta0"] == doc["log_J"]


@pytest.fixture(scope="module")
def bad_logs(tmp_path_factory, log) -> dict[str, Path]:
    from bench.recorder.recorder import McapRecorder
    from dbc.database import database
    from dbc.mcap_reader import read_raw, to_can_message

    tmp_path = tmp_path_factory.mktemp("bad")
    (tmp_path / "text.mcap").write_text("not a log\n")
    McapRecorder(tmp_path / "empty.mcap", database(), {"wind": WIND}).close()
    with McapRecorder(tmp_path / "eval.mcap", database(), {"wind": "dryden:seed=1"}) as rec:
        for _, frame in read_raw(log)[:4000]:
            rec.write(to_can_message(frame))
    (tmp_path / "theta.json").write_text("{not json")
    (tmp_path / "short.json").write_text(json.dumps({"policy": "rbf-paper", "theta": [1.0] * 5,
                                                     "version": 1}))
    return {p.stem: p for p in tmp_path.iterdir()}


@pytest.mark.parametrize("args, words", [
    (["--log", "{missing}"], "no such file"),
    (["--log", "{text}"], "not an MCAP file"),
    (["--log", "{empty}"], "no decoded PlantMeasA"),
    (["--log", "{eval}"], "evaluation wind"),
    (["--log", "{log}", "--theta", "{theta}"], "not JSON"),
    (["--log", "{log}", "--theta", "{short}"], "needs 12 values"),
    (["--log", "{log}", "--window", "100"], "no usable window of 100 s"),
    (["--log", "{log}", "--window", "5"], "--window must be >= 10"),
    (["--log", "{log}", "--out", "{text}/new.json"], "not a directory"),
    (["--log", "{log}", "--iterations", "10"], "--iterations must be >= 50"),
])
def test_bad_input_is_one_line_and_exit_2_and_writes_nothing(bad_logs, log, tmp_path, capsys,
                                                             args, words):
    names = dict({k: str(v) for k, v in bad_logs.items()}, log=str(log),
                 missing=str(tmp_path / "missing.mcap"))
    out = tmp_path / "out" / "new.json"
    argv = ["--theta", "rlmcmc", "--out", str(out), "--window", "20", "--no-progress"]
    argv = argv + [a.format(**names) for a in args]       # later options win
    capsys.readouterr()
    assert main(["relearn", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("bench relearn: error:") and words in err, err
    assert not (tmp_path / "out").exists()


def test_cli_error_in_a_real_process(tmp_path):
    res = subprocess.run([sys.executable, "-m", "bench", "relearn", "--log", str(tmp_path / "x"),
                          "--theta", "rlmcmc", "--out", str(tmp_path / "o.json")],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "no such file" in res.stderr
