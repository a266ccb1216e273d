"""`bench reproduce`: report.md, results.json and figures on a shortened protocol."""

from __future__ import annotations

import json

import pytest

from controller.ddpg.actor import SHIPPED_ACTOR


def test_reproduce_small_protocol_writes_report(tmp_path):
    from learner.campaigns.report import reproduce

    gusts = tmp_path / "gusts"
    gusts.mkdir()
    row = {"winds": ["kaimal:mean=7,ti=0.35,seed=207"], "controllers": {
        "rlmcmc": {"mean": 1.019, "min": 1.012, "share_of_oracle_gain": 0.42},
        "mpc": {"mean": 1.0145, "min": 1.007, "share_of_oracle_gain": 0.32},
        "oracle": {"mean": 1.0459, "min": 1.0331, "share_of_oracle_gain": 1.0}}}
    (gusts / "report.json").write_text(json.dumps(
        {"duration_s": 600.0, "mpc": "mpc", "classes": {"kaimal ti 0.35": row}}))
    out = tmp_path / "out"
    reproduce(out, theta_dir=None, processes=2, progress=False, oracle="none",
              duration_s=40.0, seeds=[1, 2], held=["dryden:seed=11", "kaimal:mean=8,ti=0.25,seed=1"],
              onset_s=30.0, gusts=gusts)
    text = (out / "report.md").read_text()
    for section in ("Step 10 m/s onset", "paper's Dryden", "energy_error_J", "stages side by side",
                    "Held-out", "paper's numbers beside ours", "Capturing the gusts"):
        assert section in text
    assert "| kaimal ti 0.35 | 1.0190 (1.0120) | 1.0145 (1.0070) | 1.0459 (1.0331) | 42% | 32% |" \
        in text
    doc = json.loads((out / "results.json").read_text())
    assert doc["gusts"]["classes"]["kaimal ti 0.35"] == row
    assert set(doc["ten_seeds"]) >= {"rlmcmc", "mppt1", "mppt2", "kw2", "S0", "S2", "S4"}
    assert doc["shipped"] == "S4" and doc["thetas"]["rlmcmc"] == doc["thetas"]["S4"]
    assert doc["onset"]["oracle"]["error"]               # skipped, and said so
    assert set(doc["dryden_seeds"]["kw2"]) == {"1", "2"}
    assert doc["heldout"]["winds"]["dryden:seed=11"]["kw2"]["ratio_elec_to_kw2"] == 1.0
    for png in ("onset_step10.png", "dryden_seed1.png", "ten_seeds_energy_error.png"):
        assert (out / png).stat().st_size > 5000
    assert doc["learning_check"]["S2"]["S0"] is True
    if SHIPPED_ACTOR.exists():  # the DDPG baseline's rows (docs/ddpg.md)
        assert "ddpg" in doc["ten_seeds"] and "ddpg" in doc["dryden_paper_wind"]
        assert "The DDPG baseline" in text and doc["training_cost"]["ddpg"]["env_steps"] > 0


def test_reproduce_bad_input_is_one_line_exit_2(tmp_path, capsys):
    from bench.cli import main

    assert main(["reproduce", "--out", str(tmp_path), "--extra", "nonsense"]) == 2
    assert main(["reproduce", "--out", str(tmp_path), "--extra", "S2=x.json"]) == 2
    assert main(["reproduce", "--out", str(tmp_path), "--thetas", str(tmp_path / "no")]) == 2
    assert main(["reproduce", "--out", str(tmp_path / "r"), "--gusts", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and "not a `bench gusts` report" in err[3], err
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_reproduce_oracle_on_a_short_step(tmp_path):
    pytest.importorskip("controller.planning.oracle")
    from learner.campaigns.report import reproduce

    r = reproduce(tmp_path, progress=False, oracle="all", duration_s=20.0, seeds=[1],
                  held=["dryden:seed=11"], onset_s=20.0)
    o = r["onset"]["oracle"]
    assert "error" not in o, o
    assert o["energy_elec_J"] >= 0.95 * r["onset"]["kw2"]["energy_elec_J"]
    assert "ratio_elec_to_oracle" in r["dryden_paper_wind"]["kw2"]
