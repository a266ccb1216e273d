"""The oracle: dynamic programming over rotor speed with the whole wind known in advance.

controllers-and-learning.md: the upper bound every efficiency table is divided by. The plant has
one slow state, the rotor speed omega_r; the DP maximises E_elec + ke_end (ke_end = 0.5 J
omega_end^2) over the I_L_ref held in each 10 ms control tick.

Model inside the DP (the plant's own kernels of :mod:`plant_emulator.kernels`, not a re-write):

- state: omega_r on a grid 0, d_omega, ..., omega_top (omega_top covers the runaway speed of the
  strongest wind, where C_p < 0 stops any further acceleration) times the overspeed-protection
  flag; the value function is linear in omega between nodes;
- decision: I_L_ref on a grid over [0, I_max], held for the tick;
- transition: J domega/dt = T_w - b omega - K_t I with the current treated as instantaneous,
  I = min(I_L_ref, I_sc(omega)) (the R_L >= 0 clamp), integrated with ``substeps`` Heun (RK2)
  steps per tick on the plant's 1 ms wind (linear between samples); the stage reward is the
  integral of V_L I over the tick by the same rule;
- protection, as the emulator does it: at the start of every sub-step omega > omega_trip forces
  I_L_ref = I_max until omega < omega_reset (so the flag is a second DP state; with the flag set
  there is nothing to decide);
- terminal value 0.5 J omega^2, either flag.

The backward pass gives V[k, omega] and the argmax I_L_ref at every node with the flag clear,
the time-indexed feedback table of :data:`controller.kernels.KIND_TABLE` (nodes 0 .. omega_trip;
above it the protection overrides the command). The closed-loop simulator follows that table at
the measured omega with the real plant (5 ms current lag, 1 ms plant step, the 1 mA command quantum),
so reported oracle figures are the real plant's. Measured (noise off): the closed loop gets the
DP's value within 3e-5 on the paper's 150 s winds and 5e-5 on 600 s Dryden/Kaimal winds, so the
table needs no lag correction.

Defaults, measured when written (tests/test_oracle.py holds the checks):

- grids 0.1 rad/s x 0.25 A (the spec's reference): halving both changes the DP's value by
  ~1e-4; even 0.4 rad/s x 1 A is within 5e-4.
- ONE Heun step per tick (two evaluations of the plant physics, at the tick's start and end):
  on step, sine and Dryden winds 1, 2 and 4 sub-steps agree to 1e-7. On gusty Kaimal winds,
  whose 1 ms samples move ~0.17 m/s rms off a straight line within a tick, more sub-steps raise
  the DP's own value by up to 0.1 % (10 sub-steps use every sample) but change the closed
  loop following the table by < 1e-6, for 2-10x the time; pass ``substeps`` to have them.
- time (one core): about 2.5 s per 150 s of wind and 10-16 s per 600 s (the latter measured on a
  loaded machine); the first call compiles for ~10 s (cached on disk afterwards).
- memory: the float32 table holds n_ticks x 401 values (96 MB for 600 s); the policy's float64
  copy 192 MB; beyond TABLE_BUDGET_BYTES (~620 s of wind) the policy keeps every 2nd (3rd, ...)
  omega node, which changed the closed loop by < 1e-5 where tried.

Speed: for each node all candidate currents advance together in loops numba vectorises (the
packed parameters go in as a tuple so that the compiler knows they do not alias the work arrays;
the first stage of each node's first sub-step is cached, and the I_sc clamp is skipped where
I_sc >= I_max for every candidate, both exact).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from controller.kernels import KIND_TABLE, TAB_T0
from controller.policies import Policy
from dbc.errors import SpecError
from plant_emulator.kernels import aero_torque, load_voltage, short_circuit_current
from plant_emulator.params import (
    CP_POLY,
    P_B,
    P_IMAX,
    P_J,
    P_KT,
    P_WRESET,
    P_WTRIP,
    PlantParams,
    check_memory,
)

DEFAULT_D_OMEGA = 0.1  # rad/s
DEFAULT_D_CURRENT = 0.25  # A
DEFAULT_SUBSTEPS = 1  # Heun steps per 10 ms control tick (see the module docstring)
TABLE_BUDGET_BYTES = 200e6  # largest float64 table a Policy gets; beyond it omega is coarsened
# Bounded work: the backward pass costs n_ticks x (speed nodes + decision nodes x currents) plant
# evaluations. The strongest wind of the model's range (40 m/s) with the knobs' largest tip-speed
# ratio scale (1.5) runs away to about 260 rad/s, 2600 nodes at the default 0.1 rad/s; beyond
# MAX_OMEGA_NODES (wind or plant outside the range, or a much finer grid) the oracle refuses.
MAX_OMEGA_NODES = 20_000
MAX_CURRENT_NODES = 1_000
MAX_SUBSTEPS = 100


# ---- kernels ------------------------------------------------------------------------------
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
def _solve_kernel(p, wind, spc, n_ticks, dt_ctrl, n_sub, d_omega, n_omega, j_trip, j_reset,
                  currents, w_safe, table, value, v_first):
    """Backward pass. table[k, j] = argmax I_L_ref at node j <= j_trip; value[k] (if it has rows)
    = V[k] with the flag clear; v_first = V[0] (row 0 flag clear, row 1 flag set)."""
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
    half_j = 0.5 * p[P_J]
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


# ---- Python API ---------------------------------------------------------------------------
def runaway_tsr(plant: PlantParams) -> float:
    """The tip-speed ratio beyond lambda* where C_p' (hence T_w) turns negative."""
    roots = np.roots(np.array(CP_POLY))  # C_q = C_p / lambda, a 5th-order polynomial
    real = sorted(x.real for x in roots if abs(x.imag) < 1e-9 and x.real > 1.0)
    return real[0] * plant.tsr_scale


def _clamp_free_speed(p: np.ndarray, i_max: float) -> float:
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


@dataclass
class OracleSolution:
    """The DP's result for one wind.

    value_J: the DP's own prediction of E_elec + ke_end from omega_r(0) (flag clear).
    omega_grid [rad/s], current_grid [A]: the DP grids; value0[j] = V[0, omega_j] [J] (flag
    clear); value[k, j] = V[k, omega_j] (float32, n_ticks + 1 rows) when asked for.
    table[k, j]: argmax I_L_ref [A] at tick k and node omega_grid[j], j <= the trip node
    (float32; the policy kernel clamps at the last node, beyond which protection overrides).
    """

    value_J: float
    omega_grid: np.ndarray
    current_grid: np.ndarray
    table: np.ndarray
    value0: np.ndarray
    value: np.ndarray | None
    dt_control_s: float
    substeps: int
    i_max_a: float
    solve_s: float

    @property
    def d_omega(self) -> float:
        return float(self.omega_grid[1] - self.omega_grid[0])

    @property
    def n_ticks(self) -> int:
        return self.table.shape[0]

    def table_stride(self, budget_bytes: float = TABLE_BUDGET_BYTES) -> int:
        """Every how many omega nodes :meth:`policy` keeps so that its float64 table fits."""
        n_ticks, n_om = self.table.shape
        stride = 1
        while n_ticks * (-(-(n_om - 1) // stride) + 1) * 8 > budget_bytes and stride < n_om - 1:
            stride += 1
        return stride

    def policy(self, stride: int | None = None) -> Policy:
        """The KIND_TABLE policy (float64 prm) the closed-loop simulator follows.

        stride: keep every stride-th omega node (default: 1 unless the float64 table would
        exceed TABLE_BUDGET_BYTES, i.e. beyond about 620 s of wind at the default grid).
        """
        stride = self.table_stride() if stride is None else int(stride)
        n_ticks, n_om = self.table.shape
        # uniform columns 0, stride, ... up to the first at or beyond the trip node, which
        # holds the trip node's values (beyond the trip speed the protection overrides anyway)
        cols = np.minimum(np.arange(0, n_om - 1 + stride, stride), n_om - 1)
        d_om = self.d_omega * stride
        prm = np.empty(TAB_T0 + n_ticks * len(cols))
        prm[:TAB_T0] = (self.i_max_a, n_ticks, 0.0, d_om, len(cols))
        body = prm[TAB_T0:].reshape(n_ticks, len(cols))
        body[:] = self.table if stride == 1 else self.table[:, cols]
        return Policy("oracle", KIND_TABLE, prm)


def solve_oracle(wind: np.ndarray, plant: PlantParams | None = None,
                 d_omega: float = DEFAULT_D_OMEGA, d_current: float = DEFAULT_D_CURRENT,
                 substeps: int = DEFAULT_SUBSTEPS, keep_value: bool = False) -> OracleSolution:
    """Solve the DP for one wind.

    Args:
        wind: U_w [m/s] at the plant step for the whole run, n_ticks * steps_per_control + 1
            samples (what :class:`learner.simulator.Scenario` holds as ``u``).
        plant: plant parameters (knobs folded in); nominal when None.
        d_omega: rotor-speed grid step [rad/s].
        d_current: I_L_ref grid step [A] (shrunk to fit a whole number of steps into I_max).
        substeps: Heun sub-steps per control tick.
        keep_value: also return V[k, omega] for every tick (float32, n_ticks + 1 rows).
    """
    plant = plant or PlantParams()
    wind = np.ascontiguousarray(wind, dtype=np.float64)
    spc = plant.steps_per_control
    if wind.ndim != 1 or len(wind) < spc + 1 or (len(wind) - 1) % spc:
        raise SpecError(f"oracle: the wind must be sampled at the plant step, n * {spc} + 1 "
                        f"samples; got {wind.shape}")
    if not np.all(np.isfinite(wind)):
        raise SpecError("oracle: the wind has non-finite samples")
    if not (d_omega > 0 and d_current > 0 and 1 <= int(substeps) <= MAX_SUBSTEPS):
        raise SpecError(f"oracle: grid steps must be > 0 and substeps within 1 .. {MAX_SUBSTEPS}")
    d_omega, d_current = float(d_omega), float(d_current)
    n_ticks = (len(wind) - 1) // spc
    p = plant.pack()
    i_max = plant.i_max_a
    if not i_max / d_current < MAX_CURRENT_NODES:  # also an inf quotient
        raise SpecError(f"oracle: {i_max / d_current:.3g} current nodes of {d_current:g} A "
                        f"(at most {MAX_CURRENT_NODES})")
    currents = np.linspace(0.0, i_max, math.ceil(i_max / d_current - 1e-9) + 1)
    w_trip, w_reset = plant.omega_trip_rad_s, plant.omega_reset_rad_s
    w_top = float(max(w_trip + 2.0, runaway_tsr(plant) * float(wind.max()) / plant.r_r_m + 1.0,
                      plant.omega0_rad_s + 1.0))
    if not w_top / d_omega < MAX_OMEGA_NODES:  # also an inf quotient
        raise SpecError(f"oracle: the wind's peak {float(wind.max()):g} m/s lets the rotor run "
                        f"away to {w_top:.4g} rad/s, {w_top / d_omega:.3g} speed nodes of "
                        f"{d_omega:g} rad/s (at most {MAX_OMEGA_NODES}; wind or plant outside "
                        "the model's range?)")
    n_omega = int(math.ceil(w_top / d_omega)) + 1
    j_trip = min(int(math.floor(w_trip / d_omega + 1e-9)), n_omega - 2)
    j_reset = int(math.ceil(w_reset / d_omega - 1e-9))
    table_mb = (n_ticks * (j_trip + 1) + (n_ticks + 1 if keep_value else 0) * n_omega) * 4 / 1e6
    policy_mb = min(TABLE_BUDGET_BYTES, n_ticks * (j_trip + 2) * 8.0) / 1e6
    check_memory(table_mb + policy_mb, f"oracle for {n_ticks} ticks",
                 "its float32 tables and the policy's float64 copy")
    table = np.empty((n_ticks, j_trip + 1), dtype=np.float32)
    value = np.empty((n_ticks + 1 if keep_value else 0, n_omega), dtype=np.float32)
    v_first = np.empty((2, n_omega))
    w_safe = _clamp_free_speed(p, i_max)
    t0 = time.perf_counter()
    _solve_kernel(tuple(float(x) for x in p), wind, spc, n_ticks, plant.dt_control_s,
                  int(substeps), float(d_omega), n_omega, j_trip, j_reset, currents, w_safe,
                  table, value, v_first)
    solve_s = time.perf_counter() - t0
    grid = np.arange(n_omega) * d_omega
    w0 = plant.omega0_rad_s
    v_start = float(np.interp(w0, grid, v_first[1] if w0 > w_trip else v_first[0]))
    if not math.isfinite(v_start):
        raise SpecError(f"oracle: numerical failure, the DP's value is {v_start} (wind or plant "
                        "outside the model's range?)")
    return OracleSolution(v_start, grid, currents, table, v_first[0].copy(),
                          value if keep_value else None, plant.dt_control_s, int(substeps), i_max,
                          solve_s)


def oracle_policy(wind: np.ndarray, plant: PlantParams | None = None) -> Policy:
    """The oracle's feedback table for one run (default grids); see :func:`solve_oracle`."""
    return solve_oracle(wind, plant).policy()


__all__ = ["OracleSolution", "solve_oracle", "oracle_policy", "runaway_tsr",
           "DEFAULT_D_OMEGA", "DEFAULT_D_CURRENT", "DEFAULT_SUBSTEPS"]
