"""Kalman estimator of (U_w, dU_w/dt, I_L, V_L, omega_r, d omega_r/dt) from the bus measurements.

One constant-acceleration Kalman filter per measured signal (state: value, rate, acceleration;
process noise: white jerk of spectral density q [unit^2/s^5]; measurement noise R = sensor sd^2
+ quantum^2/12). The model is linear and time-invariant, so filterpy's ``KalmanFilter`` computes
the gain sequence once (:func:`gain_sequence`, :func:`gain_table`) and the numba kernel
:func:`estimator_step` applies the identical recursion every control period, offline and in the
CAN controller alike (:class:`StateEstimator` wraps it; ``tests/test_estimator.py`` checks it
against filterpy step by step). Outputs are in the signals' units (m/s, m/s^2, A, V, rad/s,
rad/s^2). The tuning of q, measured: docs/learning.md "Decisions", "The estimator's tuning"."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from numba import njit

from plant_emulator.params import PlantParams

N_SIG = 4  # measured signals: U_w, omega_r, I_L, V_L (bus order)
# estimator output order (the RBF input order of the paper)
E_U, E_DU, E_I, E_V, E_W, E_DW = range(6)


@dataclass(frozen=True)
class EstimatorSettings:
    """Jerk spectral densities q per measured signal (U_w, omega_r, I_L, V_L) and initial sds."""

    q: tuple[float, float, float, float] = (0.01, 1.0, 400.0, 400.0)
    rate_sd0: tuple[float, float, float, float] = (2.0, 5.0, 50.0, 50.0)
    acc_sd0: tuple[float, float, float, float] = (5.0, 20.0, 500.0, 500.0)
    max_gain_steps: int = 4000
    noise_sd: tuple[float, float, float, float] | None = field(default=None)


def transition(dt: float) -> np.ndarray:
    """Constant-acceleration state transition over dt [s]."""
    return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])


def gain_sequence(dt: float, r: float, q: float, p0: np.ndarray, max_steps: int) -> np.ndarray:
    """Kalman gains K_1..K_n of filterpy's KalmanFilter for one signal, until they converge.

    Returns an (n, 3) array: row k-1 is the gain of the k-th update after the initialisation at
    the first sample (x = [z0, 0, 0], P = p0). Beyond n the last row is the steady-state gain.
    """
    kf = KalmanFilter(dim_x=3, dim_z=1)
    kf.F = transition(dt)
    kf.H = np.array([[1.0, 0.0, 0.0]])
    kf.Q = Q_continuous_white_noise(dim=3, dt=dt, spectral_density=q)
    kf.R = np.array([[r]])
    kf.P = p0.copy()
    gains = []
    for _ in range(max_steps):
        kf.predict()
        kf.update(np.array([0.0]))
        gains.append(kf.K[:, 0].copy())
        if len(gains) > 1 and np.max(np.abs(gains[-1] - gains[-2])) < 1e-13:
            break
    return np.array(gains)


@njit(cache=True)
def estimator_step(x: np.ndarray, f: np.ndarray, gains: np.ndarray, n_gain: np.ndarray,
                   tick: int, z: np.ndarray, est: np.ndarray) -> None:
    """One filter cycle for all four signals; writes the six estimates into ``est``.

    x: (4, 3) states; gains: (4, n_max, 3); n_gain[s]: rows valid for signal s; z: measurement.
    At tick 0 the state is initialised to [z, 0, 0].
    """
    for s in range(N_SIG):
        if tick == 0:
            x[s, 0] = z[s]
            x[s, 1] = 0.0
            x[s, 2] = 0.0
        else:
            x0 = f[0, 0] * x[s, 0] + f[0, 1] * x[s, 1] + f[0, 2] * x[s, 2]
            x1 = f[1, 1] * x[s, 1] + f[1, 2] * x[s, 2]
            x2 = x[s, 2]
            row = min(tick, n_gain[s]) - 1
            innov = z[s] - x0
            x[s, 0] = x0 + gains[s, row, 0] * innov
            x[s, 1] = x1 + gains[s, row, 1] * innov
            x[s, 2] = x2 + gains[s, row, 2] * innov
    est[0] = x[0, 0]
    est[1] = x[0, 1]
    est[2] = x[2, 0]
    est[3] = x[3, 0]
    est[4] = x[1, 0]
    est[5] = x[1, 1]


@functools.lru_cache(maxsize=16)
def gain_table(dt: float, sd: tuple[float, ...], quant: tuple[float, ...],
               settings: EstimatorSettings) -> tuple[np.ndarray, np.ndarray]:
    """Gains of all four signals, (4, n_max, 3), and the valid rows per signal.

    Depends on the settings only, not on data, so it is computed once per setting (every
    Scenario and controller builds an estimator); the arrays are shared and read-only.
    """
    seqs = []
    for s in range(N_SIG):
        r = sd[s] ** 2 + quant[s] ** 2 / 12.0
        p0 = np.diag([r, settings.rate_sd0[s] ** 2, settings.acc_sd0[s] ** 2])
        seqs.append(gain_sequence(dt, r, settings.q[s], p0, settings.max_gain_steps))
    gains = np.zeros((N_SIG, max(len(g) for g in seqs), 3))
    n_gain = np.zeros(N_SIG, dtype=np.int64)
    for s, g in enumerate(seqs):
        gains[s, : len(g)] = g
        n_gain[s] = len(g)
    gains.flags.writeable = False
    n_gain.flags.writeable = False
    return gains, n_gain


class StateEstimator:
    """The controller's estimator: plain object, numba kernel beneath (units SI)."""

    def __init__(self, plant: PlantParams | None = None, settings: EstimatorSettings | None = None):
        plant = plant or PlantParams()
        self.settings = settings or EstimatorSettings()
        self.dt_s = plant.dt_control_s
        sd = self.settings.noise_sd or tuple(PlantParams().noise.as_array())
        self.gains, self.n_gain = gain_table(self.dt_s, tuple(sd),
                                             tuple(plant.quant.measurement_array()), self.settings)
        self.f = transition(self.dt_s)
        self.x = np.zeros((N_SIG, 3))
        self.est = np.zeros(6)
        self.tick = 0

    def reset(self) -> None:
        self.x[:] = 0.0
        self.est[:] = 0.0
        self.tick = 0

    def step(self, z: np.ndarray) -> np.ndarray:
        """Feed one measurement (U_w, omega_r, I_L, V_L); return the six estimates (a view)."""
        estimator_step(self.x, self.f, self.gains, self.n_gain, self.tick, z, self.est)
        self.tick += 1
        return self.est
