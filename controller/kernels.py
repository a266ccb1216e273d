"""Numba kernels of the control policies: one dispatcher, called once per control period.

``policy_step(kind, prm, st, tick, z, est)`` returns I_L_ref [A]. ``z`` is the measurement
(U_w, omega_r, I_L, V_L) and ``est`` the estimator output (U_w, dU_w/dt, I_L, V_L, omega_r,
d omega_r/dt). ``prm`` is the policy's constant parameter array and ``st`` its mutable state;
their layouts are defined per kind below and built by :mod:`controller.policies`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from controller.ddpg.actor_kernel import actor_step
from controller.planning.mpc_kernel import mpc_step

KIND_KW2, KIND_MPPT, KIND_RBF, KIND_RBF_RICH, KIND_TABLE, KIND_MPC, KIND_ACTOR = range(7)

# kw2: prm = [i_max, K, b_fr, K_t]
# mppt: prm = [i_max, dI, ticks_per_period, omega_cut_in]; st = [i_ref, dir, p_sum, n, p_prev, has_prev]
M_IREF, M_DIR, M_PSUM, M_N, M_PPREV, M_HASPREV, M_SIZE = range(7)
# rbf: prm = [i_max, b, c_00..c_55 (node-major, 36), sigma_1..6, m (6 inputs x 5), w (6 | 36)]
# with m[j, i-1] = exp(-(2i - 1) D_j^2 / (2 sigma_j^2)), D_j the centre spacing of input j
RBF_C0 = 2
RBF_SIG0 = RBF_C0 + 36
RBF_M0 = RBF_SIG0 + 6
RBF_W0 = RBF_M0 + 30
# table: prm = [i_max, n_ticks, omega_min, d_omega, n_omega, table (n_ticks x n_omega)]
TAB_T0 = 5
# mpc: prm and st as controller/planning/mpc_kernel.py lays them out
# actor (DDPG): prm as controller/ddpg/actor_kernel.py lays it out; no state


@njit(cache=True, inline="always")
def _clip(x: float, hi: float) -> float:
    return min(max(x, 0.0), hi)


@njit(cache=True)
def rbf_output(prm: np.ndarray, x: np.ndarray, rich: bool) -> float:
    """F(x, theta) = sum_i w_i R_i(x) + b with R_i = sum_j exp(-(x_j - c_ij)^2 / (2 sigma_j^2)).

    The rich variant has one weight per node and input: F = sum_ij w_ij exp(...) + b.
    Two exponentials per input, not six: the centres of input j are equally spaced,
    c_ij = c_0j + i D_j, so with a = x_j - c_0j and s_j = 1 / (2 sigma_j^2)
    g_ij = g_(i-1)j exp(2 a D_j s_j) exp(-(2i - 1) D_j^2 s_j); the last factor depends on theta
    only and is precomputed in prm (RBF_M0). Where that recurrence could overflow or underflow,
    the six are computed directly.
    """
    f = prm[1]
    for j in range(6):
        s = 0.5 / (prm[RBF_SIG0 + j] * prm[RBF_SIG0 + j])
        c0 = prm[RBF_C0 + j]
        a = x[j] - c0
        lead = a * a * s
        grow = 2.0 * a * (prm[RBF_C0 + 6 + j] - c0) * s
        if lead < 600.0 and abs(grow) < 100.0:
            e = math.exp(-lead)
            r = math.exp(grow)
            for i in range(6):
                if i > 0:
                    e = e * r * prm[RBF_M0 + 5 * j + i - 1]
                f += prm[RBF_W0 + (6 * i + j if rich else i)] * e
        else:
            for i in range(6):
                d = x[j] - prm[RBF_C0 + 6 * i + j]
                f += prm[RBF_W0 + (6 * i + j if rich else i)] * math.exp(-d * d * s)
    return f


@njit(cache=True)
def _mppt(prm: np.ndarray, st: np.ndarray, z: np.ndarray) -> float:
    """Perturb and observe on the mean of V_L I_L over each period, with a cut-in guard."""
    if z[1] < prm[3]:
        st[M_IREF] = 0.0
        st[M_DIR] = 1.0
        st[M_PSUM] = 0.0
        st[M_N] = 0.0
        st[M_HASPREV] = 0.0
        return 0.0
    st[M_PSUM] += z[2] * z[3]
    st[M_N] += 1.0
    if st[M_N] >= prm[2]:
        mean = st[M_PSUM] / st[M_N]
        if st[M_HASPREV] > 0.0 and mean <= st[M_PPREV]:
            st[M_DIR] = -st[M_DIR]
        st[M_PPREV] = mean
        st[M_HASPREV] = 1.0
        st[M_IREF] = _clip(st[M_IREF] + st[M_DIR] * prm[1], prm[0])
        st[M_PSUM] = 0.0
        st[M_N] = 0.0
    return st[M_IREF]


@njit(cache=True)
def _table(prm: np.ndarray, tick: int, omega: float) -> float:
    """Time-indexed feedback table I_L_ref(tick, omega), linear in omega (the oracle's policy)."""
    n_ticks = int(prm[1])
    n_omega = int(prm[4])
    k = min(tick, n_ticks - 1)
    pos = (omega - prm[2]) / prm[3]
    pos = min(max(pos, 0.0), n_omega - 1.0)
    j = min(int(pos), n_omega - 2)
    f = pos - j
    row = TAB_T0 + k * n_omega
    return (1.0 - f) * prm[row + j] + f * prm[row + j + 1]


@njit(cache=True)
def policy_step(kind: int, prm: np.ndarray, st: np.ndarray, tick: int, z: np.ndarray,
                est: np.ndarray) -> float:
    """I_L_ref [A] for this control period, clipped to [0, I_max]."""
    if kind == KIND_KW2:
        w = z[1]
        out = (prm[1] * w * w - prm[2] * w) / prm[3]
    elif kind == KIND_MPPT:
        out = _mppt(prm, st, z)
    elif kind == KIND_RBF:
        out = rbf_output(prm, est, False)
    elif kind == KIND_RBF_RICH:
        out = rbf_output(prm, est, True)
    elif kind == KIND_MPC:
        out = mpc_step(prm, st, tick, z, est)
    elif kind == KIND_ACTOR:
        out = actor_step(prm, z, est)
    else:
        out = _table(prm, tick, z[1])
    return _clip(out, prm[0])
