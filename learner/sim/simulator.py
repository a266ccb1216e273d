"""The offline simulator: plant + estimator + policy in one compiled loop.

:class:`Scenario` prepares one run's inputs (wind at the plant step, seeded sensor draws,
estimator gains) once; :meth:`Scenario.run` rolls a policy through it. The loop is the same
sequence the CAN bench executes per tick: measure -> estimate -> policy -> quantise the command
-> advance the plant one control period, with the same kernels, so lockstep runs on the bus give
the same energies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from controller.estimator import StateEstimator, estimator_step
from controller.kernels import policy_step
from controller.policies import Policy
from controller.specs import ControllerSpec, parse_controller
from dbc.errors import SpecError
from plant_emulator.fault_kernels import (
    apply_sensor_faults,
    faulted_advance,
    load_fault,
    measurement_limits,
    open_params,
)
from plant_emulator.kernels import (
    A_EELEC,
    A_SIZE,
    S_IL,
    S_OMEGA,
    S_PROT,
    S_SIZE,
    advance,
    aero_torque,
    load_voltage,
    measure,
    realised_current,
)
from plant_emulator.faults import (
    fault_draws,
    fault_report,
    fault_table,
    parse_faults,
)
from plant_emulator.noise import NoiseStream
from plant_emulator.params import (
    P_CPSTAR,
    P_LB,
    P_R,
    P_RHO,
    PlantParams,
    check_duration,
    check_seed,
)
from plant_emulator.plant import NumericalFailure, metrics_from
from plant_emulator.winds.wind import Wind, parse_wind
from plant_emulator.winds.wind_checks import check_wind_samples

# trace columns (one row per control tick, values at the start of the period)
TRACE_COLUMNS = ("t_s", "u_w_m_s", "omega_rad_s", "i_l_a", "v_l_v", "i_ref_a", "p_aero_w",
                 "p_elec_w", "z_u_w_m_s", "z_omega_rad_s", "est_du_w", "est_domega", "faults")
T_T, T_U, T_W, T_I, T_V, T_IREF, T_PA, T_PE, T_ZU, T_ZW, T_DU, T_DW, T_F, T_SIZE = range(14)


@njit(cache=True)
def rollout_kernel(p, wind, spc, dt, n_ticks, noise_sd, draws, quant, i_quant, kind, prm, st,
                   ex, ef, gains, n_gain, state, acc, trace, faults) -> float:
    """Run n_ticks control periods; trace has n_ticks rows, or 0 rows for no trace.

    ``faults``: (table, draws, p_open, lo, hi, rec) of the plant faults, as the plant object
    applies them (plant_emulator/fault_kernels.py); a table of 0 rows runs none.

    Returns the sum over ticks of (P_star - P_aero)^2 dt_ctrl [W^2 s] at the tick starts, the
    paper's reward state s_t = P_star - P_aero, so a learner needs no trace for it.
    """
    z = np.empty(4)
    est = np.zeros(6)
    record = trace.shape[0] > 0
    dt_ctrl = spc * dt
    k_star = p[P_RHO] * p[P_CPSTAR] * p[P_R] * p[P_LB]
    deficit = 0.0
    table, fdraws, p_open, lo, hi, rec = faults
    nf = table.shape[0]
    held = np.zeros(nf)
    last = np.zeros(4)
    for k in range(n_ticks):
        u = wind[k * spc]
        p_aero = aero_torque(state[S_OMEGA], u, p) * state[S_OMEGA]
        d = k_star * u * u * u - p_aero
        deficit += d * d * dt_ctrl
        measure(state, u, noise_sd, draws[k], quant, p, z)
        if nf:
            apply_sensor_faults(table, fdraws, k, z, held, last, quant, lo, hi)
        estimator_step(ex, ef, gains, n_gain, k, z, est)
        i_ref = policy_step(kind, prm, st, k, z, est)
        i_ref = round(i_ref / i_quant) * i_quant
        if record:
            omega = state[S_OMEGA]
            i = realised_current(omega, state[S_IL], p)
            v = load_voltage(omega, i, p)
            trace[k, 0] = k * dt_ctrl
            trace[k, 1] = u
            trace[k, 2] = omega
            trace[k, 3] = i
            trace[k, 4] = v
            trace[k, 5] = i_ref
            trace[k, 6] = p_aero
            trace[k, 7] = v * i
            trace[k, 8] = z[0]
            trace[k, 9] = z[1]
            trace[k, 10] = est[1]
            trace[k, 11] = est[5]
            trace[k, 12] = state[3]
        if nf:
            e0 = acc[A_EELEC]
            faulted_advance(state, acc, i_ref, wind, k * spc, spc, dt, p, p_open,
                            load_fault(table, k))
            rec[k, 0] = state[S_OMEGA]
            rec[k, 1] = state[S_PROT]
            rec[k, 2] = acc[A_EELEC] - e0
        else:
            advance(state, acc, i_ref, wind, k * spc, spc, dt, p)
    return deficit


@dataclass
class RunResult:
    """Metrics (the --json keys of cli.md) and, when asked for, the per-tick trace."""

    metrics: dict
    trace: np.ndarray | None = None
    rec: np.ndarray | None = None  # faulted runs: per tick omega_r, protection, E_elec [J]

    def column(self, name: str) -> np.ndarray:
        assert self.trace is not None, "run with record=True"
        return self.trace[:, TRACE_COLUMNS.index(name)]


class Scenario:
    """One run's fixed inputs: wind, duration, plant, sensor noise seed.

    Args:
        wind: a wind spec string or a :class:`~plant_emulator.winds.wind.Wind`.
        duration_s: simulated time [s], > 0, a whole number of control periods, and small
            enough for this machine's memory (:func:`plant_emulator.params.check_duration`).
        plant: plant parameters (knobs folded in); noise already set as wanted.
        seed: sensor-noise seed, 0 .. 2**32 - 1 (:func:`plant_emulator.params.check_seed`).

    Every sample of the wind must lie within the model's range (plant_emulator.winds.wind). Each
    input is checked here, before the run, with a one-line SpecError.
    """

    def __init__(self, wind: str | Wind, duration_s: float, plant: PlantParams | None = None,
                 seed: int = 0):
        self.duration_s = check_duration(duration_s)
        self.seed = check_seed(seed)
        self.plant = plant or PlantParams()
        self.wind = parse_wind(wind) if isinstance(wind, str) else wind
        self.spc = self.plant.steps_per_control
        self.n_ticks = int(round(self.duration_s / self.plant.dt_control_s))
        if self.n_ticks < 1:
            raise SpecError(f"duration {duration_s} s is shorter than one control period")
        self.dt = self.plant.dt_plant_s
        self.u = np.ascontiguousarray(self.wind.sample(self.n_ticks * self.spc * self.dt, self.dt))
        source = getattr(self.wind, "spec", "of the scenario")
        check_wind_samples(f"wind {source!r}", self.u, self.dt)
        if len(self.u) != self.n_ticks * self.spc + 1:
            raise SpecError("wind sample length does not match the duration")
        self.p = self.plant.pack()
        self.noise_sd = self.plant.noise.as_array()
        self.draws = NoiseStream(self.seed).draws(self.n_ticks)
        self.quant = self.plant.quant.measurement_array()
        self.estimator = StateEstimator(self.plant)

    def bind(self, controller: str | ControllerSpec | Policy) -> Policy:
        if isinstance(controller, Policy):
            return controller
        spec = parse_controller(controller) if isinstance(controller, str) else controller
        return spec.bind(self.plant, self.u)

    def fault_inputs(self, faults=(), reference: bool = False) -> tuple:
        """rollout_kernel's ``faults`` tuple for the plant faults (PlantFault or specs, checked
        against the run; drop is a bus fault only: SpecError); ``reference``: no fault, but the
        per-tick record kept (one inactive row), the no-fault run of the fault report."""
        plan = parse_faults(faults, self.duration_s)
        for f in plan:
            if f.kind == "drop":
                raise SpecError(f"fault {f.spec!r}: drop acts on the bus only (bench run), not "
                                "offline")
        dt = self.plant.dt_control_s
        table = fault_table(plan, dt) if plan or not reference else np.zeros((1, 5))
        lim = measurement_limits()
        rec = np.zeros((self.n_ticks if len(table) else 0, 3))
        return (table, fault_draws(plan, self.n_ticks, self.seed), open_params(self.p),
                lim[0].copy(), lim[1].copy(), rec)

    def reference_energies(self, controller) -> np.ndarray:
        """Per-tick E_elec [J] of the run without faults (the fault report's no-fault power)."""
        return self.run(controller, faults=self.fault_inputs(reference=True)).rec[:, 2]

    def run(self, controller: str | ControllerSpec | Policy, record: bool = False,
            faults=()) -> RunResult:
        """Roll the controller through the scenario; deterministic for the same inputs.
        ``faults``: plant faults (PlantFault or specs, or a fault_inputs tuple); with any, the
        metrics gain ``plant_faults`` (plant_emulator.faults.fault_report).

        NumericalFailure (a one-line SpecError) if any figure of the run is not finite or its
        energy balance does not close (plant_emulator.plant.check_finite)."""
        inputs = faults if isinstance(faults, tuple) and len(faults) == 6 and isinstance(
            faults[0], np.ndarray) else self.fault_inputs(faults)
        policy = self.bind(controller)
        est = self.estimator
        state = np.zeros(S_SIZE)
        state[S_OMEGA] = self.plant.omega0_rad_s
        state[S_IL] = self.plant.i_l0_a
        acc = np.zeros(A_SIZE)
        trace = np.zeros((self.n_ticks if record else 0, T_SIZE))
        deficit = rollout_kernel(self.p, self.u, self.spc, self.dt, self.n_ticks, self.noise_sd, self.draws,
                       self.quant, self.plant.quant.i_ref_a, policy.kind, policy.prm,
                       policy.initial_state(), np.zeros((4, 3)), est.f, est.gains, est.n_gain,
                       state, acc, trace, inputs)
        metrics = metrics_from(acc, state, self.p, self.n_ticks * self.plant.dt_control_s,
                               omega0_rad_s=self.plant.omega0_rad_s)
        if not np.isfinite(deficit):
            raise NumericalFailure(f"numerical failure: power_deficit_sq_W2s is {deficit} (wind "
                                   "or plant outside the model's range?)")
        metrics["power_deficit_sq_W2s"] = deficit
        metrics["controller"] = policy.name
        plan = parse_faults(faults) if inputs is not faults else ()
        if plan:
            metrics["plant_faults"] = fault_report(
                plan, self.plant.dt_control_s, inputs[5][:, 0], inputs[5][:, 1], inputs[5][:, 2],
                self.reference_energies(policy))
        return RunResult(metrics, trace if record else None, inputs[5])
