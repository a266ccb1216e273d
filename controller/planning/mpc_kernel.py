"""The MPC controller's kernel: receding-horizon DP over rotor speed on a forecast of the wind.

Every ``replan`` control periods it re-solves :func:`controller.planning.dp.backward_pass` (the oracle's
kernel) over ``n_stages`` stages of ``stage`` control periods each, on a forecast made from the
controller's own estimator at that tick only, U_hat(t) = U_w + dU_w/dt * min(t, ramp_s) [m/s],
clipped to 0 .. WIND_MAX_M_S (``ramp_s`` = 0: persistence). Between re-plans it reads the
current stage's feedback row I_L_ref(omega) [A] at the measured omega_r [rad/s], linear in omega,
as the oracle's table policy does. It sees only the estimator's output and this tick's
measurement, so it is causal; it raises nothing. Layout of ``prm`` and ``st`` below; built by
controller/planning/mpc.py; the defaults and their measurements: docs/learning.md "The causal MPC"."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from controller.planning.dp import backward_pass
from plant_emulator.params import P_SIZE
from plant_emulator.winds.wind_checks import WIND_MAX_M_S

# prm = [i_max [A], n_stages, stage [ticks], replan [ticks], d_omega [rad/s], ramp_s [s],
#        ke_weight, dt_ctrl [s], n_sub, j_trip, j_reset, w_safe [rad/s],
#        runaway [rad/s per m/s], w_floor [rad/s], n_currents, plant pack (P_SIZE), currents [A]]
(MPC_IMAX, MPC_NSTAGE, MPC_STAGE, MPC_REPLAN, MPC_DOMEGA, MPC_RAMP, MPC_KE, MPC_DT, MPC_NSUB,
 MPC_JTRIP, MPC_JRESET, MPC_WSAFE, MPC_RUNAWAY, MPC_WFLOOR, MPC_NCUR, MPC_P0) = range(16)
MPC_CUR0 = MPC_P0 + P_SIZE
# st = [rows of the plan kept (replan / stage rounded up) x (j_trip + 1) currents [A]]
if P_SIZE != 19:  # _plant_tuple spells the pack out element by element
    raise ImportError(f"controller/planning/mpc_kernel.py expects a plant pack of 19 values, not {P_SIZE}")


@njit(cache=True, inline="always")
def _plant_tuple(a, o):
    """The plant pack a[o:o + 19] as a tuple: backward_pass's work arrays cannot alias it."""
    return (a[o], a[o + 1], a[o + 2], a[o + 3], a[o + 4], a[o + 5], a[o + 6], a[o + 7], a[o + 8],
            a[o + 9], a[o + 10], a[o + 11], a[o + 12], a[o + 13], a[o + 14], a[o + 15],
            a[o + 16], a[o + 17], a[o + 18])


@njit(cache=True)
def forecast(u0: float, du: float, ramp_s: float, dt_s: float, n: int) -> np.ndarray:
    """U_hat [m/s] at t = 0, dt_s, ..., n dt_s: U_w + dU_w/dt min(t, ramp_s), within 0 .. 40."""
    out = np.empty(n + 1)
    for i in range(n + 1):
        u = u0 + du * min(i * dt_s, ramp_s)
        out[i] = min(max(u, 0.0), WIND_MAX_M_S)
    return out


@njit(cache=True)
def plan(prm: np.ndarray, st: np.ndarray, u0: float, du: float) -> None:
    """Solve the DP over the horizon from the forecast at this tick; keep its first rows in st."""
    n_stages = int(prm[MPC_NSTAGE])
    n_sub = int(prm[MPC_NSUB])
    stage_s = prm[MPC_STAGE] * prm[MPC_DT]
    d_omega = prm[MPC_DOMEGA]
    j_trip = int(prm[MPC_JTRIP])
    n_cur = int(prm[MPC_NCUR])
    wind = forecast(u0, du, prm[MPC_RAMP], stage_s / n_sub, n_stages * n_sub)
    u_top = 0.0
    for i in range(wind.shape[0]):
        u_top = max(u_top, wind[i])
    w_top = max(prm[MPC_WFLOOR], prm[MPC_RUNAWAY] * u_top + 1.0)
    n_omega = int(math.ceil(w_top / d_omega)) + 1
    table = np.empty((n_stages, j_trip + 1))
    value = np.empty((0, n_omega))
    v_first = np.empty((2, n_omega))
    backward_pass(_plant_tuple(prm, MPC_P0), wind, n_sub, n_stages, stage_s, n_sub, d_omega,
                  n_omega, j_trip, int(prm[MPC_JRESET]), prm[MPC_CUR0:MPC_CUR0 + n_cur],
                  prm[MPC_WSAFE], prm[MPC_KE], table, value, v_first)
    n_keep = st.shape[0] // (j_trip + 1)
    for r in range(n_keep):
        for j in range(j_trip + 1):
            st[r * (j_trip + 1) + j] = table[r, j]


@njit(cache=True)
def mpc_step(prm: np.ndarray, st: np.ndarray, tick: int, z: np.ndarray,
             est: np.ndarray) -> float:
    """I_L_ref [A] at this tick: re-plan every ``replan`` ticks, then the current stage's row."""
    replan = int(prm[MPC_REPLAN])
    phase = tick % replan
    if phase == 0:
        plan(prm, st, est[0], est[1])
    n_om = int(prm[MPC_JTRIP]) + 1
    row = (phase // int(prm[MPC_STAGE])) * n_om
    pos = min(max(z[1] / prm[MPC_DOMEGA], 0.0), n_om - 1.0)
    j = min(int(pos), n_om - 2)
    f = pos - j
    return (1.0 - f) * st[row + j] + f * st[row + j + 1]
