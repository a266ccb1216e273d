"""`bench relearn`: re-train a theta on the winds of logged runs (field adaptation).

Cuts the logs (`bench run --log`, rotated parts included) into windows of --window S seconds of
simulated time, skips windows with missing ticks, safe-law or protection, identifies the twin
from those windows (--twin identify, the default; nominal: the learner's own model; TWIN.json: a
saved twin), runs --chains RL-MCMC chains from the input theta on the logged winds (sensor noise
removed) rolling out the twin, and writes OUT.json (version + 1) only if it scores at least as
well as the input on those windows and that twin; otherwise OUT holds the input's values, with
a note. The twin goes beside OUT (OUT's name + ".twin.json"); the report scores the nominal kw2
and kw2 on the twin beside the thetas. Report (JSON, PNGs, chains) in DIR, default OUT's name +
".report". --engine ray runs the chains as Ray tasks (docs/fleet.md); the theta is the same.
Options: docs/cli.md "bench relearn"; decisions: docs/learning.md "Decisions"."""

from __future__ import annotations

import argparse

from bench.commands.common import Output, positive_int, seed_number, writing
from bench.commands.engines import engine_from_args
from bench.commands.options import (
    RELEARN_SETTINGS,
    SettingsDefault,
    add_engine_args,
    add_relearn_args,
)

REPORT_FILES = ("report.json", "chains.npz", "trace.png", "windows.png")  # learner/relearn/relearn.py
REASONS = {"missing_ticks": "missing ticks", "safe_law_ticks": "safe law",
           "protection_ticks": "protection", "fault_latched": "a fault latched"}


def _default(field: str) -> SettingsDefault:
    """The default of RelearnConfig's ``field`` (read when used: it lives in learner/)."""
    return SettingsDefault(RELEARN_SETTINGS, field)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("relearn", help="re-train a theta on logged MCAP windows",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--log", action="append", required=True, metavar="FILE.mcap",
                   help="a recorder log (repeatable); its rotated parts are found by themselves")
    p.add_argument("--theta", required=True, metavar="IN.json|rlmcmc",
                   help="the running theta: a theta file, or rlmcmc (the shipped one)")
    p.add_argument("--out", required=True, metavar="OUT.json", help="the new theta file")
    add_relearn_args(p)
    p.add_argument("--seed", type=seed_number, default=_default("seed"),
                   help="the chains' seed (default %(default)s)")
    p.add_argument("--reward", choices=["energy", "paper"], default=_default("reward"),
                   help="energy (the shipped thetas' reward) or paper (default %(default)s)")
    p.add_argument("--q", type=float, default=None,
                   help="reward weight (default 2000 energy, 1e5 paper)")
    p.add_argument("--step", type=float, default=_default("step"),
                   help="proposal sd per parameter (default %(default)s, as stage 3)")
    p.add_argument("--adaptive", action="store_true",
                   help="Robbins-Monro proposal scaling to 0.234 acceptance (not the paper's)")
    p.add_argument("--noise", choices=["on", "off"], default="on",
                   help="sensor noise in the training rollouts (default on)")
    p.add_argument("--twin", default=_default("twin"), metavar="identify|nominal|TWIN.json",
                   help="the plant the learner rolls out: identify the twin from the logs "
                        "(default), the nominal model, or a saved twin file")
    p.add_argument("--plant", default="", metavar="K=V,...",
                   help="with --twin nominal: the learner's plant model (default nominal; "
                        "never read from the logs)")
    p.add_argument("--smoothing", choices=["spectral", "wiener", "none"],
                   default=_default("smoothing"),
                   help="how the anemometer noise is removed from the logged wind (default "
                        "%(default)s)")
    p.add_argument("--report", default=None, metavar="DIR",
                   help="report directory (default OUT without .json + .report)")
    p.add_argument("--allow-evaluation-winds", action="store_true",
                   help="accept logs of random winds with seeds < 1000 (reserved for evaluation)")
    p.add_argument("--accept-unidentified-twin", action="store_true",
                   help="relearn on an identified twin even when it is not identified (a knob "
                        "at its range limit, an SE above its limit, logs that disagree)")
    p.add_argument("--processes", type=positive_int, default=None)
    add_engine_args(p, workers=False)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(func=run)


def _command(args: argparse.Namespace) -> str:
    """The full command line of this run, defaults included (provenance)."""
    import shlex

    parts = ["bench", "relearn"]
    for log in args.log:
        parts += ["--log", log]
    parts += ["--theta", args.theta, "--out", args.out, "--window", f"{args.window:g}",
              "--iterations", str(args.iterations), "--chains", str(args.chains),
              "--seed", str(args.seed), "--reward", args.reward, "--step", f"{args.step:g}",
              "--noise", args.noise, "--twin", args.twin, "--smoothing", args.smoothing]
    for name in ("q", "plant", "max_windows", "report", "processes", "ray_address"):
        value = getattr(args, name)
        if value not in (None, ""):
            parts += [f"--{name.replace('_', '-')}", str(value)]
    if args.engine != "local":
        parts += ["--engine", args.engine]
    for flag in ("adaptive", "allow_evaluation_winds", "accept_unidentified_twin"):
        if getattr(args, flag):
            parts.append(f"--{flag.replace('_', '-')}")
    return shlex.join(parts)


def _inputs(args: argparse.Namespace) -> list:
    """What relearn reads: every log with its rotated parts, and the input theta file."""
    from controller.thetas import shipped_theta_path
    from dbc.errors import SpecError
    from dbc.mcap_format import rotated_files

    files = [f for log in args.log for f in [log, *rotated_files(log)]]
    if args.twin not in ("identify", "nominal"):
        files.append(args.twin)
    if args.theta != "rlmcmc":
        return files + [args.theta]
    try:
        return files + [shipped_theta_path()]
    except SpecError:
        return files  # no shipped theta: relearn says so


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from collections import Counter

    from learner.engine.engine import using
    from learner.relearn.relearn import RelearnConfig, relearn

    cfg = RelearnConfig(  # bad settings: SpecError naming the field (the CLI writes the flag)
        logs=args.log, theta=args.theta, out=args.out, window_s=args.window,
        iterations=args.iterations, chains=args.chains, seed=args.seed, reward=args.reward,
        q=args.q, step=args.step, adaptive=args.adaptive, noise=args.noise == "on",
        plant=args.plant, twin=args.twin, smoothing=args.smoothing, max_windows=args.max_windows,
        report=args.report, allow_evaluation_winds=args.allow_evaluation_winds,
        accept_unidentified_twin=args.accept_unidentified_twin, processes=args.processes, progress=not args.no_progress, command=_command(args))
    outputs = [Output("--out", cfg.out), Output("--report", cfg.report_dir, "dir",
                                                 writes=REPORT_FILES),
               Output("--out's twin", cfg.twin_out)]
    # no output may be a log or the input theta
    with writing(outputs, _inputs(args)), engine_from_args(args, args.processes) as engine, \
            using(engine):
        report = relearn(cfg)
    for text in report["warnings"]:
        sys.stderr.write(f"bench relearn: warning: {text}\n")
    if args.json:
        sys.stdout.write(json.dumps(report) + "\n")
        return 0
    g = report["guard"]
    gain = g["energy_gain_candidate"]
    why = Counter(reason for r in report["runs"] for s in r["windows_skipped"]
                  for reason in s["reasons"])
    print(f"relearn: {len(report['runs'])} run(s), {report['windows_used']} window(s) of "
          f"{cfg.window_s:g} s used, {report['windows_skipped']} skipped"
          + (" (windows with " + ", ".join(f"{REASONS[k]}: {v}" for k, v in sorted(why.items()))
             + ")" if why else ""))
    print(f"relearn: log J on the windows {g['log_J_input']:.6g} -> {g['log_J_candidate']:.6g}"
          + (f" (energy {gain:+.3%})" if gain is not None else "")
          + ", acceptance " + " ".join(f"{a:.2f}" for a in report["diagnostics"]["acceptance"]))
    info = report["twin_info"]
    if info["mode"] == "nominal":
        print(f"relearn: plant model nominal{' with ' + info['plant'] if info['plant'] else ''}"
              " (--twin nominal)")
    else:
        print(f"relearn: twin ({info['source']}): "
              + ", ".join(f"{k} {v:.4g} +- {info['se'][k]:.2g}" for k, v in info["knobs"].items())
              + f"; written to {info['file']}")
    r = report["rivals"]
    print("relearn: energy on the windows vs nominal kw2: "
          + ", ".join(f"{name} {e['vs_kw2']:.4f}" for name, e in r.items()
                      if e["vs_kw2"] is not None))
    verdict = "candidate written" if g["passed"] else "guard: kept the input theta's values"
    print(f"relearn: {verdict}; {report['output']['theta']} version "
          f"{report['output']['version']} (from {report['input']['version']}); report "
          f"{cfg.report_dir}")
    return 0
