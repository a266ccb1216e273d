"""Control policies as plain objects over the numba kernels of :mod:`controller.kernels`.

A policy holds ``kind`` (kernel id), ``prm`` (constant parameters) and makes a fresh mutable
state with :meth:`Policy.initial_state`. ``parse_controller`` turns a controller spec of cli.md
(kw2 | mppt1 | mppt2 | oracle | rlmcmc | rbf:PATH.json) into a policy. The oracle needs the whole
wind in advance, so specs resolve to a :class:`ControllerSpec` whose ``bind`` builds the policy
for one run.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.kernels import (
    KIND_KW2, KIND_MPPT, KIND_RBF, KIND_RBF_RICH, M_DIR, M_SIZE,
)
from dbc.errors import SpecError
from plant_emulator.params import PlantParams, kw2_gain

RBF_BIAS_A = 3.5
# (min_j, max_j) of the paper's RBFNN inputs: U_w, dU_w/dt, I_L, V_L, omega_r, d omega_r/dt
RBF_RANGES = ((4.66, 11.31), (-8.33, 8.32), (0.83, 9.13), (3.32, 36.52), (5.0, 35.0),
              (-4.998, 4.992))
THETA_S0 = np.array([20.0] * 6 + [1.0] * 6)
DATA_DIR = Path(__file__).parent / "data"
POLICY_IDS = {"kw2": 1, "mppt1": 2, "mppt2": 3, "rbf-paper": 4, "rbf-rich": 5, "oracle": 6,
              "rlmcmc": 7}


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
    if theta.shape == (12,):
        kind = KIND_RBF
    elif theta.shape == (42,):
        kind = KIND_RBF_RICH
        name = "rbf-rich" if name == "rbf-paper" else name
    else:
        raise SpecError(f"theta must have 12 (paper) or 42 (rich) values, got {theta.size}")
    if not np.all(np.isfinite(theta)) or np.any(theta[:6] <= 0.0):
        raise SpecError("theta must be finite with every sigma > 0")
    i_max = (plant or PlantParams()).i_max_a
    centers = rbf_centers()
    spacing = centers[1] - centers[0]
    odd = 2.0 * np.arange(1, 6) - 1.0
    m = np.exp(-odd[None, :] * (spacing**2 / (2.0 * theta[:6] ** 2))[:, None])
    prm = np.concatenate(([i_max, RBF_BIAS_A], centers.ravel(), theta[:6], m.ravel(), theta[6:]))
    return Policy(name, kind, prm, uses_estimator=True, version=version)


def load_theta(path: str | Path) -> tuple[np.ndarray, dict]:
    """Read a theta file {"policy": "rbf-paper"|"rbf-rich", "theta": [...], "version": int}."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise SpecError(f"theta file {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise SpecError(f"theta file {path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict) or "theta" not in doc:
        raise SpecError(f"theta file {path}: needs an object with a 'theta' list")
    policy = doc.get("policy", "rbf-paper")
    if policy not in ("rbf-paper", "rbf-rich"):
        raise SpecError(f"theta file {path}: unknown policy '{policy}'")
    try:
        theta = np.array(doc["theta"], dtype=float)
    except (TypeError, ValueError):
        raise SpecError(f"theta file {path}: 'theta' must be a list of numbers") from None
    want = 12 if policy == "rbf-paper" else 42
    if theta.shape != (want,):
        raise SpecError(f"theta file {path}: policy {policy} needs {want} values, got {theta.size}")
    if not np.all(np.isfinite(theta)) or np.any(theta[:6] <= 0):
        raise SpecError(f"theta file {path}: values must be finite with every sigma > 0")
    version = doc.get("version", 0)
    if not isinstance(version, int):
        raise SpecError(f"theta file {path}: 'version' must be an integer")
    return theta, doc


def shipped_theta_path() -> Path:
    """The last training stage the project ships: theta_S3, else theta_S2."""
    for stage in ("S3", "S2"):
        path = DATA_DIR / f"theta_{stage}.json"
        if path.exists():
            return path
    raise SpecError("controller 'rlmcmc': no trained theta is shipped yet (run `bench train`)")


@dataclass(frozen=True)
class ControllerSpec:
    """A parsed controller spec; ``bind`` makes the policy for one run (the oracle needs the wind)."""

    spec: str

    @property
    def name(self) -> str:
        return self.spec.split(":")[0]

    def bind(self, plant: PlantParams, wind: np.ndarray | None = None) -> Policy:
        """Policy for one run; ``wind`` (U_w [m/s] at every PLANT step, the whole run) is needed
        only by the oracle."""
        name = self.name
        if name == "kw2":
            return kw2_policy(plant)
        if name == "mppt1":
            return mppt_policy(0.02, "mppt1", plant)
        if name == "mppt2":
            return mppt_policy(0.01, "mppt2", plant)
        if name == "oracle":
            from controller.oracle import oracle_policy

            if wind is None:
                raise SpecError("controller 'oracle' needs the whole wind in advance")
            return oracle_policy(wind, plant)
        path = shipped_theta_path() if name == "rlmcmc" else Path(self.spec[4:])
        theta, doc = load_theta(path)
        return rbf_policy(theta, plant, version=int(doc.get("version", 0)),
                          name="rlmcmc" if name == "rlmcmc" else doc.get("policy", "rbf-paper"))


def parse_controller(spec: str) -> ControllerSpec:
    """Check a controller spec of cli.md; theta files are read (and checked) here already."""
    spec = spec.strip()
    if spec in ("kw2", "mppt1", "mppt2", "oracle"):
        return ControllerSpec(spec)
    if spec == "rlmcmc":
        load_theta(shipped_theta_path())
        return ControllerSpec(spec)
    if spec.startswith("rbf:") and len(spec) > 4:
        load_theta(spec[4:])
        return ControllerSpec(spec)
    raise SpecError(f"unknown controller '{spec}' (kw2, mppt1, mppt2, oracle, rlmcmc, rbf:PATH.json)")


__all__ = ["Policy", "ControllerSpec", "parse_controller", "rbf_policy", "kw2_policy",
           "mppt_policy", "load_theta", "THETA_S0"]
