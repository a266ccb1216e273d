"""`bench main`: the README's main job (`make run`).

Compares the controllers on the paper's realistic (Dryden) wind: prints a summary table and
writes summary.json, summary.md and a time-response PNG into --out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("main", help="the README's main job: compare controllers",
                                   description=__doc__)
    parser.add_argument("--out", default="out/main", help="output folder (default out/main)")
    parser.add_argument("--wind", default="dryden:seed=1", help="wind spec (default dryden:seed=1)")
    parser.add_argument("--duration", type=float, default=600.0, help="seconds (default 600)")
    parser.add_argument("--seed", type=int, default=1, help="sensor-noise seed")
    parser.set_defaults(func=run)


def controllers() -> list[str]:
    """rlmcmc when a trained theta is shipped, then the baselines and the oracle."""
    from controller.policies import shipped_theta_path
    from plant_emulator.errors import SpecError

    try:
        shipped_theta_path()
        learned = ["rlmcmc"]
    except SpecError:
        learned = []
    return learned + ["kw2", "mppt1", "mppt2", "oracle"]


def summary_table(rows: dict[str, dict]) -> str:
    oracle = rows.get("oracle")
    head = "| controller | E_elec [J] | eff_aero | eff_elec | vs oracle (E_elec+KE) | faults |"
    lines = [head, "|---|---:|---:|---:|---:|---|"]
    for name, m in rows.items():
        ratio = ""
        if oracle:
            ratio = (f"{(m['energy_elec_J'] + m['ke_end_J']) / (oracle['energy_elec_J'] + oracle['ke_end_J']):.4f}")
        lines.append(f"| {name} | {m['energy_elec_J']:.0f} | {m['efficiency_aero']:.4f} | "
                     f"{m['efficiency_elec']:.4f} | {ratio} | {','.join(m['faults']) or '-'} |")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from bench.plots import time_response
    from bench.simulator import Scenario
    from plant_emulator.params import PlantParams

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plant = PlantParams()
    scenario = Scenario(args.wind, args.duration, plant, seed=args.seed)
    runs = {}
    for name in tqdm(controllers(), desc="controllers", unit="run", file=sys.stderr):
        runs[name] = scenario.run(name, record=True)
    rows = {name: r.metrics for name, r in runs.items()}
    table = summary_table(rows)
    png = time_response({k: v for k, v in runs.items() if k != "mppt2"}, plant,
                        out / "response.png", title=f"{args.wind}, {args.duration:g} s")
    (out / "summary.json").write_text(json.dumps(
        {"wind": args.wind, "duration_s": args.duration, "seed": args.seed, "runs": rows},
        indent=2, default=float))
    (out / "summary.md").write_text(f"# {args.wind}, {args.duration:g} s, noise seed "
                                    f"{args.seed}\n\n{table}\n\n![response](response.png)\n")
    print(table)
    print(f"\nwrote {out / 'summary.md'}, {out / 'summary.json'}, {png}")
    return 0
