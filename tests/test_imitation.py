"""Training stage S4's start (learner/mh/imitation.py): the causal MPC's feedback law, its fit by
the rich RBF, and `bench train --stage 4` in a short seeded version (the full stage's figures are
in docs/learning.md, "Capturing the gusts: stage S4")."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.cli import main
from controller.planning.mpc import MpcSettings
from controller.policies import rbf_policy
from controller.thetas import load_theta, shipped_theta_path
from learner.campaigns.gusts import wind_classes
from learner.mh.imitation import ACTIVE, imitation_theta, mpc_law
from learner.mh.train import theta_s0
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams

WINDS = ["kaimal:mean=6,ti=0.3,seed=1041", "kaimal:mean=8,ti=0.25,seed=1043"]
NOISY = PlantParams.from_knobs(noise=True)


@pytest.fixture(scope="module")
def fitted():
    return imitation_theta(WINDS, 40.0, theta_s0("rich"), NOISY)


def test_the_mpc_law_is_a_speed_tracker_that_starts_later_in_stronger_wind():
    u, omega, table = mpc_law(MpcSettings())
    assert table.shape == (u.size, omega.size) and omega[1] == pytest.approx(0.4)
    assert np.all(table >= 0.0) and np.all(table <= NOISY.i_max_a)
    assert np.all(np.diff(table, axis=1) >= -1e-9)  # more current the faster the rotor turns
    zero_until = [omega[np.flatnonzero(row > 0)[0]] for row in table[(u >= 3) & (u <= 12)]]
    assert np.all(np.diff(zero_until) >= 0) and zero_until[-1] > zero_until[0] + 10.0
    assert np.all(table[:, -1] == NOISY.i_max_a)


def test_the_fit_follows_the_law_with_two_inputs_and_beats_kw2_on_a_gusty_wind(fitted):
    theta, doc, (u, omega, table, weights) = fitted
    assert theta.shape == (42,) and doc["status"] > 0 and doc["rms_a_visited"] < 0.8
    w = theta[6:].reshape(6, 6)
    assert np.all(w[:, [j for j in range(6) if j not in ACTIVE]] == 0.0)
    assert np.all(np.abs(w) < 1000.0)  # the ridge keeps the weights from cancelling
    assert weights.max() == pytest.approx(1.0 + 0.01) and weights.min() >= 0.01
    sc = Scenario(WINDS[0], 60.0, NOISY, seed=2)
    kw2 = sc.run("kw2").metrics["energy_elec_J"]
    fit = sc.run(rbf_policy(theta, name="rbf-rich")).metrics["energy_elec_J"]
    assert fit > 1.01 * kw2


def test_stage4_trains_the_rich_rbf_from_the_imitation(tmp_path, fitted):
    args = ["train", "--stage", "4", "--iterations", "50", "--chains", "1", "--duration", "40",
            "--out", str(tmp_path), "--no-progress"] + [a for w in WINDS for a in ("--wind", w)]
    assert main(args) == 0
    start = json.loads((tmp_path / "imitation_S4.json").read_text())
    assert start["theta"] == [float(x) for x in fitted[0]]  # the same fit, deterministically
    assert (tmp_path / "imitation_S4.png").read_bytes()[:4] == b"\x89PNG"
    doc = json.loads((tmp_path / "theta_S4.json").read_text())
    assert doc["policy"] == "rbf-rich" and doc["reward"] == "energy" and doc["stage"] == "S4"
    assert "imitation_S4.json" in doc["init"] and doc["winds"] == WINDS
    chains = np.load(tmp_path / "chains_S4.npz")
    assert np.array_equal(chains["theta0"], fitted[0])
    assert 0.0 < doc["acceptance"] < 1.0 and not np.array_equal(doc["theta"], fitted[0])


def test_stage4_refuses_the_paper_policy(tmp_path, capsys):
    assert main(["train", "--stage", "4", "--policy", "paper", "--iterations", "50",
                 "--out", str(tmp_path / "t"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rich" in err[0], err
    assert not (tmp_path / "t").exists()


def test_the_shipped_rlmcmc_takes_the_gusts_on_held_out_winds():
    """The issue's bounds on `bench gusts`' held-out winds (600 s, noise on, noise seed 1): the
    shipped rlmcmc >= 1.005 x kw2's E_elec on average at ti 0.35, >= 0.995 x on every Dryden and
    ti 0.15 / 0.25 wind (docs/learning.md, "Capturing the gusts: stage S4")."""
    assert load_theta(shipped_theta_path())[1]["stage"] == "S4"
    classes = wind_classes()
    ratios = {}
    for name, winds in classes.items():
        ratios[name] = []
        for wind in winds:
            sc = Scenario(wind, 600.0, NOISY, seed=1)
            ratios[name].append(sc.run("rlmcmc").metrics["energy_elec_J"]
                                / sc.run("kw2").metrics["energy_elec_J"])
    assert np.mean(ratios["kaimal ti 0.35"]) >= 1.005
    assert min(min(r) for name, r in ratios.items() if name != "kaimal ti 0.35") >= 0.995
