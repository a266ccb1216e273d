"""The tick counters of the bus: PlantStatus.Tick is the full control tick (10 ms periods since
the run's start); PlantMeasA/B carry only its low 16 bits (MeasA_Tick16, MeasB_Tick16), which
wrap every 655.36 s of simulated time. This module is the one place that wraps and unwraps them.
"""

from __future__ import annotations

import numpy as np

TICK16_WRAP = 1 << 16


def low16(tick: int) -> int:
    """The 16-bit tick a measurement frame carries for full tick ``tick``."""
    return tick & (TICK16_WRAP - 1)


def at_or_before(reference: np.ndarray, tick16: np.ndarray) -> np.ndarray:
    """The latest full tick <= ``reference`` whose low 16 bits are ``tick16`` (elementwise)."""
    return reference - np.mod(reference - tick16, TICK16_WRAP)


def at_or_after(reference: np.ndarray, tick16: np.ndarray) -> np.ndarray:
    """The earliest full tick >= ``reference`` whose low 16 bits are ``tick16`` (elementwise)."""
    return reference + np.mod(tick16 - reference, TICK16_WRAP)


def unwrap_sequence(tick16: list[int] | np.ndarray) -> np.ndarray:
    """Full ticks of a sequence of 16-bit ticks in sending order, the first taken as it is: each
    tick is the earliest one at or after its predecessor (no gap may span 655 s)."""
    t16 = np.asarray(tick16, dtype=np.int64)
    steps = np.mod(np.diff(t16), TICK16_WRAP)
    return np.concatenate((t16[:1], t16[0] + np.cumsum(steps)))
