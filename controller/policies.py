"""Control policies as plain objects over the numba kernels of :mod:`controller.kernels`.

A policy holds ``kind`` (kernel id), ``prm`` (constant parameters) and makes a fresh mutable
state with :meth:`Policy.initial_state`. Controller specs of the command line become policies in
:mod:`controller.specs`; theta files are read in :mod:`controller.thetas`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.kernels import (
    KIND_KW2,
    KIND_MPPT,
    KIND_RBF,
    KIND_RBF_RICH,
    M_DIR,
    M_SIZE,
)
from dbc.database import POLICY_IDS, THETA_SIZES
from dbc.errors import SpecError
from plant_emulator.params import PlantParams, kw2_gain

RBF_BIAS_A = 3.5
# (min_j, max_j) of the paper's RBFNN inputs: U_w, dU_w/dt, I_L, V_L, omega_r, d omega_r/dt
RBF_RANGES = ((4.66, 11.31), (-8.33, 8.32), (0.83, 9.13), (3.32, 36.52), (5.0, 35.0),
              (-4.998, 4.992))
THETA_S0 = np.array([20.0] * 6 + [1.0] * 6)
# valid theta values (every theta a policy is built from: files, bus blocks, the learner's
# proposals): widths sigma_j within SIGMA_RANGE (below it 1 / sigma^2 overflows on the way to a
# division by zero in the kernel, above it sigma^2 overflows), weights |w| <= WEIGHT_MAX (a
# current in A; far beyond that a sum of weights could overflow to inf - inf = nan)
SIGMA_RANGE = (1.0e-6, 1.0e6)
WEIGHT_MAX = 1.0e6


def theta_problem(theta: np.ndarray) -> str | None:
    """What is wrong with the VALUES of a theta (sigma_1..6 then the weights), or None.

    One line naming the first bad entry, its value and the valid range."""
    if not np.all(np.isfinite(theta)):
        j = int(np.flatnonzero(~np.isfinite(theta))[0])
        return f"theta value {j + 1} is {theta[j]}, values must be finite numbers"
    lo, hi = SIGMA_RANGE
    for j in range(6):
        if not lo <= theta[j] <= hi:
            return (f"sigma_{j + 1} (theta value {j + 1}) is {theta[j]:g}, outside its valid "
                    f"range {lo:g} .. {hi:g}")
    big = np.flatnonzero(np.abs(theta[6:]) > WEIGHT_MAX)
    if big.size:
        j = 6 + int(big[0])
        return (f"weight {j - 5} (theta value {j + 1}) is {theta[j]:g}, outside its valid range "
                f"-{WEIGHT_MAX:g} .. {WEIGHT_MAX:g}")
    return None


@dataclass
class Policy:
    """A bound control policy: what the kernel needs, plus a name and id for reports and the bus."""

    name: str
    kind: int
    prm: np.ndarray
    uses_estimator: bool = False
    version: int = 0

    @property
    def policy_id(self) -> int:
        return POLICY_IDS.get(self.name.split(":")[0], 0)

    def initial_state(self) -> np.ndarray:
        st = np.zeros(M_SIZE)
        if self.kind == KIND_MPPT:
            st[M_DIR] = 1.0
        return st


def kw2_policy(plant: PlantParams | None = None) -> Policy:
    """I_L_ref = (K omega^2 - b_fr omega) / K_t with K and b_fr of the NOMINAL model."""
    nominal = PlantParams()
    i_max = (plant or nominal).i_max_a
    prm = np.array([i_max, kw2_gain(nominal), nominal.b_fr_nms_rad, nominal.k_t_nm_a])
    return Policy("kw2", KIND_KW2, prm)


def mppt_policy(step_a: float, name: str, plant: PlantParams | None = None) -> Policy:
    """The paper's P&O: every 0.1 s, I_L_ref += dir * step_a; reverse when power did not rise."""
    plant = plant or PlantParams()
    ticks = round(0.1 / plant.dt_control_s)
    return Policy(name, KIND_MPPT, np.array([plant.i_max_a, step_a, float(ticks), 5.0]))


def rbf_centers() -> np.ndarray:
    """c_ij = min_j + (i-1)(max_j - min_j)/5, shape (6 nodes, 6 inputs)."""
    lo = np.array([r[0] for r in RBF_RANGES])
    hi = np.array([r[1] for r in RBF_RANGES])
    return lo[None, :] + np.arange(6)[:, None] * (hi - lo)[None, :] / 5.0


def rbf_policy(theta: np.ndarray, plant: PlantParams | None = None, version: int = 0,
               name: str = "rbf-paper") -> Policy:
    """The paper's RBFNN (theta = [sigma_1..6, w_1..6]) or the rich variant (6 + 36 values)."""
    theta = np.asarray(theta, dtype=float)
    if theta.shape == (THETA_SIZES["rbf-paper"],):
        kind = KIND_RBF
    elif theta.shape == (THETA_SIZES["rbf-rich"],):
        kind = KIND_RBF_RICH
        name = "rbf-rich" if name == "rbf-paper" else name
    else:
        raise SpecError(f"theta must have 12 (paper) or 42 (rich) values, got {theta.size}")
    problem = theta_problem(theta)
    if problem:
        raise SpecError(problem)
    i_max = (plant or PlantParams()).i_max_a
    centers = rbf_centers()
    spacing = centers[1] - centers[0]
    odd = 2.0 * np.arange(1, 6) - 1.0
    m = np.exp(-odd[None, :] * (spacing**2 / (2.0 * theta[:6] ** 2))[:, None])
    prm = np.concatenate(([i_max, RBF_BIAS_A], centers.ravel(), theta[:6], m.ravel(), theta[6:]))
    return Policy(name, kind, prm, uses_estimator=True, version=version)
