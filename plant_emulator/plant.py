"""The plant as a plain stepping object (gymnasium-like): reset, then step one control period.

The offline rollout kernel and the CAN emulator node both advance the plant with the same
kernels (:func:`plant_emulator.kernels.advance` and :func:`~plant_emulator.kernels.measure`).
"""

from __future__ import annotations

import math

import numpy as np

from dbc.database import FAULT_BITS
from dbc.errors import SpecError
from plant_emulator.kernels import (
    A_EAERO,
    A_ECU,
    A_EELEC,
    A_EFRIC,
    A_ESTAR,
    A_MAXI,
    A_MAXV,
    A_MAXW,
    A_SIZE,
    S_FAULTS,
    S_IL,
    S_OMEGA,
    S_PROT,
    S_SIZE,
    advance,
    measure,
)
from plant_emulator.fault_kernels import (
    apply_sensor_faults,
    faulted_advance,
    load_fault,
    measurement_limits,
    open_params,
)
from plant_emulator.faults import fault_draws, fault_table, parse_faults
from plant_emulator.noise import NoiseStream
from plant_emulator.params import P_J, PlantParams, check_seed
from plant_emulator.winds.wind_checks import check_wind_samples

FAULT_NAMES = {bit: name for name, bit in FAULT_BITS.items()}  # the DBC's Faults VAL_ table


def fault_names(bits: int) -> list[str]:
    return [name for bit, name in FAULT_NAMES.items() if bits & bit]


class NumericalFailure(SpecError):
    """A run whose figures are not finite numbers: an error, never a result (one line)."""


# The energy balance every run obeys (docs/plant-model.md "Valid ranges"):
#   E_aero = E_elec + E_friction + E_copper + (ke_end - ke_0)
# exactly in the continuous model; the kernel's midpoint rotor step and Simpson energies keep it
# within ~3e-4 of the run's energy scale (energy_balance) on every wind of the valid ranges,
# including winds that fall to near calm at once (the C_p extension beyond the fit keeps the
# rotor's torque bounded there). A run that misses it by more than BALANCE_TOLERANCE has failed
# numerically even where every figure is finite: a plant set outside the model's range in code
# (a step far too long for the rotor's inertia, say).
BALANCE_TOLERANCE = 0.01
E_STAR_MIN_J = 1e-3  # a run whose wind carries less ideal energy has no efficiency (reported 0)


def energy_balance(metrics: dict, ke0_J: float) -> tuple[float, float]:
    """(residual, scale) [J] of the balance above: residual = E_aero - E_elec - E_friction -
    E_copper - (ke_end - ke0_J), scale = E_star + |E_aero| + ke0_J + ke_end + 1 J (the floor
    covers the few mJ a rotor starting at omega0 in a near-calm wind loses to the explicit step)."""
    residual = (metrics["energy_aero_J"] - metrics["energy_elec_J"] - metrics["energy_friction_J"]
                - metrics["energy_copper_J"] - (metrics["ke_end_J"] - ke0_J))
    scale = (metrics["energy_star_J"] + abs(metrics["energy_aero_J"]) + ke0_J
             + metrics["ke_end_J"] + 1.0)
    return float(residual), float(scale)


def check_finite(metrics: dict, ke0_J: float | None = None) -> dict:
    """``metrics`` if every float in it is finite and (with ``ke0_J``, the rotor's kinetic
    energy at the start [J]) the energy balance closes within BALANCE_TOLERANCE, else
    NumericalFailure naming the first figure that is not (once per run, never per step)."""
    for key, value in metrics.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise NumericalFailure(f"numerical failure: {key} is {value} (wind or plant outside "
                                   "the model's range?)")
    if ke0_J is not None:
        residual, scale = energy_balance(metrics, ke0_J)
        if not abs(residual) <= BALANCE_TOLERANCE * scale:
            raise NumericalFailure(
                f"numerical failure: the energy balance misses by {residual:.4g} J "
                f"({abs(residual) / scale:.1%} of the run's {scale:.4g} J; wind or plant outside the "
                "model's range?)")
    return metrics


def metrics_from(acc: np.ndarray, state: np.ndarray, p_packed: np.ndarray, duration_s: float,
                 extra_faults: int = 0, omega0_rad_s: float | None = None) -> dict:
    """The energy figures of plant-model.md from the accumulators and the final state;
    NumericalFailure if any of them is not finite or, given the rotor speed the run started
    from (``omega0_rad_s``), if the energy balance does not close."""
    e_star, e_aero, e_elec = acc[A_ESTAR], acc[A_EAERO], acc[A_EELEC]
    omega = state[S_OMEGA]
    with np.errstate(all="ignore"):  # a failed run's inf and nan are reported below, not warned
        metrics = {
            "duration_s": duration_s,
            "energy_star_J": e_star,
            "energy_aero_J": e_aero,
            "energy_elec_J": e_elec,
            "efficiency_aero": e_aero / e_star if e_star > E_STAR_MIN_J else 0.0,
            "efficiency_elec": e_elec / e_star if e_star > E_STAR_MIN_J else 0.0,
            "energy_error_J": e_star - e_aero,
            "ke_end_J": 0.5 * p_packed[P_J] * omega * omega,
            "energy_friction_J": acc[A_EFRIC],
            "energy_copper_J": acc[A_ECU],
            "max_current_A": acc[A_MAXI],
            "max_voltage_V": acc[A_MAXV],
            "max_omega_rad_s": acc[A_MAXW],
            "faults": fault_names(int(state[S_FAULTS]) | extra_faults),
        }
    ke0 = None if omega0_rad_s is None else 0.5 * p_packed[P_J] * omega0_rad_s * omega0_rad_s
    return check_finite(metrics, ke0)


class Plant:
    """The turbine, PMSG, rectifier and load; one control period per :meth:`step`.

    ``wind`` is U_w [m/s] sampled at the plant step for the whole run (length n*spc + 1);
    ``faults``: PlantFault objects or specs (plant_emulator/faults.py), checked against the run.
    """

    def __init__(self, params: PlantParams, wind: np.ndarray, noise_seed: int = 0,
                 faults=(), signal_limits: np.ndarray | None = None):
        self.params = params
        self.p = params.pack()
        self.spc = params.steps_per_control
        self.wind = check_wind_samples("the plant's wind", np.ascontiguousarray(wind, dtype=float),
                                       params.dt_plant_s)
        self.n_ticks = (len(self.wind) - 1) // self.spc
        self.noise = NoiseStream(check_seed(noise_seed, "noise_seed"))
        self.noise_sd = params.noise.as_array()
        self.quant = params.quant.measurement_array()
        self.state = np.zeros(S_SIZE)
        self.acc = np.zeros(A_SIZE)
        self.tick = 0
        self._z = np.zeros(4)
        self.set_faults(faults, signal_limits)
        self.reset()

    def set_faults(self, faults, signal_limits: np.ndarray | None = None) -> None:
        """The fault plan (see Plant); ``signal_limits`` (2, 4): where z saturates (the DBC's)."""
        dt = self.params.dt_control_s
        self.fault_plan = parse_faults(faults, self.n_ticks * dt)
        self.fault_table = fault_table(self.fault_plan, dt)
        self.fault_draws = fault_draws(self.fault_plan, self.n_ticks, self.noise.seed)
        self.p_open = open_params(self.p)
        lim = measurement_limits() if signal_limits is None else signal_limits
        self.fault_lo, self.fault_hi = np.array(lim[0], float), np.array(lim[1], float)
        self._held = np.zeros(len(self.fault_plan))
        self._last = np.zeros(4)
        n = self.n_ticks if self.fault_plan else 0
        self.rec = np.zeros((n, 3))  # per tick after its step: omega_r, protection, E_elec [J]

    def reset(self) -> np.ndarray:
        """Initial state (omega_r(0), I_L(0) of the parameters); returns the first measurement."""
        self.state[:] = 0.0
        self.state[S_OMEGA] = self.params.omega0_rad_s
        self.state[S_IL] = self.params.i_l0_a
        self.acc[:] = 0.0
        self.tick = 0
        self._held[:] = 0.0
        self._last[:] = 0.0
        return self.measure()

    @property
    def done(self) -> bool:
        return self.tick >= self.n_ticks

    @property
    def protection_active(self) -> bool:
        return self.state[S_PROT] > 0.0

    @property
    def faults(self) -> int:
        return int(self.state[S_FAULTS])

    def measure(self) -> np.ndarray:
        """Sensor readings (U_w, omega_r, I_L, V_L) at the current tick, noisy and quantised."""
        u = self.wind[self.tick * self.spc]
        measure(self.state, u, self.noise_sd, self.noise.tick(self.tick), self.quant, self.p,
                self._z)
        if self.fault_plan:
            apply_sensor_faults(self.fault_table, self.fault_draws, self.tick, self._z,
                                self._held, self._last, self.quant, self.fault_lo, self.fault_hi)
        return self._z.copy()

    def step(self, i_ref_a: float) -> np.ndarray:
        """Hold I_L_ref [A] for one control period; return the next measurement."""
        if self.done:
            raise RuntimeError("the wind has ended: reset() the plant")
        if self.fault_plan:
            e0 = self.acc[A_EELEC]
            faulted_advance(self.state, self.acc, float(i_ref_a), self.wind, self.tick * self.spc,
                            self.spc, self.params.dt_plant_s, self.p, self.p_open,
                            load_fault(self.fault_table, self.tick))
            self.rec[self.tick] = (self.state[S_OMEGA], self.state[S_PROT], self.acc[A_EELEC] - e0)
        else:
            advance(self.state, self.acc, float(i_ref_a), self.wind, self.tick * self.spc,
                    self.spc, self.params.dt_plant_s, self.p)
        self.tick += 1
        return self.measure()

    def metrics(self, extra_faults: int = 0) -> dict:
        return metrics_from(self.acc, self.state, self.p, self.tick * self.params.dt_control_s,
                            extra_faults, self.params.omega0_rad_s)
