"""The DDPG actor's kernel: a small multilayer perceptron evaluated with numba, no torch.

:func:`actor_output` maps the estimator's six outputs (U_w [m/s], dU_w/dt [m/s^2], I_L [A], V_L
[V], omega_r [rad/s], d omega_r/dt [rad/s^2]) through x = (est - offset) * scale, ReLU hidden
layers and a tanh output a in [-1, 1]; :func:`actor_step` returns I_L_ref = g(omega_r) (a + 1) /
2 * I_max [A], with :func:`guard_gain` g = 0 below cut_in, a linear soft start to cut_full, 1
above (docs/ddpg.md; cut_full <= cut_in: the P&O's plain step). It has no state and raises
nothing. ``prm`` (built by controller/ddpg/actor.py): [i_max, cut_in, cut_full, n_lin, sizes s_0 ..
s_n_lin (s_0 = 6, s_n_lin = 1), offset (s_0), scale (s_0), then per layer W_l (s_l x s_(l-1),
row-major) and b_l (s_l)]."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

ACT_IMAX, ACT_CUTIN, ACT_CUTFULL, ACT_NLIN, ACT_SIZE0 = range(5)


@njit(cache=True)
def actor_output(prm: np.ndarray, est: np.ndarray) -> float:
    """The normalised action a = tanh(...) in [-1, 1] of the MLP in ``prm`` at ``est``."""
    n_lin = int(prm[ACT_NLIN])
    width = 0
    for k in range(n_lin + 1):
        width = max(width, int(prm[ACT_SIZE0 + k]))
    h = np.zeros(width)
    g = np.zeros(width)
    n_in = int(prm[ACT_SIZE0])
    pos = ACT_SIZE0 + n_lin + 1
    for j in range(n_in):
        h[j] = (est[j] - prm[pos + j]) * prm[pos + n_in + j]
    pos += 2 * n_in
    for layer in range(n_lin):
        n_out = int(prm[ACT_SIZE0 + layer + 1])
        bias = pos + n_out * n_in
        for i in range(n_out):
            s = prm[bias + i]
            row = pos + i * n_in
            for j in range(n_in):
                s += prm[row + j] * h[j]
            g[i] = s if layer == n_lin - 1 or s > 0.0 else 0.0
        pos = bias + n_out
        for i in range(n_out):
            h[i] = g[i]
        n_in = n_out
    return math.tanh(h[0])


def soft_start_end(cut_in_rad_s: float, cut_full_rad_s: float | None) -> float:
    """Where the guard's soft start ends [rad/s]: ``cut_full_rad_s``, or cut_in when it is None
    (no ramp: the plain step). The kernel's parameters (controller.ddpg.actor.actor_prm), an actor
    file's guard (actor_guard) and the gym env take that default from here; load_actor checks
    a file's value against the same default."""
    return float(cut_in_rad_s if cut_full_rad_s is None else cut_full_rad_s)


@njit(cache=True)
def guard_gain(omega: float, cut_in: float, cut_full: float) -> float:
    """The cut-in guard g(omega) of the module docstring: 0, a ramp, 1."""
    if omega < cut_in:
        return 0.0
    if omega < cut_full:
        return (omega - cut_in) / (cut_full - cut_in)
    return 1.0


@njit(cache=True)
def actor_step(prm: np.ndarray, z: np.ndarray, est: np.ndarray) -> float:
    """I_L_ref [A] = g(omega_r) (a + 1) / 2 * I_max (z[1], the measured omega_r; the guard
    of the module docstring); policy_step clips it to [0, I_max]."""
    g = guard_gain(z[1], prm[ACT_CUTIN], prm[ACT_CUTFULL])
    if g == 0.0:
        return 0.0
    return g * 0.5 * (actor_output(prm, est) + 1.0) * prm[ACT_IMAX]
