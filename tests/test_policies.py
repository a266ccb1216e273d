"""Policies against their definitions in controllers-and-learning.md."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controller.kernels import policy_step, rbf_output
from controller.policies import THETA_S0, kw2_policy, mppt_policy, rbf_centers, rbf_policy
from controller.specs import parse_controller
from controller.thetas import load_theta
from dbc.errors import SpecError
from plant_emulator.params import kw2_gain


def naive_rbf(theta: np.ndarray, x: np.ndarray) -> float:
    c = rbf_centers()
    sig, w = theta[:6], theta[6:]
    rich = w.size == 36
    f = 3.5
    for i in range(6):
        for j in range(6):
            g = math.exp(-(x[j] - c[i, j]) ** 2 / (2 * sig[j] ** 2))
            f += (w[6 * i + j] if rich else w[i]) * g
    return f


def test_rbf_centres_follow_the_paper():
    c = rbf_centers()
    assert c.shape == (6, 6)
    np.testing.assert_allclose(c[0], [4.66, -8.33, 0.83, 3.32, 5.0, -4.998])
    np.testing.assert_allclose(c[5], [11.31, 8.32, 9.13, 36.52, 35.0, 4.992])
    np.testing.assert_allclose(c[2, 4], 5.0 + 2 * 30.0 / 5)


@pytest.mark.parametrize("n_w", [6, 36])
def test_rbf_kernel_equals_the_formula(n_w):
    rng = np.random.default_rng(1)
    for _ in range(500):
        theta = np.concatenate([np.exp(rng.uniform(-3, 4, 6)), rng.normal(0, 2, n_w)])
        x = rng.uniform(-30, 50, 6)
        got = rbf_output(rbf_policy(theta).prm, x, n_w == 36)
        assert got == pytest.approx(naive_rbf(theta, x), rel=1e-11, abs=1e-11)


def test_theta_s0_saturates_at_i_max():
    policy = rbf_policy(THETA_S0)
    x = np.array([8.0, 0.0, 2.0, 15.0, 20.0, 0.0])
    # sigma = 20 makes every Gaussian ~1: F ~ 36 + 3.5, clipped to I_max
    assert naive_rbf(THETA_S0, x) > 30
    assert policy_step(policy.kind, policy.prm, policy.initial_state(), 0, np.zeros(4), x) == 10.0


def test_kw2_law():
    policy = kw2_policy()
    z = np.array([10.0, 20.0, 0.0, 0.0])
    want = (kw2_gain() * 400 - 0.02 * 20) / 1.0
    assert policy_step(policy.kind, policy.prm, policy.initial_state(), 0, z,
                       np.zeros(6)) == pytest.approx(want)


def test_mppt_perturb_and_observe():
    policy = mppt_policy(0.02, "mppt1")
    st = policy.initial_state()
    est = np.zeros(6)

    def period(power_w: float, omega: float = 20.0) -> float:
        out = 0.0
        for tick in range(10):
            out = policy_step(policy.kind, policy.prm, st, tick, np.array([8, omega, 1.0, power_w]),
                              est)
        return out

    assert period(10.0) == pytest.approx(0.02)   # first period: step in +1 direction
    assert period(12.0) == pytest.approx(0.04)   # power rose: keep going
    assert period(11.0) == pytest.approx(0.02)   # power fell: reverse
    assert period(11.0) == pytest.approx(0.04)   # did not rise: reverse again
    assert period(20.0, omega=3.0) == 0.0        # cut-in guard: below 5 rad/s, zero and restart
    assert period(10.0) == pytest.approx(0.02)


def test_parse_controller_errors(tmp_path):
    with pytest.raises(SpecError, match="unknown controller"):
        parse_controller("lqr")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SpecError, match="not JSON"):
        parse_controller(f"rbf:{bad}")
    neg = tmp_path / "neg.json"
    neg.write_text(json.dumps({"policy": "rbf-paper", "theta": [-1.0] + [1.0] * 11, "version": 1}))
    with pytest.raises(SpecError, match="sigma"):
        load_theta(neg)
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps({"policy": "rbf-paper", "theta": list(THETA_S0), "version": 3}))
    theta, doc = load_theta(ok)
    assert doc["version"] == 3 and np.array_equal(theta, THETA_S0)
