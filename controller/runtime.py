"""The controller as it runs on a board or a bus node: estimator + policy + command quantum.

One call per control period, the same sequence as the offline rollout kernel
(:func:`learner.sim.simulator.rollout_kernel`): estimate from the measurement, evaluate the policy,
round the command to the bus resolution.
"""

from __future__ import annotations

import numpy as np

from controller.estimator import StateEstimator
from controller.kernels import policy_step
from controller.policies import Policy
from plant_emulator.params import PlantParams


class ControllerRuntime:
    """Stateful controller: ``step(z)`` with z = (U_w, omega_r, I_L, V_L) returns I_L_ref [A]."""

    def __init__(self, policy: Policy, plant: PlantParams | None = None):
        self.plant = plant or PlantParams()
        self.estimator = StateEstimator(self.plant)
        self.i_quant = self.plant.quant.i_ref_a
        self.policy = policy
        self.state = policy.initial_state()
        self.tick = 0
        self.last_i_ref = 0.0

    def reset(self) -> None:
        self.estimator.reset()
        self.state = self.policy.initial_state()
        self.tick = 0
        self.last_i_ref = 0.0

    def set_policy(self, policy: Policy) -> None:
        """Swap the policy between control steps (a new theta); estimator state is kept."""
        self.policy = policy
        self.state = policy.initial_state()

    @property
    def estimates(self) -> np.ndarray:
        """(U_w, dU_w/dt, I_L, V_L, omega_r, d omega_r/dt) of the last step."""
        return self.estimator.est

    def step(self, z: np.ndarray) -> float:
        est = self.estimator.step(np.asarray(z, dtype=float))
        i_ref = policy_step(self.policy.kind, self.policy.prm, self.state, self.tick,
                            np.asarray(z, dtype=float), est)
        self.tick += 1
        self.last_i_ref = round(i_ref / self.i_quant) * self.i_quant
        return self.last_i_ref
