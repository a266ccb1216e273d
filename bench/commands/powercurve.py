"""`bench powercurve`: IEC 61400-12-1's method of bins and AEP from bench logs, or offline from a
sweep of NTM winds (learner/powercurve/; docs/power-curve.md).

    bench powercurve --log FILE.mcap [--log ...] --out DIR [rules]
    bench powercurve --controller SPEC [--class I|II|III|IV] [--hours H] [--processes N]
                     --out DIR [rules]
    rules: [--average-s S] [--bin-width M] [--min-count N] [--upper M] [--cut-out M]
           [--skip-s S] [--vave V ...]

Writes DIR/powercurve.csv, powercurve.json, powercurve.md and powercurve.png, and prints the
AEP per class. Bad input: one line, exit status 2, nothing written.
"""

from __future__ import annotations

import math

from bench.commands.common import Output, positive_int, positive_number, writing

CLASS_NAMES = ("I", "II", "III", "IV")


def _non_negative(text: str) -> float:
    import argparse

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number (s)") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 s, got {text}")
    return value


def add_subparser(subparsers) -> None:
    import argparse

    p = subparsers.add_parser("powercurve", help="measured power curve and AEP (IEC 61400-12-1)",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--log", action="append", default=[], metavar="FILE.mcap",
                   help="a bench log (repeatable; rotated parts are found by themselves)")
    p.add_argument("--controller", help="build the curve offline from NTM winds instead")
    p.add_argument("--class", dest="wind_class", choices=CLASS_NAMES, default=None,
                   help="the NTM winds' class of the offline sweep (default II)")
    p.add_argument("--hours", type=positive_number("simulated hours"), default=None,
                   help="simulated hours of the offline sweep (default 12.5: 3 seeds per speed)")
    p.add_argument("--processes", type=positive_int, default=1)
    p.add_argument("--out", required=True)
    p.add_argument("--average-s", type=positive_number("s"), default=60.0,
                   help="averaging period [s] (61400-12-1 annex H, small turbines: 60)")
    p.add_argument("--bin-width", type=positive_number("m/s"), default=0.5)
    p.add_argument("--min-count", type=positive_int, default=10,
                   help="averages a bin needs to be complete")
    p.add_argument("--upper", type=positive_number("m/s"), default=14.0,
                   help="the database is complete when every bin up to this speed is")
    p.add_argument("--cut-out", type=positive_number("m/s"), default=25.0,
                   help="the extrapolated AEP holds the last complete bin's power to here")
    p.add_argument("--skip-s", type=_non_negative, default=60.0,
                   help="left out at the start of every run [s] (the rotor's spin-up)")
    p.add_argument("--vave", type=positive_number("m/s"), action="append", default=[],
                   help="an extra annual mean wind for the AEP (repeatable)")
    p.set_defaults(func=run)


def run(args) -> int:
    import time
    from pathlib import Path

    from dbc.errors import SpecError
    from learner.powercurve.bins import BinSettings
    from learner.powercurve.report import FILES, measure, write
    from learner.powercurve.sources import DEFAULT_HOURS, log_runs, sweep_hours, sweep_runs

    if bool(args.log) == bool(args.controller):
        raise SpecError("give --log FILE.mcap (bench logs) or --controller SPEC (offline), "
                        "not both" if args.log else "give --log FILE.mcap or --controller SPEC")
    if args.log and (args.wind_class or args.hours):
        raise SpecError("--class and --hours belong to --controller (the offline sweep)")
    settings = BinSettings(average_s=args.average_s, skip_s=args.skip_s,
                           bin_width_m_s=args.bin_width, min_count=args.min_count,
                           upper_m_s=args.upper, cut_out_m_s=args.cut_out)
    start = time.perf_counter()
    with writing([Output("--out", args.out, "dir", writes=FILES)], inputs=args.log):
        if args.log:
            runs = log_runs(args.log)
            source = {"what": f"{len(runs)} bench log(s)", "logs": [r.name for r in runs]}
        else:
            cls = args.wind_class or "II"
            runs = sweep_runs(args.controller, cls, args.hours or DEFAULT_HOURS,
                              processes=args.processes)
            source = {"what": f"{args.controller}, offline, NTM class {cls}",
                      "controller": args.controller, "wind_class": cls,
                      "runs": len(runs), "simulated_h": sweep_hours(runs)}
        result = measure(runs, settings, source, tuple(args.vave))
        result["source"]["wall_s"] = time.perf_counter() - start
        write(Path(args.out), result)
    for name, a in result["aep"].items():
        label = name if name.startswith("V_ave") else f"{name} (V_ave {a['v_ave_m_s']:g} m/s)"
        print(f"{label}: AEP measured {a['measured_kWh']:.1f} kWh"
              f"{' (incomplete)' if a['measured_incomplete'] else ''}, extrapolated "
              f"{a['extrapolated_kWh']:.1f} kWh; ceiling {a['ceiling_measured_kWh']:.1f} kWh")
    print(f"database complete to {args.upper:g} m/s: "
          f"{'yes' if result['database_complete'] else 'no: ' + result['database_reason']}")
    print(f"report: {Path(args.out) / 'powercurve.md'} ({result['source']['wall_s']:.1f} s)")
    return 0
