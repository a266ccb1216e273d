"""Relearning on the twin (`bench relearn --twin`) and the fair rival `kw2:twin=FILE.json`
(docs/learning.md "Relearning on the twin", docs/cli.md).

One 40 s lockstep run of rlmcmc on the virtual bus, on a rotor aged to tsr_scale 1.15 (training
wind dryden:seed=1000), is logged once for the module; relearning uses 20 s windows and a few
iterations of one chain, so each relearning takes seconds.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from controller.specs import parse_controller
from controller.twin import TWIN_FORMAT, TWIN_KNOBS, TWIN_VERSION
from learner.logs.logwindows import cut_windows, group_logs, read_run
from learner.relearn import relearn as relearn_module
from learner.relearn.relearn import GUARD_SEEDS, _duration
from learner.sim.reward import RewardSettings, RolloutTarget
from learner.sim.simulator import Scenario
from learner.twin.twin import Twin
from plant_emulator.params import PlantParams

WIND = "dryden:seed=1000"
AGED = "tsr_scale=1.15"
FAST = ["--window", "20", "--iterations", "50", "--chains", "1", "--no-progress",
        "--processes", "1"]


@pytest.fixture(scope="module")
def aged_log(tmp_path_factory) -> Path:
    from bench.orchestration.runner import run_bench
    from bench.orchestration.spec import BenchSpec
    from dbc.bus import resolve_bus

    path = tmp_path_factory.mktemp("twin") / "aged.mcap"
    result = run_bench(BenchSpec(WIND, "rlmcmc", 40.0, plant=AGED, lockstep_timeout_s=0.05),
                       resolve_bus("virtual"), log=str(path))
    assert result["ticks"] == 4000
    return path


def twin_file(path: Path, **knobs: float) -> Path:
    """A minimal TWIN file with the given knobs (the others nominal), standard errors 0."""
    values = {k: knobs.get(k, 1.0) for k in TWIN_KNOBS}
    doc = {"format": TWIN_FORMAT, "version": TWIN_VERSION,
           "knobs": {k: {"value": v, "se": 0.0} for k, v in values.items()},
           "residual_rms_rad_s": 0.0, "windows_used": 0}
    path.write_text(json.dumps(doc))
    return path


def relearn(log: Path, out: Path, *extra: str) -> tuple[dict, dict]:
    """Run `bench relearn --json` on ``log``: (the theta file written, the printed report)."""
    args = ["relearn", "--log", str(log), "--theta", "rlmcmc", "--out", str(out), *FAST, *extra]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([*args, "--json"]) == 0
    return json.loads(out.read_text()), json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def identified(aged_log, tmp_path_factory) -> tuple[Path, dict, dict]:
    out = tmp_path_factory.mktemp("identified") / "new.json"
    theta, report = relearn(aged_log, out)
    return out, theta, report


def test_twin_nominal_rolls_out_the_nominal_plant_as_before(aged_log, tmp_path):
    theta, report = relearn(aged_log, tmp_path / "nominal.json", "--twin", "nominal")
    assert not (tmp_path / "nominal.twin.json").exists()
    assert theta["twin"]["mode"] == "nominal" and theta["twin"]["file"] is None
    assert report["twin"] is None and "kw2_twin" not in report["rivals"]
    # the guard's input score is the input theta on the logged windows of the NOMINAL plant
    run = read_run(group_logs([aged_log])[0])
    windows = cut_windows(run, 0, 20.0).windows
    target = RolloutTarget([w.wind for w in windows], 20.0, PlantParams(),
                           RewardSettings("energy", count_ke=True),
                           initial=[(w.omega0_rad_s, w.i_l0_a) for w in windows])
    theta0 = np.array(report["input"]["values"])
    expected = np.mean([target.evaluate(theta0, [s] * len(windows)) for s in GUARD_SEEDS])
    assert report["guard"]["log_J_input"] == pytest.approx(expected, rel=1e-12)


def test_identified_twin_is_saved_beside_the_theta_and_named_by_it(identified):
    out, theta, report = identified
    twin_path = out.with_name("new.twin.json")
    assert theta["twin"]["file"] == str(twin_path) and theta["twin"]["mode"] == "identify"
    twin = Twin.load(twin_path)
    assert twin.knobs == theta["twin"]["knobs"] == report["twin"]
    assert twin.provenance["logs"] and twin.provenance["relearn_out"] == str(out)
    assert twin.truth["tsr_scale"] == 1.15              # the log's metadata, for the report
    # 40 s of log already point the right way: the aged rotor's optimum moved up
    assert twin.knobs["tsr_scale"] == pytest.approx(1.15, rel=0.03)
    rivals = report["rivals"]
    assert set(rivals) == {"input", "relearned", "kw2", "kw2_twin"}
    assert rivals["kw2"]["vs_kw2"] == 1.0
    assert rivals["kw2_twin"]["gain_K"] < rivals["kw2"]["gain_K"]


def test_knobs_the_log_does_not_pin_are_warned_with_the_log_that_would(identified):
    """40 s of log pin friction to nowhere near 1 %: one warning names each knob above it with its
    SE and the log length fitted_s (SE / 1 %)^2 that would pin it."""
    out, _, report = identified
    twin = Twin.load(out.with_name("new.twin.json"))
    need = twin.log_needed()
    assert "friction" in need
    fitted = twin.fit["fitted_s"]
    assert need["friction"] == pytest.approx(fitted * (twin.se["friction"] / 0.01) ** 2)
    lines = [w for w in report["warnings"] if w.startswith("twin: ")]
    assert len(lines) == 1 and "above 1% SE from 1 min of fitted log" in lines[0]
    for k, seconds in need.items():
        assert f"{k} SE {twin.se[k]:.2%} (about {_duration(seconds)} of log would pin it)" \
            in lines[0]
    assert _duration(42.0) == "1 min" and _duration(5399.0) == "90 min"
    assert _duration(16504.0) == "4.6 h"
    assert lines[0].count(" SE ") == len(need) + 1      # and "above 1% SE from"


def test_a_saved_twin_is_reused_without_identifying(identified, aged_log, tmp_path,
                                                     monkeypatch):
    out, theta, report = identified

    def no_identification(*args, **kwargs):
        raise AssertionError("--twin FILE must not identify")

    monkeypatch.setattr(relearn_module, "identify", no_identification)
    saved = out.with_name("new.twin.json")
    again, report2 = relearn(aged_log, tmp_path / "again.json", "--twin", str(saved))
    assert report2["twin"] == report["twin"]
    assert again["twin"]["mode"] == "file" and again["twin"]["source"] == str(saved)
    assert Twin.load(tmp_path / "again.twin.json").provenance["reused_from"] == str(saved)
    # the same plant, windows and seeds: the same chain and guard as the relearning that made it
    assert again["theta"] == theta["theta"]
    assert report2["guard"]["log_J_input"] == report["guard"]["log_J_input"]


@pytest.mark.parametrize("content, words", [
    ("not json", "not JSON"),
    ('{"format": "vawt-twin", "version": 1, "knobs": {}}', "knob 'inertia' is missing"),
    (None, "cannot read it"),
])
def test_a_bad_twin_file_is_one_line_exit_2_and_nothing_written(aged_log, tmp_path, capsys,
                                                                 content, words):
    bad = tmp_path / "bad.twin.json"
    if content is not None:
        bad.write_text(content)
    out = tmp_path / "sub" / "out.json"
    status = main(["relearn", "--log", str(aged_log), "--theta", "rlmcmc", "--out", str(out),
                   "--twin", str(bad), *FAST])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and words in err[0] and str(bad) in err[0]
    assert not (tmp_path / "sub").exists()


def test_plant_knobs_with_a_twin_are_refused(aged_log, tmp_path, capsys):
    status = main(["relearn", "--log", str(aged_log), "--theta", "rlmcmc", "--out",
                   str(tmp_path / "o.json"), "--plant", AGED, *FAST])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "--twin nominal" in err[0]
    assert list(tmp_path.iterdir()) == []


def kw2_gain_of(spec: str) -> float:
    return float(parse_controller(spec).bind(PlantParams()).prm[1])


def test_kw2_on_a_twin_retunes_k_from_its_cp_curve(tmp_path):
    nominal_k = kw2_gain_of("kw2")
    assert kw2_gain_of(f"kw2:twin={twin_file(tmp_path / 'n.json')}") == nominal_k
    # the optimum at s lambda*: a faster rotor (s > 1) wants less torque per omega^2, and more
    # C_p (cp_amp) more torque
    fast = kw2_gain_of(f"kw2:twin={twin_file(tmp_path / 'f.json', tsr_scale=1.15)}")
    slow = kw2_gain_of(f"kw2:twin={twin_file(tmp_path / 's.json', tsr_scale=0.8)}")
    strong = kw2_gain_of(f"kw2:twin={twin_file(tmp_path / 'c.json', cp_amp=1.1)}")
    assert fast < nominal_k < slow and strong > nominal_k
    # and on the aged rotor it recovers energy the nominal K leaves
    aged = PlantParams.from_knobs(AGED, noise=False)
    spec = f"kw2:twin={tmp_path / 'f.json'}"
    e = {name: Scenario("sine:9,1.5,0.1", 120.0, aged).run(
        parse_controller(name).bind(aged)).metrics["energy_elec_J"] for name in ("kw2", spec)}
    assert e[spec] > 1.01 * e["kw2"]


def test_kw2_twin_spec_refuses_a_bad_file_in_one_line(tmp_path, capsys):
    bad = tmp_path / "t.json"
    bad.write_text('{"format": "vawt-twin", "version": 1, "knobs": {"inertia": 1}}')
    status = main(["simulate", "--wind", "step:8", "--controller", f"kw2:twin={bad}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "twin file" in err[0]


def test_bulk_read_of_a_complete_log_equals_the_message_by_message_read(aged_log, monkeypatch):
    from learner.logs import logwindows

    files = group_logs([aged_log])[0]
    fast = read_run(files)
    monkeypatch.setattr(logwindows, "read_columns", lambda path, topics: None)
    slow = read_run(files)
    for name in ("u_w_m_s", "omega_rad_s", "i_l_a", "mode", "faults"):
        assert np.array_equal(getattr(fast, name), getattr(slow, name), equal_nan=True), name
    assert (fast.first_tick, fast.param_versions, fast.policy_ids, fast.duplicate_ticks,
            fast.complete) == (slow.first_tick, slow.param_versions, slow.policy_ids,
                               slow.duplicate_ticks, slow.complete)
