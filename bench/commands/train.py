"""`bench train`: the RL-MCMC training stages (pseudo-marginal MH over the RBF policy weights),
or with --algo ddpg the paper's DDPG baseline (stable-baselines3 on the VAWT-v0 env).

Stage 1: step 8 m/s, 150 s, from theta_S0. Stage 2: sine 10 + 2 sin(0.2 t), 150 s, from theta_S1
(this run's, else --init, else DIR/theta_S1.json, else the shipped one). Stage 3: site adaptation
from theta_S2 on training winds (Dryden and Kaimal seeds >= 1000). Stage 4: capturing the gusts,
the rich RBF with the energy reward on gusty training winds, from the rich RBF fitted to the causal
MPC's law (DIR/imitation_S4.json and .png). Writes DIR/theta_S<k>.json, chains_S<k>.npz,
diagnostics_S<k>.json and trace_S<k>.png; --ship also copies the theta files to
controller/data/ (what `--controller rlmcmc` uses). --algo ddpg writes DIR/ddpg_actor.json and
ddpg_training.json; --ship copies the actor to controller/data/ (`--controller ddpg`); docs/ddpg.md.
--engine ray runs the MH chains as Ray tasks (docs/fleet.md); the thetas are the same.
Options: docs/cli.md "bench train"."""

from __future__ import annotations

import argparse

from bench.commands.common import (
    Output,
    positive_int,
    positive_seconds,
    seed_number,
    spec_files,
    writing,
)
from bench.commands.engines import engine_from_args
from bench.commands.extras import needs_extra
from bench.commands.options import add_engine_args, show_default

STAGE_FILES = ("theta_S{k}.json", "chains_S{k}.npz", "diagnostics_S{k}.json", "trace_S{k}.png")
STAGES_ALL = (1, 2, 3)  # --stage all: the paper's stages and site adaptation
DDPG_FILES = ("ddpg_actor.json", "ddpg_training.json")
ALGOS = ("rlmcmc", "ddpg")
# options of the RL-MCMC stages only (None unless given): refused with --algo ddpg
RLMCMC_ONLY = ("stage", "iterations", "chains", "policy", "q", "step", "wind", "duration",
               "init", "processes")
DDPG_SETTINGS = "learner.ddpg.settings:DdpgConfig"      # torch-free: --help needs no rl extra
TRAIN_SETTINGS = "learner.mh.train_stages:TrainPlan"


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser("train", help="RL-MCMC training stages (S1, S2, S3 site adaptation, "
                              "S4 gusts)",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", choices=ALGOS, default="rlmcmc",
                   help="rlmcmc (default): the MH stages; ddpg: the paper's DDPG baseline")
    p.add_argument("--stage", choices=["1", "2", "3", "4", "all"], default=None,
                   help="RL-MCMC stage(s), required with --algo rlmcmc")
    ddpg = {"episodes": "episodes", "episode_seconds": "episode_s", "noise_min": "noise_min",
            "tau": "tau", "cut_in": "cut_in_rad_s", "n_steps": "n_steps"}
    p.add_argument("--episodes", type=positive_int, default=None,
                   help="--algo ddpg: training episodes (default %(settings)s, the paper's)")
    p.add_argument("--episode-seconds", type=positive_seconds, default=None,
                   help="--algo ddpg: episode length [s] (default %(settings)s)")
    p.add_argument("--noise-min", type=float, default=None,
                   help="--algo ddpg: floor of the decaying OU sigma (MATLAB's VarianceMin, "
                        "default %(settings)s)")
    p.add_argument("--tau", type=float, default=None,
                   help="--algo ddpg: target smoothing factor (default %(settings)s, MATLAB's)")
    p.add_argument("--cut-in", type=float, default=None, metavar="W",
                   help="--algo ddpg: I_L_ref = 0 below this measured omega_r [rad/s], in "
                        "training and in the actor (default %(settings)s, mppt1's guard; 0: "
                        "none)")
    p.add_argument("--cut-full", type=float, default=None, metavar="W",
                   help="--algo ddpg: the end of the guard's soft start [rad/s]: from --cut-in "
                        "to W the actor's current is scaled by (omega_r - cut_in) / (W - cut_in) "
                        "(default: no ramp)")
    p.add_argument("--inputs", choices=["six", "four"], default=None,
                   help="--algo ddpg: the actor's inputs, the RBFNN's six (default) or four "
                        "(without I_L and V_L)")
    p.add_argument("--n-steps", type=positive_int, default=None,
                   help="--algo ddpg: n-step returns of the critic's target (default "
                        "%(settings)s)")
    for action in p._actions:  # (None: the options of the other algorithm are refused)
        if action.dest in ddpg:
            show_default(action, DDPG_SETTINGS, ddpg[action.dest])
    p.add_argument("--count-ke", action="store_true",
                   help="--algo ddpg, energy reward: count the rotor's kinetic energy change too")
    p.add_argument("--iterations", type=int, default=None,
                   help="MH iterations per chain (default 400 for S1/S2, 300 for S3/S4)")
    # None unless given (TrainPlan's, DdpgConfig's default): settling them at parse time would
    # import learner/ before `--algo ddpg` can say the rl extra is missing
    show_default(p.add_argument("--chains", type=int, default=None,
                                help="parallel chains (default %(settings)s)"),
                 TRAIN_SETTINGS, "chains")
    show_default(p.add_argument("--seed", type=seed_number, default=None,
                                help="the chains' (or DDPG's) seed (default %(settings)s)"),
                 TRAIN_SETTINGS, "seed")
    p.add_argument("--out", default="out/train", help="output directory (default out/train)")
    p.add_argument("--policy", choices=["paper", "rich"], default=None,
                   help="paper: 12 parameters; rich: a weight per node and input (42); default "
                        "paper, rich in stage 4")
    p.add_argument("--reward", choices=["paper", "energy"], default=None,
                   help="default paper (rlmcmc stages 1-3), energy (stage 4, ddpg)")
    p.add_argument("--q", type=float, default=None,
                   help="reward weight (default 1e5 paper, 2000 energy)")
    p.add_argument("--step", type=float, default=None,
                   help="proposal sd per parameter (default 1.0 = the paper's Sigma; 0.5 in "
                        "S3, S4)")
    p.add_argument("--adaptive", action="store_true",
                   help="Robbins-Monro proposal scaling to 0.234 acceptance (not the paper's)")
    p.add_argument("--rehearse", action="store_true",
                   help="stage 2 trains on the sine AND the stage-1 step (not the paper's S2, "
                        "which forgets the low-wind start-up)")
    p.add_argument("--wind", action="append", default=None, metavar="SPEC",
                   help="training wind (repeatable) replacing the stage's default set; random "
                        "winds need seeds >= 1000")
    p.add_argument("--duration", type=positive_seconds, default=None,
                   help="rollout length [s] per wind")
    p.add_argument("--init", default=None, help="theta file to start the first stage from")
    p.add_argument("--noise", choices=["on", "off"], default="on")
    p.add_argument("--processes", type=positive_int, default=None)
    add_engine_args(p, workers=False)
    p.add_argument("--ship", action="store_true", help="copy the theta files to controller/data/")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from dbc.errors import SpecError

    if args.algo == "ddpg":
        return run_ddpg(args)
    for name in ("episodes", "episode_seconds", "count_ke", "noise_min", "tau", "n_steps",
                 "cut_in", "cut_full", "inputs"):
        if getattr(args, name) not in (None, False):
            raise SpecError(f"--{name.replace('_', '-')} is an option of --algo ddpg")
    if args.stage is None:
        raise SpecError("--stage is required with --algo rlmcmc (1, 2, 3, 4 or all)")
    return run_rlmcmc(args)


def run_ddpg(args) -> int:
    """`bench train --algo ddpg`: train, write DIR/ddpg_actor.json (and --ship it)."""
    import shutil
    from pathlib import Path

    from controller.ddpg.actor import SHIPPED_ACTOR
    from dbc.errors import SpecError

    given = [n for n in RLMCMC_ONLY if getattr(args, n) is not None]
    given += ["adaptive"] * args.adaptive
    given += ["rehearse"] * args.rehearse + ["noise"] * (args.noise != "on")
    given += ["engine"] * (args.engine != "local") + ["ray_address"] * bool(args.ray_address)
    if given:
        raise SpecError(f"--{given[0].replace('_', '-')} is an option of --algo rlmcmc, not ddpg")
    with needs_extra("rl", "--algo ddpg"):
        from learner.ddpg.ddpg import DdpgConfig, train_ddpg
    args.seed = DdpgConfig.seed if args.seed is None else args.seed

    out = Path(args.out)
    outputs = [Output("--out", out, "dir", writes=DDPG_FILES)]
    if args.ship:
        outputs.append(Output("--ship", SHIPPED_ACTOR.parent, "dir", writes=DDPG_FILES[:1]))
    given = {"episodes": args.episodes, "episode_s": args.episode_seconds,
             "noise_min": args.noise_min, "tau": args.tau, "n_steps": args.n_steps,
             "inputs": args.inputs, "cut_in_rad_s": args.cut_in, "cut_full_rad_s": args.cut_full}
    # bad settings: SpecError naming the field (DdpgConfig's checks; the CLI writes the flag)
    cfg = DdpgConfig(seed=args.seed, reward=args.reward or "energy", count_ke=args.count_ke,
                     progress=not args.no_progress, command="bench train " + _ddpg_argv(args),
                     **{k: v for k, v in given.items() if v is not None})
    with writing(outputs):
        doc = train_ddpg(cfg, out)
        if args.ship:
            shutil.copyfile(out / DDPG_FILES[0], SHIPPED_ACTOR)
    print(f"ddpg: {doc['episodes']} episodes, {doc['env_steps']} env steps in "
          f"{doc['wall_s']:.0f} s ({doc['env_steps_per_s']:.0f} steps/s); selected episode "
          f"{doc['selected_episode']} (validation: worst margin over mppt1 "
          f"{doc['validation_score']:+.4f})"
          f" -> {out / DDPG_FILES[0]}" + (f", shipped to {SHIPPED_ACTOR}" if args.ship else ""))
    return 0


def _ddpg_argv(args) -> str:
    parts = ["--algo ddpg"]
    if args.episodes is not None:
        parts.append(f"--episodes {args.episodes}")
    if args.episode_seconds is not None:
        parts.append(f"--episode-seconds {args.episode_seconds:g}")
    parts += [f"--seed {args.seed}", f"--out {args.out}"]
    if args.reward is not None:
        parts.append(f"--reward {args.reward}")
    parts += ["--count-ke"] * args.count_ke
    if args.noise_min is not None:
        parts.append(f"--noise-min {args.noise_min:g}")
    if args.tau is not None:
        parts.append(f"--tau {args.tau:g}")
    if args.n_steps is not None:
        parts.append(f"--n-steps {args.n_steps}")
    if args.cut_in is not None:
        parts.append(f"--cut-in {args.cut_in:g}")
    if args.cut_full is not None:
        parts.append(f"--cut-full {args.cut_full:g}")
    if args.inputs is not None:
        parts.append(f"--inputs {args.inputs}")
    return " ".join(parts + ["--ship"] * args.ship)


def run_rlmcmc(args) -> int:
    from pathlib import Path

    from controller.thetas import DATA_DIR, load_theta
    from learner.engine.engine import using
    from learner.mh.train_stages import IMITATION_FILES, TrainPlan, train_stages

    for name in ("chains", "seed"):  # the settings' defaults unless given
        if getattr(args, name) is None:
            setattr(args, name, getattr(TrainPlan, name))
    out = Path(args.out)
    stages = STAGES_ALL if args.stage == "all" else (int(args.stage),)
    # bad MH settings: SpecError naming the field (TrainPlan's checks; the CLI writes the flag)
    plan = TrainPlan(stages, out, iterations=args.iterations, chains=args.chains,
                     seed=args.seed, policy=args.policy, reward=args.reward, q=args.q,
                     step=args.step, adaptive=args.adaptive, rehearse=args.rehearse,
                     winds=args.wind, duration_s=args.duration, noise=args.noise == "on",
                     processes=args.processes, progress=not args.no_progress,
                     command="bench train " + _argv_of(args), init=args.init, ship=args.ship)
    if args.init:
        load_theta(args.init)
    check_rollouts(stages, args)
    names = tuple(name.format(k=k) for k in stages for name in STAGE_FILES)
    thetas = names[::len(STAGE_FILES)]
    names += IMITATION_FILES * (4 in stages and not args.init)
    outputs = [Output("--out", out, "dir", writes=names)]
    if args.ship:
        outputs.append(Output("--ship", DATA_DIR, "dir", writes=thetas))
    with writing(outputs, [args.init, *spec_files(*(args.wind or []))]), \
            engine_from_args(args, args.processes) as engine, using(engine):
        for done in train_stages(plan):
            doc, diag = done.doc, done.diagnostics
            print(f"S{done.stage}: log J {doc['log_J_theta0']:.4g} -> {doc['log_J']:.4g}, "
                  "acceptance " + " ".join(f"{a:.2f}" for a in doc["acceptance_all"])
                  + f", {diag['iterations_per_s']:.1f} it/s, {rhat_text(diag)} -> "
                  + f"{done.theta_path}")
    return 0


def rhat_text(diag: dict) -> str:
    """R-hat as the summary line prints it: "R-hat max 1.02", or n/a with the reason (one chain:
    R-hat compares chains; a chain that never moved) where the diagnostics hold null."""
    rhat = diag.get("rhat_max")
    if rhat is not None:
        return f"R-hat max {rhat:.2f}"
    return "R-hat n/a (one chain)" if diag.get("chains", 0) < 2 else "R-hat n/a (no chain moved)"


def check_rollouts(stages: tuple[int, ...], args) -> None:
    """Every stage's training winds (evaluation seeds refused) built for its rollout length,
    one at a time: bad winds and durations fail here, before the output folder exists."""
    from learner.mh.train import StageConfig, check_training_winds
    from learner.sim.simulator import Scenario
    from plant_emulator.params import PlantParams

    plant = PlantParams.from_knobs(noise=args.noise == "on")
    for stage in stages:
        winds, duration = StageConfig(stage, rehearse=args.rehearse, winds=args.wind,
                                      duration_s=args.duration).training_winds()
        check_training_winds(winds)
        for wind in winds:
            Scenario(wind, duration, plant)


def _argv_of(args) -> str:
    parts = [f"--stage {args.stage}"]
    for name in ("iterations", "chains", "seed", "out", "policy", "reward", "q", "step", "init"):
        v = getattr(args, name)
        if v is not None:
            parts.append(f"--{name} {v}")
    if args.adaptive:
        parts.append("--adaptive")
    if args.rehearse:
        parts.append("--rehearse")
    for w in args.wind or []:
        parts.append(f"--wind {w}")
    if args.duration is not None:
        parts.append(f"--duration {args.duration:g}")
    if args.processes is not None:
        parts.append(f"--processes {args.processes}")
    if args.engine != "local":
        parts.append(f"--engine {args.engine}")
    if args.noise != "on":
        parts.append("--noise off")
    return " ".join(parts)
