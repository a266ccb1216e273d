"""Controller specs of the command line (docs/cli.md): kw2 | kw2:twin=TWIN.json | mppt1 | mppt2 |
oracle | mpc[:KEY=V,...] | rlmcmc | rbf:PATH.json | ddpg | ddpg:ACTOR.json. The oracle needs the whole wind in advance, so
a spec resolves to a :class:`ControllerSpec` whose ``bind`` builds the policy for one run."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.ddpg.actor import actor_policy, load_actor, shipped_actor_path
from controller.planning.mpc import mpc_policy, parse_mpc
from controller.planning.oracle import oracle_policy
from controller.policies import Policy, kw2_policy, mppt_policy, rbf_policy
from controller.thetas import load_theta, shipped_theta_path
from controller.twin import kw2_twin_policy, twin_file_plant
from dbc.errors import SpecError
from plant_emulator.params import PlantParams

KW2_TWIN = "kw2:twin="
KNOWN = ("kw2, kw2:twin=TWIN.json, mppt1, mppt2, oracle, mpc[:KEY=V,...], rlmcmc, rbf:PATH.json, "
         "ddpg, ddpg:ACTOR.json")
DDPG_FILE = "ddpg:"


@dataclass(frozen=True)
class ControllerSpec:
    """A parsed controller spec; ``bind`` makes the policy for one run (the oracle needs the wind)."""

    spec: str

    @property
    def name(self) -> str:
        return self.spec.split(":")[0]

    @property
    def twin_path(self) -> Path | None:
        """The TWIN file of ``kw2:twin=FILE.json``, None for any other spec."""
        return Path(self.spec[len(KW2_TWIN):]) if self.spec.startswith(KW2_TWIN) else None

    def bind(self, plant: PlantParams, wind: np.ndarray | None = None) -> Policy:
        """Policy for one run; ``wind`` (U_w [m/s] at every PLANT step, the whole run) is needed
        only by the oracle."""
        name = self.name
        if name == "kw2":
            twin = self.twin_path
            return kw2_policy(plant) if twin is None else kw2_twin_policy(twin_file_plant(twin),
                                                                          plant)
        if name == "mppt1":
            return mppt_policy(0.02, "mppt1", plant)
        if name == "mppt2":
            return mppt_policy(0.01, "mppt2", plant)
        if name == "oracle":
            if wind is None:
                raise SpecError("controller 'oracle' needs the whole wind in advance")
            return oracle_policy(wind, plant)
        if name == "mpc":
            return mpc_policy(parse_mpc(self.spec), plant)
        if name == "ddpg":
            path = shipped_actor_path() if self.spec == "ddpg" else Path(self.spec[len(DDPG_FILE):])
            return actor_policy(path, plant)
        path = shipped_theta_path() if name == "rlmcmc" else Path(self.spec[4:])
        theta, doc = load_theta(path)
        return rbf_policy(theta, plant, version=int(doc.get("version", 0)),
                          name="rlmcmc" if name == "rlmcmc" else doc.get("policy", "rbf-paper"))


def parse_controller(spec: str) -> ControllerSpec:
    """Check a controller spec of cli.md; theta files are read (and checked) here already."""
    spec = spec.strip()
    if spec in ("kw2", "mppt1", "mppt2", "oracle"):
        return ControllerSpec(spec)
    if spec == "mpc" or spec.startswith("mpc:"):
        parse_mpc(spec)
        return ControllerSpec(spec)
    if spec == "rlmcmc":
        load_theta(shipped_theta_path())
        return ControllerSpec(spec)
    if spec == "ddpg":
        load_actor(shipped_actor_path())
        return ControllerSpec(spec)
    if spec.startswith(DDPG_FILE) and len(spec) > len(DDPG_FILE):
        load_actor(spec[len(DDPG_FILE):])
        return ControllerSpec(spec)
    if spec.startswith("rbf:") and len(spec) > 4:
        load_theta(spec[4:])
        return ControllerSpec(spec)
    if spec.startswith(KW2_TWIN) and len(spec) > len(KW2_TWIN):
        twin_file_plant(spec[len(KW2_TWIN):])
        return ControllerSpec(spec)
    if spec.startswith(C_PREFIX):
        c_inner_spec(spec)
        raise SpecError(f"controller '{spec}' is the C node and needs a kernel CAN bus: it runs "
                        "only as its own process on SocketCAN (`bench run --interface socketcan`; "
                        "docs/c-controller.md)")
    raise SpecError(f"unknown controller '{spec}' ({KNOWN})")


C_PREFIX = "c:"  # the C controller node (docs/c-controller.md)


def c_inner_spec(spec: str) -> ControllerSpec:
    """The policy of a C node spec ``c:kw2 | c:rlmcmc | c:rbf:PATH.json``, checked (theta files
    are read here). The C node runs only as its own process on SocketCAN (controller/c/child.py),
    so :func:`parse_controller` refuses these specs once checked."""
    inner = spec.strip()[len(C_PREFIX):]
    if not spec.strip().startswith(C_PREFIX) or not (
            inner in ("kw2", "rlmcmc") or inner.startswith("rbf:")):
        raise SpecError(f"unknown controller '{spec}' (the C node: c:kw2, c:rlmcmc, "
                        "c:rbf:PATH.json)")
    return parse_controller(inner)


def theta_controller(theta: str) -> str:
    """The controller spec that runs a theta: ``rlmcmc`` (the shipped one) or ``rbf:FILE``."""
    return theta if theta == "rlmcmc" else f"rbf:{theta}"
