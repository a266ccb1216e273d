"""The oracle: dynamic programming over rotor speed with the whole wind known in advance.

The upper bound every efficiency table is divided by (docs/learning.md "The evaluation
protocol"). :func:`solve_oracle` runs :func:`controller.planning.dp.backward_pass` (the MPC's kernel) on
the plant's own kernels over the 1 ms wind [m/s], maximising E_elec + 0.5 J omega_end^2 [J] over
the I_L_ref [A] held in each 10 ms tick, on grids of rad/s x A; :meth:`OracleSolution.policy`
is the time-indexed feedback table (:data:`controller.kernels.KIND_TABLE`), thinned beyond
TABLE_BUDGET_BYTES. Bad input (wind not at the plant step or non-finite, bad grids, a peak wind
beyond the grid, a numerical failure) raises SpecError. The DP's model, its measured defaults
and speed: docs/learning.md "Decisions", "The oracle"."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from controller.kernels import KIND_TABLE, TAB_T0
from controller.planning.dp import backward_pass, clamp_free_speed, runaway_tsr
from controller.policies import Policy
from dbc.errors import SpecError
from plant_emulator.params import PlantParams, check_memory

DEFAULT_D_OMEGA = 0.1  # rad/s
DEFAULT_D_CURRENT = 0.25  # A
DEFAULT_SUBSTEPS = 1  # Heun steps per 10 ms control tick (docs/learning.md "The oracle")
TABLE_BUDGET_BYTES = 200e6  # largest float64 table a Policy gets; beyond it omega is coarsened
# Bounded work: the backward pass costs n_ticks x (speed nodes + decision nodes x currents) plant
# evaluations. The strongest wind of the model's range (40 m/s) with the knobs' largest tip-speed
# ratio scale (1.5) runs away to about 260 rad/s, 2600 nodes at the default 0.1 rad/s; beyond
# MAX_OMEGA_NODES (wind or plant outside the range, or a much finer grid) the oracle refuses.
MAX_OMEGA_NODES = 20_000
MAX_CURRENT_NODES = 1_000
MAX_SUBSTEPS = 100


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
            samples (what :class:`learner.sim.simulator.Scenario` holds as ``u``).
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
    w_safe = clamp_free_speed(p, i_max)
    t0 = time.perf_counter()
    backward_pass(tuple(float(x) for x in p), wind, spc, n_ticks, plant.dt_control_s,
                  int(substeps), float(d_omega), n_omega, j_trip, j_reset, currents, w_safe, 1.0,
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
