"""The model's steady-state power curves at constant wind (docs/power-curve.md "The model's curves").

:func:`kw2_steady` is kw2's: the rotor speed omega_r [rad/s] where T_aero = b_fr omega + K_t I
for kw2's current law I = clip((K omega^2 - b omega) / K_t, 0, I_max, I_sc), the first stable
root above standstill (scipy.optimize.brentq), and its electrical power V_L I [W].
:func:`optimum_steady` is the best steady electrical power at each wind [W]: the maximum of
V_L I over every speed the load can hold (0 <= I <= min(I_max, I_sc); above the overspeed trip
only I = I_max, which the protection forces), the oracle's objective at constant wind.
:func:`ideal_power` is P* = rho C_p* r_r l_b U^3 (plant_emulator.params.p_star_w, mechanical).
Every function evaluates the plant's own kernels (plant_emulator.kernels) on a packed plant, so
a change of the physics moves these curves with it. Speeds U [m/s] must be finite and >= 0."""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.optimize import brentq, minimize_scalar

from controller.policies import kw2_policy
from dbc.errors import SpecError
from plant_emulator.kernels import aero_torque, load_voltage, short_circuit_current
from plant_emulator.params import P_B, P_IMAX, P_KT, P_R, P_TSR, P_WTRIP, PlantParams, p_star_w

GRID = 2000          # rotor-speed nodes of the scan for roots and the optimum's bracket
RUNAWAY_MARGIN = 1.5  # the scan reaches this factor beyond the nominal runaway speed


def _speeds(u: np.ndarray | float) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(u, dtype=float))
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise SpecError("steady curve: wind speeds must be finite and >= 0 m/s")
    return arr


def _omega_hi(p: np.ndarray, u: float) -> float:
    """Top of the scan [rad/s]: beyond the runaway speed 2.18 s U / r_r of any tsr_scale s."""
    return max(5.0, RUNAWAY_MARGIN * 2.2 * p[P_TSR] * max(u, 0.1) / p[P_R])


@njit(cache=True)
def _kw2_current(omega: float, prm: np.ndarray, p: np.ndarray) -> float:
    i = min(max((prm[1] * omega * omega - prm[2] * omega) / prm[3], 0.0), prm[0])
    return min(i, short_circuit_current(omega, p))


@njit(cache=True)
def _kw2_rate(omega: float, u: float, prm: np.ndarray, p: np.ndarray) -> float:
    """Net torque [N m] on the rotor at speed omega under kw2 in steady wind u."""
    return aero_torque(omega, u, p) - p[P_B] * omega - p[P_KT] * _kw2_current(omega, prm, p)


@njit(cache=True)
def _kw2_rates(grid: np.ndarray, u: float, prm: np.ndarray, p: np.ndarray) -> np.ndarray:
    out = np.empty(grid.size)
    for k in range(grid.size):
        out[k] = _kw2_rate(grid[k], u, prm, p)
    return out


def kw2_steady(u_m_s: np.ndarray | float, plant: PlantParams | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """(omega_r [rad/s], P_elec [W]) of kw2's steady state at each constant wind u_m_s."""
    plant = plant or PlantParams()
    p, prm = plant.pack(), kw2_policy(plant).prm
    speeds = _speeds(u_m_s)
    omegas, powers = np.zeros(speeds.size), np.zeros(speeds.size)
    for n, u in enumerate(speeds):
        if u <= 0.0:
            continue
        grid = np.linspace(0.0, _omega_hi(p, u), GRID)
        rate = _kw2_rates(grid, u, prm, p)
        down = np.flatnonzero((rate[:-1] > 0) & (rate[1:] <= 0))
        if not down.size:
            raise SpecError(f"steady curve: no steady kw2 speed found at {u:g} m/s")
        j = int(down[0])
        w = brentq(_kw2_rate, grid[j], grid[j + 1], args=(u, prm, p), xtol=1e-10)
        i = _kw2_current(w, prm, p)
        omegas[n], powers[n] = w, load_voltage(w, i, p) * i
    return omegas, powers


@njit(cache=True)
def _held_current(omega: float, u: float, p: np.ndarray) -> float:
    """The current that holds the rotor at omega in wind u: (T_aero - b omega) / K_t [A]."""
    return (aero_torque(omega, u, p) - p[P_B] * omega) / p[P_KT]


@njit(cache=True)
def _power_at(omega: float, u: float, p: np.ndarray) -> float:
    """Steady P_elec [W] at speed omega, -inf where no allowed current holds it there."""
    i = _held_current(omega, u, p)
    limit = min(p[P_IMAX], short_circuit_current(omega, p))
    if i < 0.0 or i > limit or omega > p[P_WTRIP]:
        return -np.inf
    return load_voltage(omega, i, p) * i


@njit(cache=True)
def _scan(grid: np.ndarray, u: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(_power_at, _held_current - I_max) at every node of grid."""
    power, excess = np.empty(grid.size), np.empty(grid.size)
    for k in range(grid.size):
        power[k] = _power_at(grid[k], u, p)
        excess[k] = _held_current(grid[k], u, p) - p[P_IMAX]
    return power, excess


def optimum_steady(u_m_s: np.ndarray | float, plant: PlantParams | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(omega_r [rad/s], P_elec [W]) of the best steady electrical power at each wind."""
    plant = plant or PlantParams()
    p = plant.pack()
    speeds = _speeds(u_m_s)
    omegas, powers = np.zeros(speeds.size), np.zeros(speeds.size)
    for n, u in enumerate(speeds):
        if u <= 0.0:
            continue
        grid = np.linspace(0.0, _omega_hi(p, u), GRID)
        values, rate = _scan(grid, u, p)
        best_w, best_p = 0.0, 0.0
        if np.isfinite(values).any():
            j = int(np.argmax(values))
            lo, hi = grid[max(j - 1, 0)], grid[min(j + 1, GRID - 1)]
            res = minimize_scalar(lambda w: -max(_power_at(w, u, p), -1e30), bounds=(lo, hi),
                                  method="bounded", options={"xatol": 1e-9})
            best_w, best_p = (res.x, -res.fun) if -res.fun >= values[j] else (grid[j], values[j])
        # at I_max, beyond the trip too (the protection's own current): the current-limit root
        down = np.flatnonzero((rate[:-1] > 0) & (rate[1:] <= 0))
        if down.size:
            j = int(down[-1])
            w = brentq(lambda x: _held_current(x, u, p) - p[P_IMAX], grid[j], grid[j + 1])
            i = min(p[P_IMAX], short_circuit_current(w, p))
            if load_voltage(w, i, p) * i > best_p:
                best_w, best_p = w, load_voltage(w, i, p) * i
        omegas[n], powers[n] = best_w, best_p
    return omegas, powers


def ideal_power(u_m_s: np.ndarray | float, plant: PlantParams | None = None) -> np.ndarray:
    """P* [W]: the ideal mechanical power at C_p* of the nominal model."""
    return np.asarray(p_star_w(_speeds(u_m_s), plant), dtype=float)
