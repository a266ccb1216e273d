"""The numba estimator is filterpy's Kalman filter, step for step, and it estimates well."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from controller.estimator import E_DU, E_DW, E_U, EstimatorSettings, StateEstimator, transition
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams


def test_kernel_matches_filterpy_step_by_step():
    plant = PlantParams()
    est = StateEstimator(plant)
    rng = np.random.default_rng(0)
    n = 1500
    t = np.arange(n) * plant.dt_control_s
    z = np.column_stack([8 + np.sin(0.3 * t), 20 + 3 * np.sin(0.2 * t), 5 + 0 * t, 18 + 0 * t])
    z += rng.normal(size=z.shape) * plant.noise.as_array()
    filters = []
    settings = EstimatorSettings()
    quant = plant.quant.measurement_array()
    for s in range(4):
        kf = KalmanFilter(dim_x=3, dim_z=1)
        kf.F = transition(plant.dt_control_s)
        kf.H = np.array([[1.0, 0.0, 0.0]])
        r = plant.noise.as_array()[s] ** 2 + quant[s] ** 2 / 12
        kf.R = np.array([[r]])
        kf.Q = Q_continuous_white_noise(3, plant.dt_control_s, settings.q[s])
        kf.P = np.diag([r, settings.rate_sd0[s] ** 2, settings.acc_sd0[s] ** 2])
        kf.x = np.array([z[0, s], 0.0, 0.0])
        filters.append(kf)
    est.step(z[0])
    for k in range(1, n):
        out = est.step(z[k]).copy()
        for kf, zs in zip(filters, z[k]):
            kf.predict()
            kf.update(np.array([zs]))
        ref = np.array([filters[0].x[0], filters[0].x[1], filters[2].x[0], filters[3].x[0],
                        filters[1].x[0], filters[1].x[1]])
        np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-9)


def test_rate_estimates_track_a_sine_wind():
    """On 10 + 2 sin(0.2 t) with sensor noise the wind-rate estimate follows 0.4 cos(0.2 t)."""
    result = Scenario("sine:10,2,0.2", 150.0, PlantParams(), seed=4).run("kw2", record=True)
    t = result.column("t_s")
    du = result.column("est_du_w")
    late = t > 20
    true_du = 0.4 * np.cos(0.2 * t)
    err = du[late] - true_du[late]
    assert np.sqrt(np.mean(err**2)) < 0.08
    # correlation with the truth, not a flat line
    assert np.corrcoef(du[late], true_du[late])[0, 1] > 0.95


def test_estimator_output_order_and_reset():
    est = StateEstimator()
    z = np.array([8.0, 20.0, 5.0, 18.0])
    out = est.step(z)
    assert out[E_U] == 8.0 and out[E_DU] == 0.0 and out[E_DW] == 0.0
    for _ in range(200):
        out = est.step(z)
    assert out[E_U] == pytest.approx(8.0) and abs(out[E_DU]) < 1e-9
    est.reset()
    assert est.tick == 0 and np.all(est.est == 0)
