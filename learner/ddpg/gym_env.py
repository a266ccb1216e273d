"""The Gymnasium environment ``VAWT-v0``: the bench's plant, sensors and estimator, one 10 ms
control period per step (docs/ddpg.md "The environment VAWT-v0", with a usage example).

:class:`VAWTEnv` runs the simulator's own kernels (:func:`env_step`; no second plant model).
Observation: the estimator's six outputs, normalised (controller/ddpg/actor.py OBS_OFFSET,
OBS_SCALE), float32; action a in [-1, 1], I_L_ref = (a + 1) / 2 * I_max [A], rounded to 1 mA;
reward ``energy`` or ``paper`` per unit of P_star(10 m/s); cut-in guard ``cut_in_rad_s`` /
``cut_full_rad_s`` [rad/s]. Terminated on a protection trip, truncated at the wind's end. An
unknown reward or inputs, or cut_full below cut_in, raise SpecError; step() after truncation
raises RuntimeError. Every option: the table of docs/ddpg.md."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numba import njit

from controller.ddpg.actor import DROP_ECHO, OBS_OFFSET, OBS_SCALE
from controller.ddpg.actor_kernel import guard_gain, soft_start_end
from controller.estimator import estimator_step
from dbc.errors import SpecError
from learner.mh.train import TRAINING_SEED_MIN
from learner.sim.simulator import Scenario
from plant_emulator.kernels import (
    A_EELEC,
    A_SIZE,
    S_FAULTS,
    S_IL,
    S_OMEGA,
    S_PROT,
    S_SIZE,
    advance,
    aero_torque,
    measure,
)
from plant_emulator.noise import NoiseStream
from plant_emulator.params import P_CPSTAR, P_J, P_LB, P_R, P_RHO, PlantParams, p_star_w
from plant_emulator.plant import metrics_from
from plant_emulator.winds.wind import Wind

ENV_ID = "VAWT-v0"
REWARD_CODES = {"energy": 0, "paper": 1}
DEFAULT_EPISODE_S = 60.0
TRAINING_SEED_SPAN = 1_000_000
OBS_BOUND = 1000.0  # |observation| bound of the space (normalised inputs are ~ -1 .. 1)
# the training winds of reset(): Dryden (the paper's realistic wind) or Kaimal, equally often
KAIMAL_MEANS_M_S = (6.0, 6.5, 7.0, 7.5, 8.0, 8.5, 9.0)
KAIMAL_TIS = (0.15, 0.2, 0.25, 0.3, 0.35)


@njit(cache=True)
def env_step(p, wind, spc, dt, k, i_ref, state, acc, noise_sd, draws, quant, ex, ef, gains,
             n_gain, z, est, offset, scale, obs, p_norm, mode, count_ke) -> float:
    """Control period k -> k + 1 with I_L_ref [A] held; writes z, est, obs of tick k + 1 and
    returns the reward (mode 0: per-unit E_elec, 1: -s^2 at tick k + 1; before the weight q)."""
    e0 = acc[A_EELEC]
    ke0 = 0.5 * p[P_J] * state[S_OMEGA] * state[S_OMEGA]
    advance(state, acc, i_ref, wind, k * spc, spc, dt, p)
    k1 = k + 1
    u = wind[k1 * spc]
    measure(state, u, noise_sd, draws[k1], quant, p, z)
    estimator_step(ex, ef, gains, n_gain, k1, z, est)
    for j in range(6):
        obs[j] = (est[j] - offset[j]) * scale[j]
    if mode == 0:
        e = acc[A_EELEC] - e0
        if count_ke:
            e += 0.5 * p[P_J] * state[S_OMEGA] * state[S_OMEGA] - ke0
        return e / (p_norm * spc * dt)
    w = state[S_OMEGA]
    s = (p[P_RHO] * p[P_CPSTAR] * p[P_R] * p[P_LB] * u * u * u - aero_torque(w, u, p) * w) / p_norm
    return -s * s


@njit(cache=True)
def env_start(p, wind, noise_sd, draws, quant, ex, ef, gains, n_gain, state, z, est, offset,
              scale, obs) -> None:
    """Tick 0: measure, initialise the estimator, write the first observation."""
    measure(state, wind[0], noise_sd, draws[0], quant, p, z)
    estimator_step(ex, ef, gains, n_gain, 0, z, est)
    for j in range(6):
        obs[j] = (est[j] - offset[j]) * scale[j]


def training_wind(rng: np.random.Generator) -> str:
    """A training wind spec (seed >= TRAINING_SEED_MIN): Dryden, or Kaimal of a random mean
    (6 .. 9 m/s) and turbulence intensity (0.15 .. 0.35), equally often."""
    seed = TRAINING_SEED_MIN + int(rng.integers(TRAINING_SEED_SPAN))
    if rng.random() < 0.5:
        return f"dryden:seed={seed}"
    mean = KAIMAL_MEANS_M_S[int(rng.integers(len(KAIMAL_MEANS_M_S)))]
    ti = KAIMAL_TIS[int(rng.integers(len(KAIMAL_TIS)))]
    return f"kaimal:mean={mean:g},ti={ti:g},seed={seed}"


class VAWTEnv(gym.Env):
    """The turbine as a Gymnasium env (module docstring).

    Args:
        wind: a wind spec or Wind for every episode, or None: a new training wind per reset.
        plant: PlantParams, or a ``--plant`` knob string ("" nominal).
        reward: "energy" or "paper".
        duration_s: episode length [s] (whole 10 ms periods); the wind's length.
        noise_seed: sensor-noise seed of every episode, or None: drawn per reset.
        noise: sensor noise on (with a knob string for ``plant``).
        q: reward weight (default 1).
        count_ke: energy reward: count the change of the rotor's kinetic energy too.
        omega0_range: (lo, hi) [rad/s] of the initial rotor speed drawn per reset, or None.
        cut_in_rad_s: the cut-in guard [rad/s] (0: none).
        cut_full_rad_s: the end of its soft start [rad/s] (None: cut_in_rad_s, no ramp).
        inputs: "six" (the RBFNN's inputs) or "four" (without I_L and V_L).
    """

    metadata = {"render_modes": []}

    def __init__(self, wind: str | Wind | None = None, plant: PlantParams | str = "",
                 reward: str = "energy", duration_s: float = DEFAULT_EPISODE_S,
                 noise_seed: int | None = None, noise: bool = True, q: float = 1.0,
                 count_ke: bool = False, omega0_range: tuple[float, float] | None = None,
                 cut_in_rad_s: float = 0.0, inputs: str = "six",
                 cut_full_rad_s: float | None = None):
        if reward not in REWARD_CODES:
            raise SpecError(f"unknown reward {reward!r} ({', '.join(REWARD_CODES)})")
        self.plant = (PlantParams.from_knobs(plant, noise=noise) if isinstance(plant, str)
                      else plant)
        self.wind, self.duration_s, self.noise_seed = wind, float(duration_s), noise_seed
        self.reward_name, self.mode, self.q = reward, REWARD_CODES[reward], float(q)
        self.count_ke = bool(count_ke)
        self.omega0_range = omega0_range
        self.cut_in = float(cut_in_rad_s)
        self.cut_full = soft_start_end(self.cut_in, cut_full_rad_s)
        if not self.cut_full >= self.cut_in:
            raise SpecError(f"cut_full_rad_s {self.cut_full:g} is below cut_in_rad_s "
                            f"{self.cut_in:g}")
        self.episode_plant = self.plant
        self.i_max = self.plant.i_max_a
        self.i_quant = self.plant.quant.i_ref_a
        self.p_norm = float(p_star_w(10.0, self.plant))
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (6,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        if inputs not in ("six", "four"):
            raise SpecError(f"unknown inputs {inputs!r} (six, four)")
        self.offset, self.scale = OBS_OFFSET.copy(), OBS_SCALE.copy()
        if inputs == "four":
            self.scale[list(DROP_ECHO)] = 0.0
        self.state, self.acc = np.zeros(S_SIZE), np.zeros(A_SIZE)
        self.ex, self.z, self.est = np.zeros((4, 3)), np.zeros(4), np.zeros(6)
        self.obs = np.zeros(6, dtype=np.float32)
        self.scenario: Scenario | None = None
        self.tick = 0
        if wind is not None:  # a bad wind or duration: one line, now rather than at reset
            Scenario(wind, self.duration_s, self.plant, seed=noise_seed or 0)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new episode: the env's wind (or a new training wind) and noise seed, the rotor at
        omega0 (PlantParams), tick 0 measured and estimated. info: wind, noise_seed."""
        super().reset(seed=seed)
        wind = self.wind if self.wind is not None else training_wind(self.np_random)
        noise_seed = (self.noise_seed if self.noise_seed is not None
                      else int(self.np_random.integers(2**31 - 1)))
        plant = self.plant
        if self.omega0_range is not None:
            omega0 = float(self.np_random.uniform(*self.omega0_range))
            plant = dataclasses.replace(plant, omega0_rad_s=omega0)
        self.episode_plant = plant
        sc = Scenario(wind, self.duration_s, plant, seed=noise_seed)
        # the draws of ticks 0 .. n (the simulator's n, plus the final observation's)
        self.draws = NoiseStream(noise_seed).draws(sc.n_ticks + 1)
        self.scenario, self.tick = sc, 0
        self.state[:] = 0.0
        self.state[S_OMEGA] = plant.omega0_rad_s
        self.state[S_IL] = plant.i_l0_a
        self.acc[:] = 0.0
        self.ex[:] = 0.0
        est = sc.estimator
        self._args = (sc.p, sc.u, sc.spc, sc.dt)
        self._sensors = (sc.noise_sd, self.draws, sc.quant, self.ex, est.f, est.gains, est.n_gain)
        env_start(sc.p, sc.u, sc.noise_sd, self.draws, sc.quant, self.ex, est.f, est.gains,
                  est.n_gain, self.state, self.z, self.est, self.offset, self.scale, self.obs)
        return self.obs.copy(), {"wind": getattr(sc.wind, "spec", str(wind)),
                                 "noise_seed": noise_seed}

    def step(self, action):
        """Hold I_L_ref = (a + 1) / 2 * I_max (a clipped to -1 .. 1, rounded to 1 mA) for one
        control period. info at the episode's end: the run's metrics (simulate's keys)."""
        if self.tick >= self.scenario.n_ticks:  # the kernel would read past the wind's end
            raise RuntimeError("VAWT-v0: step() after the episode was truncated; call reset()")
        a = min(max(float(action[0]), -1.0), 1.0)
        g = guard_gain(self.z[1], self.cut_in, self.cut_full)  # the actor kernel's guard
        i_ref = (0.0 if g == 0.0 else
                 round(g * 0.5 * (a + 1.0) * self.i_max / self.i_quant) * self.i_quant)
        p, u, spc, dt = self._args
        sd, draws, quant, ex, f, gains, n_gain = self._sensors
        r = env_step(p, u, spc, dt, self.tick, i_ref, self.state, self.acc, sd, draws, quant, ex,
                     f, gains, n_gain, self.z, self.est, self.offset, self.scale, self.obs,
                     self.p_norm, self.mode, self.count_ke)
        self.tick += 1
        terminated = self.state[S_PROT] > 0.0 or self.state[S_FAULTS] != 0.0
        truncated = not terminated and self.tick >= self.scenario.n_ticks
        info = {"metrics": self.metrics()} if terminated or truncated else {}
        return self.obs.copy(), self.q * r, bool(terminated), truncated, info

    @property
    def measurement(self) -> np.ndarray:
        """The sensor readings (U_w, omega_r, I_L, V_L) of the current tick (a view)."""
        return self.z

    @property
    def estimates(self) -> np.ndarray:
        """The estimator's six outputs of the current tick, not normalised (a view)."""
        return self.est

    def metrics(self) -> dict:
        """The episode's energy figures so far (the --json keys of bench simulate)."""
        return metrics_from(self.acc, self.state, self.scenario.p,
                            self.tick * self.plant.dt_control_s,
                            omega0_rad_s=self.episode_plant.omega0_rad_s)


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=VAWTEnv)
