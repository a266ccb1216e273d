"""Numba kernels of the plant: aerodynamics, PMSG/rectifier, current loop, integrator, protection.

Every function takes the packed parameter array ``p`` (layout in :mod:`plant_emulator.params`).
The plant state is a small float64 array (``S_*`` layout below) so that the offline rollout
kernel and the CAN emulator node advance exactly the same numbers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant_emulator.params import (
    CP_FIT_EDGE,
    CP_POLY,
    CQ_DRAG,
    CQ_LIFT,
    P_B,
    P_CPAMP,
    P_CPSTAR,
    P_E_K,
    P_IMAX,
    P_J,
    P_KT,
    P_LB,
    P_R,
    P_RD_K,
    P_RDC,
    P_RHO,
    P_TAU,
    P_TSR,
    P_UFLOOR,
    P_VTRIP,
    P_WRESET,
    P_WTRIP,
    P_X_K,
)

# plant state layout
S_OMEGA, S_IL, S_PROT, S_FAULTS, S_SIZE = range(5)
# accumulator layout: energies [J] and maxima of the realised signals
A_ESTAR, A_EAERO, A_EELEC, A_EFRIC, A_ECU, A_MAXI, A_MAXV, A_MAXW, A_SIZE = range(9)
# fault bits: the DBC's PlantStatus.Faults VAL_ table (dbc.database.FAULT_BITS), as the plain ints
# numba compiles in (its cache keys on this file, not the DBC); tests/test_codec.py ties them
F_OVERSPEED = 1
F_OVERVOLTAGE = 2
F_CMD_TIMEOUT = 4

_P1, _P2, _P3, _P4, _P5, _P6 = CP_POLY


@njit(cache=True, inline="always")
def cq_nominal(lam: float) -> float:
    """Torque coefficient C_q = C_p / lambda of the nominal rotor (finite at lambda = 0): the
    fitted polynomial up to lambda = CP_FIT_EDGE, beyond it lift minus blade drag,
    CQ_LIFT - CQ_DRAG lambda^2, with the same value and slope at the edge."""
    if lam > CP_FIT_EDGE:
        return CQ_LIFT - CQ_DRAG * lam * lam
    return ((((_P1 * lam + _P2) * lam + _P3) * lam + _P4) * lam + _P5) * lam + _P6


@njit(cache=True)
def cp(lam: float, p: np.ndarray) -> float:
    """Power coefficient with the knobs: C_p'(lambda) = a C_p(lambda / s)."""
    x = lam / p[P_TSR]
    return p[P_CPAMP] * cq_nominal(x) * x


@njit(cache=True, inline="always")
def aero_torque(omega: float, u: float, p: np.ndarray) -> float:
    """T_w = rho r^2 l_b U^2 C_q'(lambda) [N m]; C_q'(l) = (a/s) C_q(l/s); U floored in lambda."""
    uf = max(u, p[P_UFLOOR])
    x = omega * p[P_R] / (uf * p[P_TSR])
    return p[P_RHO] * p[P_R] * p[P_R] * p[P_LB] * u * u * (p[P_CPAMP] / p[P_TSR]) * cq_nominal(x)


@njit(cache=True, inline="always")
def load_voltage(omega: float, i: float, p: np.ndarray) -> float:
    """V_L = sqrt(E_SDC^2 + (p omega L_dc I)^2) - (R_dc + R_D) I [V]."""
    e = p[P_E_K] * omega
    x = p[P_X_K] * omega * i
    return math.sqrt(e * e + x * x) - (p[P_RDC] + p[P_RD_K] * omega) * i


@njit(cache=True, inline="always")
def short_circuit_current(omega: float, p: np.ndarray) -> float:
    """I_sc with V_L(omega, I_sc) = 0 [A]; +inf where R_dc + R_D <= p omega L_dc (no limit)."""
    r = p[P_RDC] + p[P_RD_K] * omega
    x = p[P_X_K] * omega
    d = r * r - x * x
    if d <= 0.0:
        return np.inf
    return p[P_E_K] * omega / math.sqrt(d)


@njit(cache=True, inline="always")
def _clamp_sc(i: float, omega: float, p: np.ndarray) -> float:
    """min(i, I_sc(omega)) [A] without a square root unless the short-circuit limit binds
    (no square root or division on the critical path of the RK stages)."""
    r = p[P_RDC] + p[P_RD_K] * omega
    x = p[P_X_K] * omega
    d = r * r - x * x
    e = p[P_E_K] * omega
    if d > 0.0 and i * i * d > e * e:
        return e / math.sqrt(d)
    return i


@njit(cache=True, inline="always")
def realised_current(omega: float, i_state: float, p: np.ndarray) -> float:
    """The current a resistor R_L >= 0 can draw: the loop's current, at most I_sc [A]."""
    return _clamp_sc(max(i_state, 0.0), omega, p)


@njit(cache=True, inline="always")
def _stage(omega: float, i: float, u: float, lam_k: float, p: np.ndarray, kw: float,
           inv_j: float):
    """Rotor rate and powers at one point: (domega/dt, P_aero, P_elec, P_fric, P_cu, V_L), SI.

    i is the realised current; lam_k = r_r / (max(U, floor) tsr_scale), so lambda / s =
    omega lam_k; kw = rho r^2 l_b a / s, so T_w = kw U^2 C_q(lambda / s).
    """
    t_w = kw * u * u * cq_nominal(omega * lam_k)
    t_f = p[P_B] * omega
    t_g = p[P_KT] * i
    v = load_voltage(omega, i, p)
    p_elec = v * i
    domega = (t_w - t_f - t_g) * inv_j
    if omega <= 0.0 and domega < 0.0:
        domega = 0.0
    return domega, t_w * omega, p_elec, t_f * omega, t_g * omega - p_elec, v


@njit(cache=True)
def advance(state: np.ndarray, acc: np.ndarray, i_ref: float, wind: np.ndarray, k0: int,
            n: int, dt: float, p: np.ndarray) -> None:
    """Advance the plant n steps of dt [s] from wind index k0 with I_L_ref [A] held.

    Scheme (per step): the current loop is linear, so I_L relaxes exactly,
    I(t) = I_target + (I_0 - I_target) exp(-t / tau_i), towards the target clamped at the step's
    start (min(I_ref, I_max, I_sc(omega))); the rotor takes an explicit midpoint step using the
    current and the wind at mid-step; every energy is integrated with Simpson's rule over the
    start, mid and end points. Two torque evaluations a step, against RK4's four, with energies
    within 1e-7 (relative) of RK4 at a quarter of the step (docs/performance.md).

    wind[k] is U_w [m/s] at t = k dt (needs k0 + n + 1 samples). Protection runs every step, on
    the state at the start of the step: omega > trip forces I_L_ref = I_max until omega < reset;
    V_L > trip raises a fault bit. Energies and maxima accumulate into ``acc`` (``A_*`` layout);
    the maxima see every step's start state and the final state.
    """
    omega = state[S_OMEGA]
    il = state[S_IL]
    prot = state[S_PROT]
    faults = int(state[S_FAULTS])
    w_trip, w_reset, v_trip, i_max = p[P_WTRIP], p[P_WRESET], p[P_VTRIP], p[P_IMAX]
    kw = p[P_RHO] * p[P_R] * p[P_R] * p[P_LB] * p[P_CPAMP] / p[P_TSR]
    lk = p[P_R] / p[P_TSR]
    uf = p[P_UFLOOR]
    inv_j = 1.0 / p[P_J]
    decay = math.exp(-dt / p[P_TAU])
    decay_mid = math.exp(-0.5 * dt / p[P_TAU])
    h2 = 0.5 * dt
    e_star = e_aero = e_elec = e_fric = e_cu = 0.0
    max_i, max_v, max_w = acc[A_MAXI], acc[A_MAXV], acc[A_MAXW]
    u0 = wind[k0]
    i0 = realised_current(omega, il, p)
    w0, a0, e0, f0, c0, v0 = _stage(omega, i0, u0, lk / max(u0, uf), p, kw, inv_j)
    for k in range(k0, k0 + n):
        if omega > w_trip:
            prot = 1.0
            faults |= F_OVERSPEED
        elif omega < w_reset:
            prot = 0.0
        if v0 > v_trip:
            faults |= F_OVERVOLTAGE
        max_i = max(max_i, i0)
        max_v = max(max_v, v0)
        max_w = max(max_w, omega)
        ir = i_max if prot > 0.0 else i_ref
        target = _clamp_sc(min(max(ir, 0.0), i_max), omega, p)
        u1 = wind[k + 1]
        um = 0.5 * (u0 + u1)
        il_mid = target + (il - target) * decay_mid
        il = target + (il - target) * decay
        omega_mid = omega + h2 * w0
        i_mid = realised_current(omega_mid, il_mid, p)
        wm, am, em, fm, cm, _ = _stage(omega_mid, i_mid, um, lk / max(um, uf), p, kw, inv_j)
        omega = max(omega + dt * wm, 0.0)
        i0 = realised_current(omega, il, p)
        w1, a1, e1, f1, c1, v0 = _stage(omega, i0, u1, lk / max(u1, uf), p, kw, inv_j)
        e_aero += a0 + 4.0 * am + a1
        e_elec += e0 + 4.0 * em + e1
        e_fric += f0 + 4.0 * fm + f1
        e_cu += c0 + 4.0 * cm + c1
        e_star += u0 * u0 * u0 + 4.0 * um * um * um + u1 * u1 * u1
        w0, a0, e0, f0, c0, u0 = w1, a1, e1, f1, c1, u1
    if v0 > v_trip:
        faults |= F_OVERVOLTAGE
    h6 = dt / 6.0
    acc[A_MAXI] = max(max_i, i0)
    acc[A_MAXV] = max(max_v, v0)
    acc[A_MAXW] = max(max_w, omega)
    acc[A_EAERO] += h6 * e_aero
    acc[A_EELEC] += h6 * e_elec
    acc[A_EFRIC] += h6 * e_fric
    acc[A_ECU] += h6 * e_cu
    acc[A_ESTAR] += h6 * p[P_RHO] * p[P_CPSTAR] * p[P_R] * p[P_LB] * e_star
    state[S_OMEGA] = omega
    state[S_IL] = il
    state[S_PROT] = prot
    state[S_FAULTS] = faults


@njit(cache=True)
def measure(state: np.ndarray, u: float, noise_sd: np.ndarray, draw: np.ndarray,
            quant: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Sensor readings (U_w, omega_r, I_L, V_L) with noise sd*draw, quantised to the bus scaling."""
    omega = state[S_OMEGA]
    i = realised_current(omega, state[S_IL], p)
    true = (u, omega, i, load_voltage(omega, i, p))
    for j in range(4):
        out[j] = round((true[j] + noise_sd[j] * draw[j]) / quant[j]) * quant[j]
