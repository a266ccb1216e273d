"""`bench gusts` (learner/gusts.py) in a short seeded version: every wind class, every
controller and the report files (the full campaign's figures are in docs/learning.md, "The
causal MPC")."""

from __future__ import annotations

import json

from bench.cli import main
from learner.gusts import CONTROLLERS, gusts, wind_classes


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


def test_bad_options_are_one_line_exit_2(tmp_path, capsys):
    for args in (["--mpc", "kw2"], ["--mpc", "mpc:ke=2"], ["--per-mean", "10"]):
        assert main(["gusts", "--out", str(tmp_path / "g"), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "error" in err[0], err
    assert not (tmp_path / "g").exists()
