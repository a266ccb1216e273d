"""Seeded sensor-noise draws, identical offline and on the bus.

Draws come in fixed blocks, block b from ``numpy.random.default_rng([seed, b])``, so the CAN
emulator (which draws one tick at a time) and the offline simulator (which draws a whole run)
see the same standard-normal numbers for the same tick.
"""

from __future__ import annotations

import numpy as np

BLOCK_TICKS = 1000
N_SENSORS = 4


class NoiseStream:
    """Standard-normal draws (tick, sensor) for sensors U_w, omega_r, I_L, V_L."""

    def __init__(self, seed: int):
        self.seed = int(seed)
        self._block_index = -1
        self._block = np.empty((BLOCK_TICKS, N_SENSORS))

    def _load(self, b: int) -> np.ndarray:
        if b != self._block_index:
            rng = np.random.default_rng([self.seed, b])
            self._block = rng.standard_normal((BLOCK_TICKS, N_SENSORS))
            self._block_index = b
        return self._block

    def tick(self, k: int) -> np.ndarray:
        """The four draws of control tick k (a view into the cached block)."""
        return self._load(k // BLOCK_TICKS)[k % BLOCK_TICKS]

    def draws(self, n_ticks: int) -> np.ndarray:
        """Draws for ticks 0..n_ticks-1, shape (n_ticks, 4)."""
        n_blocks = -(-n_ticks // BLOCK_TICKS)
        blocks = [np.random.default_rng([self.seed, b]).standard_normal((BLOCK_TICKS, N_SENSORS))
                  for b in range(n_blocks)]
        return np.concatenate(blocks)[:n_ticks] if blocks else np.empty((0, N_SENSORS))
