"""Numba side of the plant faults (plant_emulator/faults.py): one table, applied per tick.

Both the plant object (the bus node's plant) and the offline rollout kernel call these, so a
faulted run gives the same numbers on the bus and offline. A table row is (code, index, k0, k1,
value); a fault is active on ticks k0 <= k < k1.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dbc.database import signal_range

from plant_emulator.kernels import S_IL, advance
from plant_emulator.params import P_IMAX

STUCK, OFFSET, GAIN, NOISE, DROP, OPEN, SHORT = 1, 2, 3, 4, 5, 6, 7


@njit(cache=True)
def apply_sensor_faults(table: np.ndarray, draws: np.ndarray, k: int, z: np.ndarray,
                        held: np.ndarray, last: np.ndarray, quant: np.ndarray, lo: np.ndarray,
                        hi: np.ndarray) -> None:
    """Change the published z of tick k in place; a faulted signal is quantised again and
    saturated at its bus range. ``held`` (one per fault) keeps a stuck value, ``last`` the
    previous tick's published z (a stuck sensor holds it; at tick 0 the first reading)."""
    for f in range(table.shape[0]):
        code = int(table[f, 0])
        j = int(table[f, 1])
        if code > NOISE or k < int(table[f, 2]) or k >= int(table[f, 3]):
            continue
        v = table[f, 4]
        if code == STUCK:
            if k == int(table[f, 2]):
                held[f] = last[j] if k > 0 else z[j]
            x = held[f]
        elif code == OFFSET:
            x = z[j] + v
        elif code == GAIN:
            x = z[j] * v
        else:
            x = z[j] + v * draws[f, k]
        x = round(x / quant[j]) * quant[j]
        z[j] = min(max(x, lo[j]), hi[j])
    for j in range(4):
        last[j] = z[j]


@njit(cache=True)
def load_fault(table: np.ndarray, k: int) -> int:
    """OPEN, SHORT or 0: the load fault active at tick k (the later row wins)."""
    mode = 0
    for f in range(table.shape[0]):
        code = int(table[f, 0])
        if code >= OPEN and int(table[f, 2]) <= k < int(table[f, 3]):
            mode = code
    return mode


@njit(cache=True)
def dropped(table: np.ndarray, k: int, message: int) -> bool:
    """Is frame ``message`` (0 PlantMeasA, 1 PlantMeasB) dropped at tick k?"""
    for f in range(table.shape[0]):
        if (int(table[f, 0]) == DROP and int(table[f, 1]) == message
                and int(table[f, 2]) <= k < int(table[f, 3])):
            return True
    return False


@njit(cache=True)
def faulted_advance(state: np.ndarray, acc: np.ndarray, i_ref: float, wind: np.ndarray, k0: int,
                    n: int, dt: float, p: np.ndarray, p_open: np.ndarray, mode: int) -> None:
    """kernels.advance under the load fault ``mode``: OPEN draws no current whatever is asked
    (I_L = 0 from the tick's start, I_max = 0 in ``p_open``, so protection cannot brake either);
    SHORT is R_L = 0 within the plant's clamps (I_L = I_max from the tick's start and asked
    for, still clamped at I_sc(omega)); 0 is the plain step."""
    if mode == OPEN:
        state[S_IL] = 0.0
        advance(state, acc, 0.0, wind, k0, n, dt, p_open)
    elif mode == SHORT:
        state[S_IL] = p[P_IMAX]
        advance(state, acc, p[P_IMAX], wind, k0, n, dt, p)
    else:
        advance(state, acc, i_ref, wind, k0, n, dt, p)


def open_params(p: np.ndarray) -> np.ndarray:
    """The packed parameters of an open load: I_max = 0."""
    q = p.copy()
    q[P_IMAX] = 0.0
    return q


def measurement_limits() -> np.ndarray:
    """(2, 4): the DBC ranges of U_w, Omega_r, I_L, V_L, where a published value saturates."""
    pairs = [("PlantMeasA", "U_w"), ("PlantMeasA", "Omega_r"), ("PlantMeasB", "I_L"),
             ("PlantMeasB", "V_L")]
    return np.array([signal_range(m, s) for m, s in pairs]).T
