"""The paper's DDPG baseline, trained with stable-baselines3 on ``VAWT-v0`` (docs/ddpg.md).

:func:`train_ddpg` trains a :class:`DdpgConfig` (the paper's hyper-parameters mapped onto SB3:
:class:`PaperDDPG` for the critic's own learning rate, :class:`NoiseDecay`,
:class:`EpisodeBudget`) and writes the actor file and ``ddpg_training.json`` into its folder;
every ``eval_every`` episodes the actor is exported to plain arrays (:func:`actor_layers`,
:func:`actor_document`) and scored offline on VALIDATION_WINDS (training seeds >= 1000) by
:func:`validation_score`; the best one is the result. Efficiencies are E_elec / E_star. An
actor whose layers are not Linear/ReLU raises ValueError. The mapping and every choice the paper
leaves open: docs/ddpg.md "The paper's hyper-parameters in SB3"."""

from __future__ import annotations

import json
import platform
import sys
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import gymnasium
import numpy as np
import torch

from controller.ddpg.actor import ACTOR_POLICY, OBS_OFFSET, OBS_SCALE, layers_policy
from learner.ddpg.gym_env import ENV_ID, VAWTEnv
from learner.ddpg.settings import VALIDATION_S, VALIDATION_WINDS, DdpgConfig
from learner.progress import progress_bar
from learner.sim.simulator import Scenario
from plant_emulator.plant import NumericalFailure

warnings.filterwarnings("ignore", module="stable_baselines3")  # noqa: E402 (its import chatter)
from stable_baselines3 import DDPG  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise  # noqa: E402
from stable_baselines3.common.utils import update_learning_rate  # noqa: E402

VALIDATION_NOISE_SEED = 101
VALIDATION_REFERENCE = "mppt1"
_REFERENCE: dict = {}


class PaperDDPG(DDPG):
    """SB3's DDPG with the paper's two learning rates: the schedule drives the actor's, the
    critic keeps ``critic_lr``."""

    critic_lr: float = 1e-4

    def _update_learning_rate(self, optimizers) -> None:
        rate = self.lr_schedule(self._current_progress_remaining)
        self.logger.record("train/learning_rate", rate)
        update_learning_rate(self.actor.optimizer, rate)
        update_learning_rate(self.critic.optimizer, self.critic_lr)


class NoiseDecay(BaseCallback):
    """MATLAB's variance decay: after every env step sigma *= 1 - decay, kept >= ``floor``."""

    def __init__(self, noise: OrnsteinUhlenbeckActionNoise, decay: float, floor: float = 0.0):
        super().__init__()
        self.noise, self.factor, self.floor = noise, 1.0 - decay, floor

    def _on_step(self) -> bool:
        self.noise._sigma = np.maximum(self.noise._sigma * self.factor, self.floor)
        return True


class EpisodeBudget(BaseCallback):
    """Counts episodes, stops ``learn`` after ``episodes``, keeps the best actor of the
    validation runs and each episode's figures; a tqdm bar (episodes, env steps/s, ETA)."""

    def __init__(self, cfg: DdpgConfig, noise: OrnsteinUhlenbeckActionNoise):
        super().__init__()
        self.cfg, self.noise = cfg, noise
        self.episodes = 0
        self.history: list[dict] = []
        self.validations: list[dict] = []
        self.best: tuple[float, list] | None = None
        self.t0 = time.perf_counter()
        self.bar = (progress_bar(total=cfg.episodes, desc="train ddpg", unit="ep",
                                 mininterval=0.5) if cfg.progress else None)
        self._return = 0.0

    def _on_step(self) -> bool:
        self._return += float(self.locals["rewards"][0])
        if not self.locals["dones"][0]:
            return True
        self.episodes += 1
        info = self.locals["infos"][0]
        m = info.get("metrics", {})
        self.history.append({"episode": self.episodes, "return": self._return,
                             "steps": self.num_timesteps,
                             "efficiency_elec": m.get("efficiency_elec"),
                             "duration_s": m.get("duration_s"), "faults": m.get("faults"),
                             "sigma": float(self.noise._sigma[0])})
        self._return = 0.0
        if self.episodes % self.cfg.eval_every == 0 or self.episodes == self.cfg.episodes:
            self.validate()
        if self.bar is not None:
            rate = self.num_timesteps / (time.perf_counter() - self.t0)
            best = self.best[0] if self.best else float("nan")
            self.bar.set_postfix_str(f"{rate:.0f} steps/s, eff {m.get('efficiency_elec', 0):.3f}"
                                     f", best val {best:.4f}", refresh=False)
            self.bar.update(1)
        return self.episodes < self.cfg.episodes

    def validate(self) -> None:
        layers = actor_layers(self.model)
        score, effs = validation_score(layers, self.cfg.cut_in_rad_s,
                                       self.training_env.envs[0].unwrapped.scale,
                                       self.cfg.validation_winds, self.cfg.validation_s,
                                       self.cfg.cut_full_rad_s)
        self.validations.append({"episode": self.episodes, "steps": self.num_timesteps,
                                 "score": score, "efficiency_elec": effs,
                                 "layers": [[w.tolist(), b.tolist()] for w, b in layers]})
        if self.best is None or score > self.best[0]:
            self.best = (score, layers, self.episodes, self.num_timesteps)

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


def actor_layers(model: DDPG) -> list[tuple[np.ndarray, np.ndarray]]:
    """The actor's Linear layers as float64 arrays [(W_l, b_l), ...] (ReLU between, tanh out)."""
    mu = model.actor.mu
    kinds = [type(m).__name__ for m in mu]
    want = ["Linear", "ReLU"] * (len(kinds) // 2) + ["Linear", "Tanh"]
    if kinds != want[-len(kinds):] or kinds[-2:] != ["Linear", "Tanh"]:
        raise ValueError(f"unexpected actor layers {kinds}")
    return [(m.weight.detach().cpu().numpy().astype(float).copy(),
             m.bias.detach().cpu().numpy().astype(float).copy())
            for m in mu if isinstance(m, torch.nn.Linear)]


def _efficiency(policy, wind: str, seconds: float) -> float:
    """efficiency_elec of one validation run; a run the simulator refuses as a numerical
    failure (its energy balance does not close, e.g. an actor chattering at 10 ms in a falling
    wind) counts as 0, so a bad checkpoint loses the selection instead of ending the campaign."""
    try:
        return Scenario(wind, seconds, seed=VALIDATION_NOISE_SEED).run(policy).metrics[
            "efficiency_elec"]
    except NumericalFailure:
        return 0.0


def _efficiencies(policy, winds, seconds: float) -> list[float]:
    return [_efficiency(policy, w, seconds) for w in winds]


def validation_score(layers, cut_in_rad_s: float = 0.0, scale: np.ndarray = OBS_SCALE,
                     winds=VALIDATION_WINDS, seconds: float = VALIDATION_S,
                     cut_full_rad_s: float | None = None) -> tuple[float, list[float]]:
    """(score, efficiency_elec per wind) of the actor on the validation winds (offline
    simulator, numba actor, from 1 rad/s): the score is the worst margin over mppt1,
    min_w (efficiency_elec - mppt1's), since the actor has to beat mppt1 on every wind."""
    key = (tuple(winds), seconds)
    if key not in _REFERENCE:
        _REFERENCE[key] = _efficiencies(VALIDATION_REFERENCE, winds, seconds)
    effs = _efficiencies(layers_policy(layers, scale=scale, cut_in_rad_s=cut_in_rad_s,
                                       cut_full_rad_s=cut_full_rad_s), winds, seconds)
    return float(min(np.subtract(effs, _REFERENCE[key]))), effs


def actor_document(layers, provenance: dict, scale: np.ndarray = OBS_SCALE) -> dict:
    """An actor file's JSON document (controller/ddpg/actor.py format) with its provenance."""
    return {"policy": ACTOR_POLICY, "version": 1,
            "obs_offset": [float(x) for x in OBS_OFFSET],
            "obs_scale": [float(x) for x in scale],
            "hidden_activation": "relu", "output_activation": "tanh",
            "action": "I_L_ref = g (a + 1) / 2 * I_max, g = 0 below cut_in_rad_s (measured "
                      "omega_r), ramped to 1 at cut_full_rad_s",
            "layers": [{"weight": w.tolist(), "bias": b.tolist()} for w, b in layers],
            **provenance}


def make_model(cfg: DdpgConfig, env) -> tuple[PaperDDPG, OrnsteinUhlenbeckActionNoise]:
    """SB3's DDPG with the paper's hyper-parameters (docs/ddpg.md) on ``env``."""
    noise = OrnsteinUhlenbeckActionNoise(mean=np.zeros(1), sigma=np.full(1, cfg.noise_sigma),
                                         theta=cfg.noise_theta, dt=0.01)
    model = PaperDDPG("MlpPolicy", env, learning_rate=cfg.actor_lr, gamma=cfg.gamma,
                      batch_size=cfg.batch_size, buffer_size=cfg.buffer_size, tau=cfg.tau,
                      learning_starts=cfg.learning_starts, train_freq=1, gradient_steps=1,
                      n_steps=cfg.n_steps,
                      action_noise=noise, seed=cfg.seed, device="cpu", verbose=0,
                      policy_kwargs={"net_arch": list(cfg.net_arch)})
    model.critic_lr = cfg.critic_lr
    update_learning_rate(model.critic.optimizer, cfg.critic_lr)
    return model, noise


def train_ddpg(cfg: DdpgConfig, out_dir: Path) -> dict:
    """Train, write ``ddpg_actor.json`` (the selected actor with its provenance) and
    ``ddpg_training.json`` (per-episode figures, validations) into ``out_dir``; return the
    actor's document."""
    torch.set_num_threads(1)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = gymnasium.make(ENV_ID, reward=cfg.reward, duration_s=cfg.episode_s,
                         count_ke=cfg.count_ke, omega0_range=cfg.omega0_range,
                         cut_in_rad_s=cfg.cut_in_rad_s, inputs=cfg.inputs,
                         cut_full_rad_s=cfg.cut_full_rad_s)
    env.reset(seed=cfg.seed)
    env.action_space.seed(cfg.seed)
    model, noise = make_model(cfg, env)
    n_ticks = round(cfg.episode_s / VAWTEnv().plant.dt_control_s)
    budget = EpisodeBudget(cfg, noise)
    t0 = time.perf_counter()
    model.learn(total_timesteps=2 * cfg.episodes * n_ticks,
                callback=[NoiseDecay(noise, cfg.noise_decay, cfg.noise_min), budget])
    wall = time.perf_counter() - t0
    score, layers, episode, steps = budget.best
    provenance = {
        "algo": "ddpg (stable-baselines3)", "command": cfg.command, "seed": cfg.seed,
        "episodes": budget.episodes, "episode_s": cfg.episode_s,
        "env_steps": int(model.num_timesteps), "wall_s": wall,
        "env_steps_per_s": model.num_timesteps / wall,
        "selected_episode": episode, "selected_env_steps": steps,
        "validation_score": score,
        "validation": {"winds": list(cfg.validation_winds), "duration_s": cfg.validation_s,
                       "noise_seed": VALIDATION_NOISE_SEED,
                       "metric": f"min over the winds of efficiency_elec - "
                                 f"{VALIDATION_REFERENCE}'s"},
        "training_winds": "a new wind per episode: dryden:seed=S or kaimal:mean=6..9,"
                          "ti=0.15..0.35,seed=S, S >= 1000 (learner/ddpg/gym_env.py training_wind)",
        "omega0_range": cfg.omega0_range,
        "reward": cfg.reward, "count_ke": cfg.count_ke,
        "hyperparameters": {k: v for k, v in asdict(cfg).items()
                            if k not in ("progress", "command", "extra", "validation_winds")},
        "versions": {"stable_baselines3": _version("stable_baselines3"),
                     "torch": torch.__version__, "gymnasium": gymnasium.__version__,
                     "python": platform.python_version()},
        **cfg.extra,
    }
    guard = {"cut_in_rad_s": cfg.cut_in_rad_s}
    if cfg.cut_full_rad_s is not None:
        guard["cut_full_rad_s"] = cfg.cut_full_rad_s
    doc = actor_document(layers, {**guard, "inputs": cfg.inputs, **provenance},
                         env.unwrapped.scale)
    (out_dir / "ddpg_actor.json").write_text(json.dumps(doc) + "\n")
    (out_dir / "ddpg_training.json").write_text(json.dumps(
        {"history": budget.history, "validations": budget.validations, **provenance},
        indent=1) + "\n")
    env.close()
    return doc


def _version(module: str) -> str:
    return getattr(sys.modules.get(module), "__version__", "?")
