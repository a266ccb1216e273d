"""The rotor alone, driven by a given load current: the simulation a plant identification fits.

:func:`rotor_segments` (numba) integrates the rotor equation of docs/plant-model.md ("Rotor and
aerodynamics"), J_r domega/dt = T_w(omega, U; cp_amp, tsr_scale) - b_fr omega - K_t I, exactly
as the plant's kernels do (midpoint step at the plant step dt [s], clamp at omega_r = 0), but
with the load current I [A] an input held over each control tick and no current loop,
protection, energy bookkeeping or sensor. It runs many segments (multiple shooting), each from
its own start speed [rad/s], and writes omega_r [rad/s] at every tick start with its exact
discrete sensitivities to J_r, b_fr, cp_amp, tsr_scale and the start speed into preallocated
arrays; it raises nothing. The kernel's derivation and speed: docs/plant-model.md "Decisions"."""

from __future__ import annotations

import numpy as np
from numba import njit

from plant_emulator.kernels import cq_nominal
from plant_emulator.params import P_B, P_CPAMP, P_J, P_KT, P_LB, P_R, P_RHO, P_TSR, P_UFLOOR

# sensitivity columns of rotor_segments' ``sens``
D_J, D_B, D_CPAMP, D_TSR, D_OMEGA0, D_SIZE = range(6)
CQ_STEP = 1e-7  # relative step of the forward difference dC_q/dlambda


@njit(cache=True, inline="always")
def _rate(omega, i, u, lam_k, kw, b, kt, inv_j, a, s, s_j, s_b, s_a, s_s, s_0):
    """domega/dt [rad/s^2] at (omega, I = i, U = u), lam_k = r / (max(U, floor) s), and its
    derivatives along the state sensitivities (d omega / d J, b, a, s, omega_start): the
    tangent (f, df_J, df_b, df_a, df_s, df_0). The plant's clamp: no deceleration at omega <= 0."""
    x = omega * lam_k
    k2 = kw * u * u
    c = cq_nominal(x)
    t_w = k2 * c
    h = CQ_STEP * max(x, 1.0)
    t_om = k2 * (cq_nominal(x + h) - c) / h * lam_k
    f = (t_w - b * omega - kt * i) * inv_j
    if omega <= 0.0 and f < 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    f_om = (t_om - b) * inv_j
    return (f, f_om * s_j - f * inv_j, f_om * s_b - omega * inv_j, f_om * s_a + t_w / a * inv_j,
            f_om * s_s - (t_w + omega * t_om) / s * inv_j, f_om * s_0)


@njit(cache=True)
def rotor_segments(p: np.ndarray, wind: np.ndarray, spc: int, dt: float, current: np.ndarray,
                   seg_tick: np.ndarray, seg_len: np.ndarray, seg_wind: np.ndarray,
                   omega_start: np.ndarray, out: np.ndarray, sens: np.ndarray) -> None:
    """Simulate segments of the rotor speed at control-tick starts, with sensitivities.

    Segment g covers ticks seg_tick[g] .. seg_tick[g] + seg_len[g] - 1 of the tick arrays
    ``current`` [A] (the load current of each tick, held over its spc plant steps of dt [s]) and
    ``out``; its wind starts at index seg_wind[g] of ``wind`` [m/s] (one sample per plant step,
    (seg_len - 1) spc + 1 of them used). out[k] is omega_r [rad/s] at the start of tick k, from
    out[seg_tick[g]] = omega_start[g]; sens[k, :] (at least D_SIZE columns) its derivatives with
    respect to J_r [kg m^2] (p[P_J]), b_fr [N m s/rad] (p[P_B]), cp_amp, tsr_scale and
    omega_start[g] (the D_* columns). ``p`` is the packed plant (:meth:`PlantParams.pack`,
    knobs folded in).
    """
    inv_j = 1.0 / p[P_J]
    a = p[P_CPAMP]
    s = p[P_TSR]
    kw = p[P_RHO] * p[P_R] * p[P_R] * p[P_LB] * a / s
    lk = p[P_R] / s
    uf = p[P_UFLOOR]
    b = p[P_B]
    kt = p[P_KT]
    h2 = 0.5 * dt
    for g in range(seg_tick.size):
        k0 = seg_tick[g]
        w0 = seg_wind[g]
        omega = omega_start[g]
        s_j = s_b = s_a = s_s = 0.0
        s_0 = 1.0
        for j in range(seg_len[g]):
            k = k0 + j
            out[k] = omega
            sens[k, D_J] = s_j
            sens[k, D_B] = s_b
            sens[k, D_CPAMP] = s_a
            sens[k, D_TSR] = s_s
            sens[k, D_OMEGA0] = s_0
            if j == seg_len[g] - 1:
                break
            i = current[k]
            base = w0 + j * spc
            for m in range(spc):
                u0 = wind[base + m]
                u1 = wind[base + m + 1]
                um = 0.5 * (u0 + u1)
                f, d_j, d_b, d_a, d_s, d_0 = _rate(omega, i, u0, lk / max(u0, uf), kw, b, kt,
                                                   inv_j, a, s, s_j, s_b, s_a, s_s, s_0)
                fm, m_j, m_b, m_a, m_s, m_0 = _rate(
                    omega + h2 * f, i, um, lk / max(um, uf), kw, b, kt, inv_j, a, s,
                    s_j + h2 * d_j, s_b + h2 * d_b, s_a + h2 * d_a, s_s + h2 * d_s, s_0 + h2 * d_0)
                omega = omega + dt * fm
                if omega < 0.0:
                    omega = 0.0
                    s_j = s_b = s_a = s_s = s_0 = 0.0
                else:
                    s_j += dt * m_j
                    s_b += dt * m_b
                    s_a += dt * m_a
                    s_s += dt * m_s
                    s_0 += dt * m_0
