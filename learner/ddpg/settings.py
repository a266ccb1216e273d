"""The settings of one DDPG training (:class:`DdpgConfig`, the paper's values by default;
docs/ddpg.md "The paper's hyper-parameters in SB3") and the validation winds it selects on.

Light on purpose (no torch, no stable-baselines3): `bench train`'s help reads its defaults from
here without the rl extra. Construction checks every range and raises SpecError naming the
field (`tau` must be within 0 .. 1); the CLI writes the flag."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from controller.ddpg.actor import CUT_IN_MAX
from dbc.errors import SpecError

REWARDS = ("energy", "paper")
INPUTS = ("six", "four")
# validation (model selection): training-seed winds (>= 1000) of the evaluation's kind, long
# enough that a start-up from 1 rad/s which stalls at the cut-in shows (docs/ddpg.md)
VALIDATION_WINDS = tuple(f"dryden:seed={s}" for s in range(1500, 1508)) + (
    "kaimal:mean=7,ti=0.25,seed=1508", "kaimal:mean=8,ti=0.35,seed=1509",
    "kaimal:mean=6.5,ti=0.3,seed=1510")
VALIDATION_S = 300.0


@dataclass
class DdpgConfig:
    """One DDPG training campaign; the paper's values by default (docs/ddpg.md)."""

    episodes: int = 300
    episode_s: float = 10.0
    omega0_range: tuple[float, float] | None = (1.0, 30.0)
    seed: int = 1
    reward: str = "energy"
    count_ke: bool = False
    actor_lr: float = 1e-3
    critic_lr: float = 1e-4
    gamma: float = 0.99
    noise_sigma: float = 0.1
    noise_decay: float = 1e-4
    noise_min: float = 0.0
    noise_theta: float = 0.15
    batch_size: int = 64
    buffer_size: int = 10_000
    tau: float = 1e-3
    learning_starts: int = 64
    n_steps: int = 1
    cut_in_rad_s: float = 5.0
    cut_full_rad_s: float | None = None
    inputs: str = "six"
    net_arch: tuple[int, ...] = (64, 64)
    eval_every: int = 10
    validation_winds: tuple[str, ...] = VALIDATION_WINDS
    validation_s: float = VALIDATION_S
    progress: bool = True
    command: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        """SpecError naming the field for a setting out of its range."""
        if self.reward not in REWARDS:
            raise SpecError(f"`reward` must be one of {', '.join(REWARDS)}, got {self.reward!r}")
        if self.count_ke and self.reward != "energy":
            raise SpecError("`count_ke` is an option of the energy reward")
        if self.inputs not in INPUTS:
            raise SpecError(f"`inputs` must be one of {', '.join(INPUTS)}, got {self.inputs!r}")
        for name in ("episodes", "n_steps"):
            if getattr(self, name) < 1:
                raise SpecError(f"`{name}` must be an integer >= 1, got {getattr(self, name)}")
        if not (math.isfinite(self.episode_s) and self.episode_s > 0):
            raise SpecError(f"`episode_s` must be > 0 s, got {self.episode_s:g}")
        if not 0.0 <= self.noise_min <= self.noise_sigma:
            raise SpecError(f"`noise_min` must be within 0 .. {self.noise_sigma:g}")
        if not 0.0 < self.tau <= 1.0:
            raise SpecError(f"`tau` must be within 0 .. 1, got {self.tau:g}")
        if not 0.0 <= self.cut_in_rad_s <= CUT_IN_MAX:
            raise SpecError(f"`cut_in_rad_s` must be within 0 .. {CUT_IN_MAX:g} rad/s, "
                            f"got {self.cut_in_rad_s:g}")
        if self.cut_full_rad_s is not None and not (
                self.cut_in_rad_s <= self.cut_full_rad_s <= CUT_IN_MAX):
            raise SpecError(f"`cut_full_rad_s` must be within the cut-in "
                            f"({self.cut_in_rad_s:g}) .. {CUT_IN_MAX:g} rad/s, "
                            f"got {self.cut_full_rad_s:g}")
