"""The ``mpc`` controller spec: receding-horizon DP on the estimator's wind forecast.

    mpc[:horizon=S,stage=N,replan=N,domega=W,dcurrent=A,ramp=S,ke=X]

horizon [s]: the planned future; stage [control periods]: how long the DP holds each decision;
replan [control periods]: how often the plan is re-solved; domega [rad/s], dcurrent [A]: the
DP's grids; ramp [s]: how far the estimated dU_w/dt is extrapolated (0 = persistence of the
filtered U_w); ke: the weight of the rotor's kinetic energy 0.5 J omega^2 at the horizon's end.
The model inside is the NOMINAL plant (as kw2's K is), whatever the knobs of the run. The kernel
is controller/planning/mpc_kernel.py; docs/learning.md ("The causal MPC") has the measurements behind the
defaults and the cost per control period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from controller.kernels import KIND_MPC
from controller.planning.dp import clamp_free_speed, runaway_tsr
from controller.planning.mpc_kernel import MPC_CUR0, MPC_P0
from controller.policies import Policy
from dbc.errors import SpecError
from plant_emulator.params import PlantParams

MAX_STAGES = 2_000  # DP stages per plan (horizon / stage)
MAX_REPLAN = 1_000  # control periods
# DP nodes per solve, stages x speed nodes up to the trip speed x currents: 50 x the default's
# 111 100 (one default solve takes ~4.6 ms, docs/learning.md), so a spec that would take
# seconds per solve is refused instead of seeming to hang
MAX_SOLVE_NODES = 5_555_000


@dataclass(frozen=True)
class MpcSettings:
    """The options of ``mpc:...`` (units in the module docstring); defaults in docs/learning.md."""

    horizon: float = 5.0  # s planned ahead
    stage: int = 5  # control periods per DP decision
    replan: int = 5  # control periods between solves
    domega: float = 0.4  # rad/s, the speed grid
    dcurrent: float = 1.0  # A, the I_L_ref grid
    ramp: float = 0.0  # s of dU_w/dt extrapolated (0: persistence)
    ke: float = 1.0  # weight of 0.5 J omega^2 at the horizon's end

    def __post_init__(self) -> None:
        checks = (
            (self.horizon > 0 and math.isfinite(self.horizon), "horizon must be > 0 s"),
            (1 <= self.stage <= MAX_REPLAN, f"stage must be within 1 .. {MAX_REPLAN} periods"),
            (1 <= self.replan <= MAX_REPLAN, f"replan must be within 1 .. {MAX_REPLAN} periods"),
            (0.01 <= self.domega <= 5.0, "domega must be within 0.01 .. 5 rad/s"),
            (0.01 <= self.dcurrent <= 5.0, "dcurrent must be within 0.01 .. 5 A"),
            (0.0 <= self.ramp <= 60.0, "ramp must be within 0 .. 60 s"),
            (0.0 <= self.ke <= 1.0, "ke must be within 0 .. 1"),
        )
        for ok, why in checks:
            if not ok:
                raise SpecError(f"controller 'mpc': {why}")

    @property
    def spec(self) -> str:
        return "mpc:" + ",".join(f"{f.name}={getattr(self, f.name):g}" for f in fields(self))


def parse_mpc(spec: str) -> MpcSettings:
    """``mpc`` or ``mpc:key=value,...`` into settings; one-line SpecError on bad input."""
    if spec == "mpc":
        return MpcSettings()
    body = spec[len("mpc:"):]
    types = {f.name: f.type for f in fields(MpcSettings)}
    kw: dict = {}
    for item in body.split(","):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in types:
            raise SpecError(f"controller 'mpc': unknown option '{item}' (options: "
                            f"{', '.join(types)}, as key=value)")
        if key in kw:
            raise SpecError(f"controller 'mpc': option '{key}' given twice")
        whole = types[key] == "int"  # the annotations are strings (postponed evaluation)
        try:
            kw[key] = int(value) if whole else float(value)
        except ValueError:
            raise SpecError(f"controller 'mpc': {key}={value} is not a "
                            f"{'whole number' if whole else 'number'}") from None
    settings = MpcSettings(**kw)
    plant = PlantParams()
    # compared as a float first: a horizon of 1e308 s is finite, its stage count is not
    if not settings.horizon / (settings.stage * plant.dt_control_s) < MAX_STAGES + 0.5:
        raise SpecError(f"controller 'mpc': horizon / stage is more than {MAX_STAGES} DP stages")
    n_stages = _n_stages(settings, plant)
    if n_stages * settings.stage < settings.replan:
        raise SpecError("controller 'mpc': the horizon must cover the replan interval")
    nodes = solve_nodes(settings, plant)
    if nodes > MAX_SOLVE_NODES:
        raise SpecError(f"controller 'mpc': {nodes:,} DP nodes per solve (stages x speed nodes x "
                        f"currents), more than {MAX_SOLVE_NODES:,}: a coarser domega or "
                        "dcurrent, a longer stage or a shorter horizon")
    return settings


def solve_nodes(s: MpcSettings, plant: PlantParams) -> int:
    """DP nodes of one solve: stages x speed nodes up to the trip speed x current nodes."""
    speeds = math.floor(plant.omega_trip_rad_s / s.domega + 1e-9) + 1
    currents = math.ceil(plant.i_max_a / s.dcurrent - 1e-9) + 1
    return _n_stages(s, plant) * speeds * currents


def _n_stages(s: MpcSettings, plant: PlantParams) -> int:
    """DP stages in the horizon (at least one)."""
    return max(1, round(s.horizon / (s.stage * plant.dt_control_s)))


@dataclass
class MpcPolicy(Policy):
    """A Policy whose state holds the kept rows of the current plan (controller/planning/mpc_kernel.py):
    state_size values, the plan's I_L_ref [A] per omega node of each kept stage."""

    state_size: int = 0

    def initial_state(self) -> np.ndarray:
        return np.zeros(self.state_size)


def mpc_policy(settings: MpcSettings, plant: PlantParams | None = None) -> Policy:
    """Bind the MPC to a run: the nominal model's pack and grids, the run's current limit."""
    plant = plant or PlantParams()
    model = PlantParams()
    p = model.pack()
    i_max = plant.i_max_a
    currents = np.linspace(0.0, i_max, math.ceil(i_max / settings.dcurrent - 1e-9) + 1)
    d = settings.domega
    w_trip = model.omega_trip_rad_s
    j_trip = int(math.floor(w_trip / d + 1e-9))
    j_reset = int(math.ceil(model.omega_reset_rad_s / d - 1e-9))
    head = [i_max, _n_stages(settings, plant), settings.stage, settings.replan, d, settings.ramp,
            settings.ke, plant.dt_control_s, 1, j_trip, j_reset, clamp_free_speed(p, i_max),
            runaway_tsr(model) / model.r_r_m, max(w_trip + 2.0, model.omega0_rad_s + 1.0),
            len(currents)]
    assert len(head) == MPC_P0
    prm = np.concatenate((head, p, currents))
    assert prm.shape[0] == MPC_CUR0 + len(currents)
    rows = math.ceil(settings.replan / settings.stage)
    return MpcPolicy("mpc", KIND_MPC, prm, uses_estimator=True, state_size=rows * (j_trip + 1))
