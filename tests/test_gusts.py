"""`bench gusts` (learner/campaigns/gusts.py) in a short seeded version: every wind class, every
controller and the report files (the full campaign's figures are in docs/learning.md, "The
causal MPC")."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.cli import main
from learner.campaigns.gusts import CONTROLLERS, gusts, wind_classes
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams


def test_short_campaign_writes_the_table_per_wind_class(tmp_path):
    r = gusts(tmp_path, duration_s=4.0, mpc="mpc:horizon=2", progress=False, cost_s=1.0)
    assert list(r["classes"]) == ["dryden", "kaimal ti 0.15", "kaimal ti 0.25", "kaimal ti 0.35"]
    for row, winds in zip(r["classes"].values(), wind_classes().values()):
        assert row["winds"] == winds and len(winds) == 4
        assert all("seed=" in w and int(w.rsplit("=", 1)[1]) < 1000 for w in winds)  # held out
        assert set(row["controllers"]) == set(CONTROLLERS) - {"kw2"}
    assert {p.name for p in tmp_path.iterdir()} == {"report.md", "report.json", "gusts.png"}
    assert json.loads((tmp_path / "report.json").read_text())["energies"] == r["energies"]
    assert "| kaimal ti 0.35 |" in (tmp_path / "report.md").read_text()
    assert r["cost"]["periods"] == 100 and r["cost"]["mean_ms"] > 0
    # the numbers are the simulator's (noise on, noise seed 1), and a class row is the mean of
    # its winds' ratios to kw2
    wind = wind_classes()["kaimal ti 0.35"][0]
    sc = Scenario(wind, 4.0, PlantParams.from_knobs(noise=True), seed=1)
    for name, spec in (("kw2", "kw2"), ("mpc", "mpc:horizon=2")):
        assert r["energies"][wind][name] == sc.run(spec).metrics["energy_elec_J"]
    row = r["classes"]["kaimal ti 0.35"]
    ratios = [r["energies"][w]["mpc"] / r["energies"][w]["kw2"] for w in row["winds"]]
    assert row["controllers"]["mpc"]["mean"] == pytest.approx(np.mean(ratios), rel=1e-12)
    assert row["controllers"]["mpc"]["min"] == min(ratios)


def test_bad_options_are_one_line_exit_2(tmp_path, capsys):
    for args in (["--mpc", "kw2"], ["--mpc", "mpc:ke=2"], ["--per-mean", "10"],
                 ["--duration", "0.1"]):
        assert main(["gusts", "--out", str(tmp_path / "g"), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "error" in err[0], err
    assert not (tmp_path / "g").exists()
