"""Whether an identified twin is identified: the rules a relearning refuses a twin by.

:func:`identification_problems` returns what is wrong with a :class:`learner.twin.twin.Twin`
(empty: identified): a knob at its range limit (KNOB_RANGES: the fit stopped at the bound, not at
an optimum), a knob's standard error above its :data:`SE_LIMITS` (in the knob's unit, a factor
on nominal: 25 %, friction 100 %), or logs that disagree: with two or more runs, each run is fitted alone
(:func:`per_run_fits`: the pooled fit's knobs as start, bounded least squares on that run's
segments, no SIMEX) and two runs whose knob differs by more than :data:`AGREE_K` combined standard
errors are of two different turbines. The limits and why: docs/learning.md "When the twin is not
identified"."""

from __future__ import annotations

import math

import numpy as np

from learner.logs.logwindows import LoggedRun, Window
from learner.twin.fit_data import SEGMENT_S, fit_data
from learner.twin.identify import _least_squares, _restart_segments, _standard_errors
from learner.twin.twin import KNOBS, Twin
from plant_emulator.params import KNOB_RANGES, PlantParams

SE_LIMIT = 0.25        # a knob's SE above this (25 % of nominal) says the logs do not fix it
# friction, the least identifiable knob (SE ~3 % from 30 min where the others get 0.2-0.8 %),
# only when its SE exceeds the nominal friction itself: the logs cannot tell it from none
SE_LIMITS = {k: (1.0 if k == "friction" else SE_LIMIT) for k in KNOBS}
AGREE_K = 5.0          # two runs disagree when a knob differs by more than this many SEs
MIN_RUN_SEGMENTS = 4   # a run with fewer fitted segments is not compared


def per_run_fits(runs: list[LoggedRun], windows: list[Window], twin: Twin,
                 segment_s: float = SEGMENT_S, base: PlantParams | None = None) -> list[dict]:
    """Each run fitted alone from the twin's knobs: [{run, name, knobs, se, segments}], runs
    with fewer than MIN_RUN_SEGMENTS segments left out; [] for a single run."""
    base = base or PlantParams()
    if len({w.run for w in windows}) < 2:
        return []
    lo = np.array([KNOB_RANGES[k][0] for k in KNOBS])
    hi = np.array([KNOB_RANGES[k][1] for k in KNOBS])
    x0 = np.clip([twin.knobs[k] for k in KNOBS], lo, hi).astype(float)
    fits = []
    for r in sorted({w.run for w in windows}):
        own = [w for w in windows if w.run == r]
        data = fit_data(runs, own, segment_s, base, x0[KNOBS.index("tsr_scale")])
        if data.n_segments < MIN_RUN_SEGMENTS:
            continue
        _restart_segments(data, x0, base)
        sol = _least_squares(data, x0, base, lo, hi)
        se_iid, se_cl, _, _ = _standard_errors(data, len(own), sol.fun, sol.jac)
        fits.append({"run": r, "name": runs[r].name, "segments": data.n_segments,
                     "knobs": dict(zip(KNOBS, sol.x.tolist())),
                     "se": dict(zip(KNOBS, np.maximum(se_iid, se_cl).tolist()))})
    return fits


def identification_problems(twin: Twin, fits: list[dict]) -> list[str]:
    """What makes ``twin`` not identified (module docstring), each a short phrase."""
    problems = []
    for k in KNOBS:
        lo, hi = KNOB_RANGES[k]
        v = twin.knobs[k]
        if v <= lo + 1e-9 or v >= hi - 1e-9:
            problems.append(f"{k} {v:.4g} at its range limit {lo if v <= lo + 1e-9 else hi:g}")
    for k in KNOBS:
        if not twin.se[k] <= SE_LIMITS[k]:
            problems.append(f"{k} SE {twin.se[k]:.1%} above {SE_LIMITS[k]:.0%}")
    worst = None
    for i, a in enumerate(fits):
        for b in fits[i + 1:]:
            for k in KNOBS:
                z = abs(a["knobs"][k] - b["knobs"][k]) / math.hypot(a["se"][k], b["se"][k])
                if z > AGREE_K and (worst is None or z > worst[0]):
                    worst = (z, k, a, b)
    if worst is not None:
        z, k, a, b = worst
        problems.append(f"the logs disagree: {k} {a['knobs'][k]:.4g} from {a['name']} against "
                        f"{b['knobs'][k]:.4g} from {b['name']} ({z:.0f} SE apart, more than "
                        f"{AGREE_K:g}): logs of two different turbines?")
    return problems
