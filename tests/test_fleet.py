"""bench fleet make and bench fleet relearn (bench/fleet/fleet_make.py, bench/fleet/fleet.py): a small aged
fleet from the bus, relearned turbine by turbine on both engines with the same thetas, the theta
`bench relearn` gives, an unusable turbine reported and skipped, bad input one line, exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.cli import main as bench_main
from bench.fleet.fleet_make import AGING_RANGES, draw_turbines
from controller.thetas import load_theta, shipped_theta_path

RELEARN = ["--iterations", "50", "--window", "12", "--heldout-duration", "20", "--no-progress"]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    """Two aged turbines' 30 s logs from the bus, and a folder holding a broken log."""
    site = tmp_path_factory.mktemp("fleet") / "site"
    assert bench_main(["fleet", "make", "--turbines", "2", "--out", str(site), "--minutes", "0.5",
                       "--seed", "2", "--no-progress"]) == 0
    (site / "broken").mkdir()
    (site / "broken" / "log.mcap").write_bytes((site / "turbine-1" / "log.mcap").read_bytes()[:5000])
    return site


def test_aging_is_drawn_per_turbine_within_the_stated_ranges():
    turbines = draw_turbines(6, 9)
    assert draw_turbines(6, 9) == turbines and len({t.plant for t in turbines}) == 6
    for t in turbines:
        knobs = dict(kv.split("=") for kv in t.plant.split(","))
        assert all(lo <= float(knobs[k]) <= hi for k, (lo, hi) in AGING_RANGES.items())


def test_fleet_relearn_same_thetas_on_both_engines(fleet, tmp_path, cli, ray_engine):
    doc = json.loads((fleet / "fleet.json").read_text())
    assert [t["name"] for t in doc["turbines"]] == ["turbine-1", "turbine-2"]
    assert all(t["command_timeouts"] == 0 for t in doc["turbines"])
    status, out, err = cli("fleet", "relearn", str(fleet), "--out", str(tmp_path / "local"),
                           *RELEARN)
    assert status == 0, err
    assert "broken: skipped (log" in out
    report = json.loads((tmp_path / "local" / "report.json").read_text())
    assert [r["name"] for r in report["turbines"]] == ["broken", "turbine-1", "turbine-2"]
    assert report["skipped"] == 1 and report["relearned"] + report["kept"] == 2
    for name in ("report.md", "fleet.png"):
        assert (tmp_path / "local" / name).stat().st_size > 0
    for row in report["turbines"][1:]:
        assert row["truth"] and set(row["heldout"]) == {"twin", "truth"}
        theta = json.loads(Path(row["theta"]).read_text())
        shipped = load_theta(shipped_theta_path())[1]
        assert theta["version"] == row["version"] and theta["policy"] == shipped["policy"]
    status, out, err = cli("fleet", "relearn", str(fleet / "turbine-2"), "--out",
                           str(tmp_path / "ray"), "--engine", "ray", *RELEARN)
    assert status == 0, err
    a, b = report["turbines"][2], json.loads((tmp_path / "ray" / "report.json").read_text())[
        "turbines"][0]
    assert json.loads(Path(a["theta"]).read_text())["theta"] == \
        json.loads(Path(b["theta"]).read_text())["theta"]
    assert a["heldout"] == b["heldout"] and a["knobs"] == b["knobs"]


@pytest.mark.parametrize("argv, needle", [
    (["relearn", "{empty}", "--out", "{out}"], "no MCAP log (*.mcap) in it nor in a sub-folder"),
    (["relearn", "{tmp}/missing", "--out", "{out}"], "not a directory"),
    (["relearn", "{empty}", "--out", "{out}", "--iterations", "5"], "--iterations must be >= 50"),
    (["make", "--turbines", "0", "--out", "{out}"], "must be an integer >= 1"),
    pytest.param(["make", "--turbines", "2", "--out", "{out}", "--engine", "ray", "--ray-address",
                  "127.0.0.1:9"], "cannot reach a Ray cluster there",
                 marks=pytest.mark.extra("fleet")),
])
def test_bad_fleet_input_is_one_line(tmp_path, cli, argv, needle):
    (tmp_path / "empty").mkdir()
    names = {"empty": str(tmp_path / "empty"), "out": str(tmp_path / "out"), "tmp": str(tmp_path)}
    status, out, err = cli("fleet", *[a.format(**names) for a in argv])
    assert status == 2 and len(err.splitlines()) == 1 and needle in err, err
    assert err.startswith("bench fleet") and not (tmp_path / "out").exists()
