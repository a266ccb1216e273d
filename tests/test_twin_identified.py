"""A twin that is not identified is refused by `bench relearn` (learner/twin/identified.py,
docs/learning.md "When the twin is not identified"): a knob at its range limit, an SE above its
limit, logs of two turbines; `--accept-unidentified-twin` relearns on it with one warning."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from bench.cli import main
from learner.logs.logwindows import cut_windows, group_logs, read_run
from learner.twin.identified import AGREE_K, SE_LIMITS, identification_problems, per_run_fits
from learner.twin.identify import identify
from learner.twin.twin import KNOBS, Twin

FAST = ["--window", "20", "--iterations", "50", "--chains", "1", "--no-progress",
        "--processes", "1"]


def _log(folder: Path, name: str, wind: str, plant: str) -> Path:
    from bench.orchestration.runner import run_bench
    from bench.orchestration.spec import BenchSpec
    from dbc.bus import resolve_bus

    path = folder / name
    run_bench(BenchSpec(wind, "rlmcmc", 40.0, plant=plant, lockstep_timeout_s=0.05),
              resolve_bus("virtual"), log=str(path))
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("turbines")
    return {"nominal": _log(folder, "nom.mcap", "dryden:seed=1000", ""),
            "aged": _log(folder, "aged.mcap", "dryden:seed=1001", "tsr_scale=1.3,friction=3"),
            "aged2": _log(folder, "aged2.mcap", "dryden:seed=1002", "tsr_scale=1.3,friction=3")}


def _relearn(out: Path, *args: str) -> tuple[int, list[str], str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = main(["relearn", "--theta", "rlmcmc", "--out", str(out), *FAST, *args])
    return status, err.getvalue().strip().splitlines(), err.getvalue()


def test_logs_of_two_turbines_are_refused_in_one_line_and_nothing_written(logs, tmp_path):
    out = tmp_path / "both.json"
    status, err, _ = _relearn(out, "--log", str(logs["nominal"]), "--log", str(logs["aged"]))
    assert status == 2 and len(err) == 1, err
    assert err[0].startswith("bench relearn: error: the twin the logs give is not identified: ")
    assert "the logs disagree: " in err[0] and "nom.mcap" in err[0] and "aged.mcap" in err[0]
    assert err[0].endswith("(nothing written; --accept-unidentified-twin relearns on it anyway)")
    assert list(tmp_path.iterdir()) == []


def test_accept_unidentified_twin_relearns_on_it_with_one_warning(logs, tmp_path):
    out = tmp_path / "both.json"
    status, err, _ = _relearn(out, "--log", str(logs["nominal"]), "--log", str(logs["aged"]),
                              "--accept-unidentified-twin")
    assert status == 0 and out.exists()
    warned = "bench relearn: warning: twin: not identified"
    assert [line for line in err if line.startswith(warned)], err
    record = Twin.load(out.with_name("both.twin.json")).fit["identification"]
    assert record["identified"] is False and record["accepted"] is True
    assert len(record["per_run"]) == 2 and record["problems"]
    theta = json.loads(out.read_text())
    assert "--accept-unidentified-twin" in theta["command"]


def test_logs_of_one_turbine_agree(logs):
    runs = [read_run(files) for files in group_logs([str(logs["aged"]), str(logs["aged2"])])]
    windows = [w for i, r in enumerate(runs) for w in cut_windows(r, i, 20.0, "spectral").windows]
    twin = identify(runs, windows)
    fits = per_run_fits(runs, windows, twin)
    assert len(fits) == 2
    assert identification_problems(twin, fits) == [], (twin.knobs, twin.se, fits)


def _twin(**over) -> Twin:
    knobs = {k: 1.0 for k in KNOBS}
    se = {k: 0.01 for k in KNOBS}
    for name, value in over.items():
        (se if name.startswith("se_") else knobs)[name.removeprefix("se_")] = value
    return Twin(knobs, se, 0.05, 3)


def test_the_rules_one_by_one():
    assert identification_problems(_twin(), []) == []
    assert identification_problems(_twin(tsr_scale=1.5), []) == [
        "tsr_scale 1.5 at its range limit 1.5"]
    assert identification_problems(_twin(friction=0.1), []) == [
        "friction 0.1 at its range limit 0.1"]
    assert SE_LIMITS == {"inertia": 0.25, "friction": 1.0, "cp_amp": 0.25, "tsr_scale": 0.25}
    assert identification_problems(_twin(se_cp_amp=0.26), []) == ["cp_amp SE 26.0% above 25%"]
    assert identification_problems(_twin(se_friction=0.9), []) == []
    assert identification_problems(_twin(se_friction=1.51), []) == [
        "friction SE 151.0% above 100%"]
    fit = {"knobs": {k: 1.0 for k in KNOBS}, "se": {k: 0.01 for k in KNOBS}}
    near = dict(fit, name="b", knobs=dict(fit["knobs"], inertia=1.0 + 0.99 * AGREE_K * 0.01414))
    far = dict(fit, name="c", knobs=dict(fit["knobs"], inertia=1.0 + 1.01 * AGREE_K * 0.01415))
    assert identification_problems(_twin(), [dict(fit, name="a"), near]) == []
    (why,) = identification_problems(_twin(), [dict(fit, name="a"), far])
    assert why.startswith("the logs disagree: inertia 1 from a against 1.071 from c (5 SE apart")
