"""The DP backward pass over rotor speed: the kernel the oracle and the MPC controller share.

controller/planning/oracle.py solves it once over the whole known wind (docs/learning.md, the evaluation
protocol's upper bound); controller/planning/mpc.py solves it every few control periods over a short
horizon of forecast wind (docs/learning.md, "The causal MPC"). The model, grids, protection
handling and speed notes are in docs/learning.md "Decisions", "The oracle"; everything here is
in SI units (omega [rad/s], currents [A], energies [J], times [s]).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dbc.errors import SpecError
from plant_emulator.kernels import aero_torque, load_voltage, short_circuit_current
from plant_emulator.params import CP_POLY, P_B, P_IMAX, P_J, P_KT, P_WRESET, P_WTRIP, PlantParams


@njit(cache=True, inline="always")
def _wind_at(wind, x):
    """U_w at fractional plant-step index x >= 0, linear between samples."""
    j = int(x)
    last = wind.shape[0] - 1
    if j >= last:
        return wind[last]
    return wind[j] + (x - j) * (wind[j + 1] - wind[j])


@njit(cache=True, inline="always")
def _interp(v, inv_d, omega):
    """v (nodes 0, d, 2d, ...) at omega, linear, clamped to the grid."""
    n = v.shape[0]
    pos = min(omega * inv_d, n - 1.0)
    j = min(int(pos), n - 2)
    return v[j] + (pos - j) * (v[j + 1] - v[j])


@njit(cache=True, inline="always")
def _rate(omega, i_cmd, u, p, clamp):
    """(domega/dt, V_L I) with the current instantaneous; clamp=False only where I_sc >= I_cmd."""
    i = min(i_cmd, short_circuit_current(omega, p)) if clamp else i_cmd
    dw = (aero_torque(omega, u, p) - p[P_B] * omega - p[P_KT] * i) / p[P_J]
    if omega <= 0.0 and dw < 0.0:
        dw = 0.0
    return dw, load_voltage(omega, i, p) * i


@njit(cache=True, inline="always")
def _lowest(x):
    lo = x[0]
    for m in range(1, x.shape[0]):
        lo = min(lo, x[m])
    return lo


@njit(cache=True, error_model="numpy")
def _heun_stage2(om, pr, ic, r, w1, f0, u1, h, p, w_safe):
    """Second Heun stage at w1 (every candidate), finishing the sub-step into om and r."""
    clamp = _lowest(w1) < w_safe
    imax = p[P_IMAX]
    for m in range(om.shape[0]):
        ir = imax if pr[m] > 0.0 else ic[m]
        f1, e1 = _rate(w1[m], ir, u1, p, clamp)
        om[m] = max(om[m] + 0.5 * h * (f0[m] + f1), 0.0)
        r[m] += 0.5 * h * e1


@njit(cache=True, error_model="numpy")
def _substep(om, pr, ic, r, w1, f0, u0, u1, h, p, w_safe):
    """One Heun sub-step of every candidate (omega, protection flag, command), protection first."""
    trip = p[P_WTRIP]
    reset = p[P_WRESET]
    imax = p[P_IMAX]
    n = om.shape[0]
    for m in range(n):
        w = om[m]
        pr[m] = 1.0 if w > trip else (0.0 if w < reset else pr[m])
    clamp = _lowest(om) < w_safe
    for m in range(n):
        ir = imax if pr[m] > 0.0 else ic[m]
        f, e = _rate(om[m], ir, u0, p, clamp)
        f0[m] = f
        r[m] += 0.5 * h * e
        w1[m] = max(om[m] + h * f, 0.0)
    _heun_stage2(om, pr, ic, r, w1, f0, u1, h, p, w_safe)


@njit(cache=True, error_model="numpy")
def _node(w, tw0, ic, ic0, e0, us, n_sub, h, p, w_safe, om, pr, r, w1, f0):
    """Every command ic from node omega = w with the flag clear (w <= omega_trip).

    The first stage of the first sub-step needs T_w(w, u0) (tw0, once per node) and the node's
    clamped currents ic0 and powers e0 (time-independent, computed once per solve).
    """
    c = (tw0 - p[P_B] * w) / p[P_J]
    kj = p[P_KT] / p[P_J]
    for m in range(om.shape[0]):
        f = c - kj * ic0[m]
        if w <= 0.0 and f < 0.0:
            f = 0.0
        f0[m] = f
        om[m] = w
        pr[m] = 0.0
        r[m] = 0.5 * h * e0[m]
        w1[m] = max(w + h * f, 0.0)
    _heun_stage2(om, pr, ic, r, w1, f0, us[1], h, p, w_safe)
    for s in range(1, n_sub):
        _substep(om, pr, ic, r, w1, f0, us[s], us[s + 1], h, p, w_safe)


@njit(cache=True, error_model="numpy")
def _q_values(om, pr, r, v0, v1, inv_d, q):
    """Stage reward plus the next tick's value (flag clear: v0, set: v1) of every candidate."""
    any_prot = False
    for m in range(om.shape[0]):
        any_prot |= pr[m] > 0.0
    if any_prot:
        for m in range(om.shape[0]):
            q[m] = r[m] + (_interp(v1, inv_d, om[m]) if pr[m] > 0.0 else _interp(v0, inv_d, om[m]))
    else:
        for m in range(om.shape[0]):
            q[m] = r[m] + _interp(v0, inv_d, om[m])


@njit(cache=True)
def backward_pass(p, wind, spc, n_ticks, dt_ctrl, n_sub, d_omega, n_omega, j_trip, j_reset,
                  currents, w_safe, ke_weight, table, value, v_first):
    """Backward pass over n_ticks stages of dt_ctrl [s], the wind [m/s] sampled every spc / n_sub
    samples per sub-step (linear between samples).

    table[k, j] = argmax I_L_ref [A] at node j <= j_trip; value[k] (if it has rows) = V[k] [J]
    with the flag clear; v_first = V[0] (row 0 flag clear, row 1 flag set). The terminal value
    is ke_weight x 0.5 J omega^2 (the oracle: 1, the rotor's kinetic energy).
    """
    inv_d = 1.0 / d_omega
    h = dt_ctrl / n_sub
    dx = spc / n_sub
    n_i = currents.shape[0]
    n_hi = n_omega - j_reset
    v0 = np.empty(n_omega)
    v1 = np.empty(n_omega)
    c0 = np.empty(n_omega)
    c1 = np.empty(n_omega)
    om = np.empty(n_i)
    pr = np.empty(n_i)
    r = np.empty(n_i)
    q = np.empty(n_i)
    w1 = np.empty(n_i)
    f0 = np.empty(n_i)
    hom = np.empty(n_hi)
    hpr = np.empty(n_hi)
    hr = np.empty(n_hi)
    hw1 = np.empty(n_hi)
    hf0 = np.empty(n_hi)
    hq = np.empty(n_hi)
    hic = np.full(n_hi, p[P_IMAX])
    us = np.empty(n_sub + 1)
    ic0 = np.empty((j_trip + 1, n_i))
    e0 = np.empty((j_trip + 1, n_i))
    for j in range(j_trip + 1):
        w = j * d_omega
        isc = short_circuit_current(w, p)
        for m in range(n_i):
            i = min(currents[m], isc)
            ic0[j, m] = i
            e0[j, m] = load_voltage(w, i, p) * i
    half_j = 0.5 * p[P_J] * ke_weight
    for j in range(n_omega):
        w = j * d_omega
        v0[j] = half_j * w * w
        v1[j] = v0[j]
    keep = value.shape[0] > 0
    if keep:
        for j in range(n_omega):
            value[n_ticks, j] = v0[j]
    for k in range(n_ticks - 1, -1, -1):
        for s in range(n_sub + 1):
            us[s] = _wind_at(wind, k * spc + s * dx)
        # flag set (omega >= reset): I_max forced, all such nodes in one batch
        for jj in range(n_hi):
            hom[jj] = (j_reset + jj) * d_omega
            hpr[jj] = 1.0
            hr[jj] = 0.0
        for s in range(n_sub):
            _substep(hom, hpr, hic, hr, hw1, hf0, us[s], us[s + 1], h, p, w_safe)
        _q_values(hom, hpr, hr, v0, v1, inv_d, hq)
        for jj in range(n_hi):
            c1[j_reset + jj] = hq[jj]
        # flag clear (omega <= trip): the decision
        for j in range(j_trip + 1):
            w = j * d_omega
            _node(w, aero_torque(w, us[0], p), currents, ic0[j], e0[j], us, n_sub, h, p, w_safe,
                  om, pr, r, w1, f0)
            _q_values(om, pr, r, v0, v1, inv_d, q)
            best = q[0]
            bi = 0
            for m in range(1, n_i):
                if q[m] > best:
                    best = q[m]
                    bi = m
            c0[j] = best
            table[k, j] = currents[bi]
        # the protection check at the start of the tick makes the flag a function of omega there
        for j in range(j_trip + 1, n_omega):
            c0[j] = c1[j]
        for j in range(j_reset):
            c1[j] = c0[j]
        v0, c0 = c0, v0
        v1, c1 = c1, v1
        if keep:
            for j in range(n_omega):
                value[k, j] = v0[j]
    for j in range(n_omega):
        v_first[0, j] = v0[j]
        v_first[1, j] = v1[j]


def runaway_tsr(plant: PlantParams) -> float:
    """The tip-speed ratio beyond lambda* where C_p' (hence T_w) turns negative."""
    roots = np.roots(np.array(CP_POLY))  # C_q = C_p / lambda, a 5th-order polynomial
    real = sorted(x.real for x in roots if abs(x.imag) < 1e-9 and x.real > 1.0)
    return real[0] * plant.tsr_scale


def clamp_free_speed(p: np.ndarray, i_max: float) -> float:
    """Lowest omega with I_sc(omega) >= I_max (I_sc rises with omega): no clamp at or above it."""
    lo, hi = 0.0, 1.0
    for _ in range(64):  # I_sc is infinite beyond a finite speed for any L_s > 0: a few doublings
        if not short_circuit_current(hi, p) < i_max:
            break
        hi *= 2.0
    else:
        raise SpecError(f"oracle: the load current limit {i_max:g} A is never reached below "
                        f"{hi:g} rad/s (plant outside the model's range?)")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if short_circuit_current(mid, p) < i_max:
            lo = mid
        else:
            hi = mid
    return hi
