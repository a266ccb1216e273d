"""The RL-MCMC learner: MH correctness, pseudo-marginal rule, prior rejections, reproducibility,
and that training on a short wind really improves log J over theta_S0."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from learner.mh.mh import log_prior, run_chain
from learner.mh.parallel import run_chains


def _gauss_logpdf(mean, cov):
    inv = np.linalg.inv(cov)

    def f(theta, rng):
        d = theta - mean
        return float(-0.5 * d @ inv @ d)
    return f


def _posterior(mean, cov, prior_var=1e4):
    """Exact posterior of prior N(0, prior_var I) times a Gaussian 'J' N(mean, cov)."""
    p_inv = np.linalg.inv(cov) + np.eye(2) / prior_var
    post_cov = np.linalg.inv(p_inv)
    return post_cov @ np.linalg.inv(cov) @ mean, post_cov


MEAN = np.array([1.0, -2.0])
COV = np.array([[1.0, 0.6], [0.6, 2.0]])


def _check_moments(samples, mean, cov):
    n = len(samples)
    m = samples.mean(axis=0)
    c = np.cov(samples.T)
    # Monte-Carlo error with an integrated autocorrelation time of ~10 for this random walk
    se = np.sqrt(np.diag(cov) * 10.0 / n)
    assert np.all(np.abs(m - mean) < 5 * se), (m, mean, se)
    assert np.allclose(c, cov, atol=0.15 * np.max(np.diag(cov))), (c, cov)


def test_mh_matches_known_gaussian_posterior():
    chain = run_chain(_gauss_logpdf(MEAN, COV), np.zeros(2), 40000, np.random.default_rng(3),
                      step=1.5, n_sigma=0)
    mean, cov = _posterior(MEAN, COV)
    _check_moments(chain.samples[2000:], mean, cov)
    assert 0.2 < chain.acceptance < 0.7


def test_pseudo_marginal_noisy_estimate_keeps_the_posterior():
    """J-hat = J * W with E[W] = 1 (log W ~ N(-s^2/2, s^2)): the kept-estimate rule still samples
    the exact posterior; recomputing the current J-hat would not."""
    base = _gauss_logpdf(MEAN, COV)
    s = 0.6

    def noisy(theta, rng):
        return base(theta, rng) + s * rng.standard_normal() - 0.5 * s * s

    chain = run_chain(noisy, np.zeros(2), 40000, np.random.default_rng(5), step=1.5, n_sigma=0)
    mean, cov = _posterior(MEAN, COV)
    _check_moments(chain.samples[2000:], mean, cov)


def test_acceptance_is_the_symmetric_ratio_with_the_prior():
    """Replay one iteration by hand: accept iff log u < (lp' + lJ') - (lp + lJ)."""
    calls = []

    def target(theta, rng):
        calls.append(theta.copy())
        return -3.0 * float(theta[6])   # depends on one weight only

    theta0 = np.array([5.0] * 6 + [0.5] * 6)
    decisions = 0
    for seed in range(200):
        rng = np.random.default_rng(seed)
        chain = run_chain(target, theta0, 1, rng, step=0.8, log_j0=target(theta0, None))
        replay = np.random.default_rng(seed)
        prop = theta0 + 0.8 * replay.standard_normal(12)
        u = replay.random()
        lp, lpp = log_prior(theta0), log_prior(prop)
        if not math.isfinite(lpp):
            expected = False
        else:
            log_alpha = lpp - 3.0 * prop[6] - (lp - 3.0 * theta0[6])
            expected = log_alpha >= 0 or math.log(u) < log_alpha
        assert bool(chain.accepted[0]) == expected
        np.testing.assert_array_equal(chain.samples[1], prop if expected else theta0)
        decisions += expected
    assert 20 < decisions < 180


def test_prior_zero_density_is_rejected_without_a_rollout():
    count = [0]

    def target(theta, rng):
        count[0] += 1
        assert np.all(theta[:6] > 0), "a rollout was spent on a sigma <= 0 proposal"
        return 0.0

    theta0 = np.array([0.3] * 6 + [1.0] * 6)
    chain = run_chain(target, theta0, 300, np.random.default_rng(1), step=1.0)
    n_prior = chain.prior_rejections
    assert n_prior > 30                           # many proposals have some sigma <= 0
    assert count[0] == 1 + 300 - n_prior == chain.n_rollouts
    assert not np.any(chain.accepted[np.isneginf(chain.log_j_prop)])
    assert np.all(chain.samples[:, :6] > 0)


def test_pseudo_marginal_keeps_the_current_estimate():
    """The current state's J-hat is never recomputed: the kept log J changes only on acceptance."""
    chain = run_chain(lambda th, rng: float(rng.normal()), np.full(12, 5.0), 200,
                      np.random.default_rng(2), step=0.1)
    for k in range(200):
        if chain.accepted[k]:
            assert chain.log_j[k + 1] == chain.log_j_prop[k]
        else:
            assert chain.log_j[k + 1] == chain.log_j[k]
    assert chain.n_rollouts == 201


def _short_target():
    from learner.sim.reward import RolloutTarget

    return RolloutTarget(["step:8"], 30.0)


def test_parallel_chains_are_bit_identical_for_the_same_seed():
    from controller.policies import THETA_S0

    a = run_chains(_short_target, THETA_S0, 40, 2, seed=7, tag=1, processes=2, progress=False)
    b = run_chains(_short_target, THETA_S0, 40, 2, seed=7, tag=1, processes=2, progress=False)
    c = run_chains(_short_target, THETA_S0, 40, 2, seed=7, tag=1, processes=1, progress=False)
    for x, y, z in zip(a, b, c):
        assert np.array_equal(x.samples, y.samples) and np.array_equal(x.samples, z.samples)
        assert np.array_equal(x.log_j, y.log_j) and np.array_equal(x.log_j, z.log_j)
    assert not np.array_equal(a[0].samples, a[1].samples)   # a seed per chain
    d = run_chains(_short_target, THETA_S0, 40, 1, seed=8, tag=1, processes=1, progress=False)
    assert not np.array_equal(a[0].samples, d[0].samples)


def test_rollouts_draw_fresh_sensor_noise():

    # a policy that runs the rotor (so the sensor noise matters); a fixture, not a result
    theta = np.array([16.6, 23.5, 24.2, 16.1, 11.3, 13.7, -3.2, 0.8, -4.8, -3.9, 10.0, 2.2])
    target = _short_target()
    rng = np.random.default_rng(0)
    values = {target(theta, rng) for _ in range(3)}
    assert len(values) == 3
    assert target.evaluate(theta, [5]) == target.evaluate(theta, [5])


@pytest.mark.parametrize("reward", ["paper", "energy"])
def test_training_improves_log_j_over_theta_s0(reward):
    from controller.policies import THETA_S0
    from learner.sim.reward import RewardSettings, RolloutTarget

    target = RolloutTarget(["step:8"], 20.0, settings=RewardSettings(reward))
    chain = run_chain(target, THETA_S0, 100, np.random.default_rng(5))
    theta = chain.point_estimate()
    seeds = [[101], [102], [103]]
    j0 = np.mean([target.evaluate(THETA_S0, s) for s in seeds])
    j1 = np.mean([target.evaluate(theta, s) for s in seeds])
    if reward == "paper":
        assert j1 > j0 + 0.5 * abs(j0), (j0, j1)       # the squared power deficit at least halved
    else:
        assert j1 > j0 + 50.0, (j0, j1)                # > 2.5 % of P_star(10) gained on average
    assert 0.02 < chain.acceptance < 0.9


def test_bench_train_writes_theta_chains_and_diagnostics(tmp_path):
    from bench.cli import main
    from controller.thetas import load_theta

    out = tmp_path / "t"
    rc = main(["train", "--stage", "1", "--iterations", "50", "--chains", "2", "--seed", "3",
               "--out", str(out), "--duration", "30", "--no-progress"])
    assert rc == 0
    theta, doc = load_theta(out / "theta_S1.json")
    assert doc["policy"] == "rbf-paper" and doc["stage"] == "S1" and doc["seed"] == 3
    assert "bench train --stage 1" in doc["command"] and isinstance(doc["version"], int)
    assert math.isfinite(doc["log_J"]) and doc["acceptance"] == doc["acceptance_all"][
        doc["selected_chain"]]
    diag = json.loads((out / "diagnostics_S1.json").read_text())
    assert len(diag["acceptance"]) == 2 and "rhat" in diag and "ess_bulk" in diag
    z = np.load(out / "chains_S1.npz")
    assert z["samples"].shape == (2, 51, 12)
    assert (out / "trace_S1.png").stat().st_size > 1000


def test_bench_train_on_ray_gives_the_local_thetas(tmp_path, ray_engine):
    """--engine ray runs the chains as Ray tasks: the same chains and theta as the local pool."""
    from bench.cli import main

    common = ["train", "--stage", "1", "--iterations", "50", "--chains", "2", "--seed", "4",
              "--duration", "20", "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--out", str(tmp_path / "ray"), "--engine", "ray"]) == 0
    local, ray = (json.loads((tmp_path / d / "theta_S1.json").read_text()) for d in ("local", "ray"))
    assert ray["theta"] == local["theta"] and ray["log_J"] == local["log_J"]
    assert "--engine ray" in ray["command"] and "--engine" not in local["command"]
    a, b = (np.load(tmp_path / d / "chains_S1.npz") for d in ("local", "ray"))
    assert np.array_equal(a["samples"], b["samples"])


def test_bench_train_rejects_bad_input(tmp_path, capsys):
    from bench.cli import main

    assert main(["train", "--stage", "1", "--iterations", "10", "--out", str(tmp_path)]) == 2
    assert main(["train", "--stage", "2", "--out", str(tmp_path / "none"),
                 "--init", str(tmp_path / "missing.json")]) == 2
    assert main(["train", "--algo", "ddpg", "--engine", "ray", "--out", str(tmp_path / "d")]) == 2
    assert main(["train", "--stage", "1", "--ray-address", "127.0.0.1:1", "--out",
                 str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all("error" in line for line in err)
    assert "--engine is an option of --algo rlmcmc" in err[2] and "--engine ray" in err[3]
    assert not (tmp_path / "d").exists() and not (tmp_path / "r").exists()


def test_stage3_refuses_evaluation_seeds():
    from dbc.errors import SpecError
    from learner.mh.train import check_training_winds

    check_training_winds(["dryden:seed=1000", "kaimal:mean=8,ti=0.25,seed=1234", "step:8"])
    with pytest.raises(SpecError):
        check_training_winds(["dryden:seed=3"])


def test_a_proposal_the_policy_refuses_has_zero_likelihood_not_an_error():
    from controller.policies import THETA_S0
    from learner.sim.reward import RewardSettings, RolloutTarget

    target = RolloutTarget(["step:10"], 5.0, settings=RewardSettings("energy"))
    rng = np.random.default_rng(1)
    theta = np.array(THETA_S0, dtype=float)
    assert math.isfinite(target(theta, rng))
    theta[0] = 1e-9  # below the valid sigma range of controller.policies.theta_problem
    assert target(theta, rng) == -math.inf
