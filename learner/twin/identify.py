"""The digital twin: the plant's variation knobs identified from logged runs (field relearning's
plant model; docs/learning.md "Identifying the twin" has the measured accuracy and speed).

:func:`identify` fits inertia, friction, cp_amp and tsr_scale (docs/plant-model.md "Variation
knobs", bounded by KNOB_RANGES) to the logged rotor speed [rad/s] of every window, given the
logged load current [A] and the denoised wind [m/s]: an output-error, multiple-shooting
least-squares fit of :func:`plant_emulator.rotor.rotor_segments` (segments of ``segment_s`` [s]),
corrected for the anemometer noise by SIMEX, with cluster-robust standard errors. It returns a
:class:`learner.twin.twin.Twin` (a TWIN file); the knobs in a log's metadata are never read by the
fit (:func:`learner.twin.twin.logged_truth`). No usable window raises SpecError. The method's
decisions: docs/learning.md "Decisions", "Identifying the twin"."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from scipy.optimize import least_squares

from dbc.errors import SpecError
from learner.logs.logwindows import DT_TICK_S, LoggedRun, Window, cut_windows
from learner.twin.fit_data import (
    MIN_SEGMENT_TICKS,
    SEGMENT_S,
    U_MIN,
    X_MAX,
    FitData,
    fit_data,
    knob_plant,
    simulate,
)
from learner.twin.twin import KNOBS, Twin, library_version, logged_truth
from learner.twin.windnoise import WindPerturber
from plant_emulator.params import KNOB_RANGES, PlantParams

ACCURACY_KNOBS = ("inertia", "cp_amp", "tsr_scale")      # the ones relearning needs most
WINDOW_S = 60.0        # windows cut by identify() when given runs only
XTOL = 1e-6            # least_squares: relative step in the knobs at which the fit stops
MAX_NFEV = 100
ROUNDS = 1             # least_squares rounds, each from the previous one's knobs and starts
PREFIT_EVERY = 4       # the pre-fit uses every 4th window
MIN_PREFIT_SEGMENTS = 20
SIMEX_LAMBDAS = (1.0, 2.0)   # extra anemometer-noise variance, in units of its own sd^2
SIMEX_DRAWS = 2              # noise draws per lambda
SIMEX_STEPS = 1              # Gauss-Newton steps per refit
SIMEX_TAG = 11               # draw b of lambda i uses default_rng([seed, SIMEX_TAG, i, b])


# ---- the identification ---------------------------------------------------------------------


def identify(runs: list[LoggedRun], windows: list[Window] | None = None, *,
             segment_s: float = SEGMENT_S, window_s: float = WINDOW_S,
             smoothing: str = "spectral", base: PlantParams | None = None,
             simex: bool = True, seed: int = 0, command: str = "",
             x0: dict[str, float] | None = None) -> Twin:
    """Identify the twin's knobs from logged runs.

    runs: the LoggedRuns (learner.logs.logwindows.read_run); windows: the windows to fit (each
    Window.run indexes ``runs``, as cut_windows(run, i, ...) numbers them), e.g. the ones a
    relearning already cut, with the ``smoothing`` they were cut with; None: cut every run into
    windows of ``window_s`` with ``smoothing``. segment_s: multiple-shooting segment [s].
    base: the fixed parameters (nominal PlantParams by default); x0: start knobs (nominal).
    simex: correct for the anemometer noise left in the wind (SIMEX, the extra noise seeded
    with ``seed``). command: the command line, for the provenance.
    The runs' metadata knobs are not read except into Twin.truth.
    """
    t0 = time.perf_counter()
    base = base or PlantParams()
    if windows is None:
        windows = [w for i, run in enumerate(runs)
                   for w in cut_windows(run, i, window_s, smoothing).windows]
    if not windows:
        raise SpecError("no usable window in the logs to identify the plant from")
    lo = np.array([KNOB_RANGES[k][0] for k in KNOBS])
    hi = np.array([KNOB_RANGES[k][1] for k in KNOBS])
    start = np.clip([(x0 or {}).get(k, 1.0) for k in KNOBS], lo, hi).astype(float)
    data, sol, nfev, r_start = _fit(runs, windows, segment_s, start, base, lo, hi)
    x_fit, r, jac = sol.x, sol.fun, sol.jac
    se_iid, se_cl, se_win, cov = _standard_errors(data, len(windows), r, jac)
    se = np.maximum(se_iid, se_cl)
    x, se_total, simex_rec = x_fit, se, {"applied": False}
    if simex:
        x, se_total, simex_rec = _simex(data, runs, windows, smoothing, base, x_fit, se, lo, hi,
                                        seed)
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(d, d)
    at_bound = [k for k, v, a, b in zip(KNOBS, x, lo, hi) if v <= a + 1e-9 or v >= b - 1e-9]
    wall = time.perf_counter() - t0
    fit = {"method": "output error, multiple shooting, scipy least_squares trf"
                     + (", SIMEX-corrected for the wind's anemometer noise"
                        if simex_rec["applied"] else ""),
           "segment_s": segment_s, "segments": data.n_segments, "ticks": int(r.size),
           "ticks_left_out": int(data.valid.size - r.size),
           "tick_rule": f"wind >= {U_MIN:g} m/s and omega r / (U tsr_scale) <= {X_MAX:g}, in "
                        f"stretches of >= {MIN_SEGMENT_TICKS * DT_TICK_S:g} s",
           "fitted_s": round(r.size * DT_TICK_S, 2), "smoothing": smoothing,
           "uncorrected": dict(zip(KNOBS, x_fit.tolist())),
           "se_fit": dict(zip(KNOBS, se.tolist())),
           "se_iid": dict(zip(KNOBS, se_iid.tolist())),
           "se_cluster": dict(zip(KNOBS, se_cl.tolist())),
           "se_cluster_window": dict(zip(KNOBS, se_win.tolist())),
           "se_rule": "max(iid, cluster-robust over segments), with the SIMEX extrapolation's "
                      "SE added in quadrature when applied",
           "simex": simex_rec,
           "correlation": {a: {b: float(corr[i, j]) for j, b in enumerate(KNOBS)}
                           for i, a in enumerate(KNOBS)},
           "residual_rms_start_rad_s": float(np.sqrt(np.mean(r_start ** 2))),
           "start": dict(zip(KNOBS, start.tolist())),
           "passes": round(nfev, 2), "status": int(sol.status),
           "message": str(sol.message), "at_bound": at_bound, "wall_s": round(wall, 3),
           "windows": [{"run": w.run, "start_s": round(w.start_s, 2),
                        "duration_s": round(w.duration_s, 2)} for w in windows]}
    provenance = {"logs": [[str(f) for f in run.files] for run in runs], "command": command,
                  "library_version": library_version(),
                  "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    return Twin(dict(zip(KNOBS, x.tolist())), dict(zip(KNOBS, se_total.tolist())),
                float(np.sqrt(np.mean(r ** 2))), len(windows), provenance, logged_truth(runs),
                fit)


def _least_squares(data: FitData, x: np.ndarray, base: PlantParams, lo: np.ndarray,
                   hi: np.ndarray):
    """scipy least_squares (trf, bounded) on the knobs from x, with the kernel's exact
    Jacobian (computed with every residual, handed over when least_squares asks for it)."""
    cache: dict[bytes, np.ndarray] = {}

    def residual(x: np.ndarray) -> np.ndarray:
        _, r, jac = simulate(data, knob_plant(x, base), jacobian=True)
        cache.clear()
        cache[x.tobytes()] = jac[data.valid]
        return r[data.valid]

    def jacobian(x: np.ndarray) -> np.ndarray:
        if x.tobytes() not in cache:
            residual(x)
        return cache[x.tobytes()]

    return least_squares(residual, x, jac=jacobian, bounds=(lo, hi), method="trf", x_scale=1.0,
                         xtol=XTOL, ftol=1e-12, gtol=1e-12, max_nfev=MAX_NFEV)


def _restart_segments(data: FitData, x: np.ndarray, base: PlantParams) -> np.ndarray:
    """Move data's segment start speeds to their fitted values at knobs x; the residual there."""
    omega, r, _ = simulate(data, knob_plant(x, base))
    data.omega_start = np.maximum(omega[data.seg_tick], 0.0)
    return r


def _fit(runs: list[LoggedRun], windows: list[Window], segment_s: float, start: np.ndarray,
         base: PlantParams, lo: np.ndarray, hi: np.ndarray):
    """The output-error fit: (its data, the solution, function evaluations in full-data
    equivalents, the residual at ``start``).

    1. a pre-fit on every PREFIT_EVERY-th window (when there are at least 2 PREFIT_EVERY), from
       ``start``: most of the iterations at a fraction of the cost;
    2. all windows, their segments cut with the pre-fit's tsr_scale (:func:`fit_ticks`) and
       restarted from their fitted start speeds at the pre-fit's knobs (so the projection's
       shift, and with it the term Kaufman's Jacobian leaves out, is ~0: the fit converges to
       the joint optimum of knobs and start speeds), then least_squares, ROUNDS times (each
       round restarting the segments again). Without a pre-fit, a first round from the logged
       start speeds takes its place (restarting at the start knobs, far from the optimum,
       would move the starts to where the wrong model wants them: measured, -3 % in inertia).
    """
    tsr = KNOBS.index("tsr_scale")
    x, nfev, fitted = start, 0.0, False
    if len(windows) >= 2 * PREFIT_EVERY:
        sub = fit_data(runs, windows[::PREFIT_EVERY], segment_s, base, start[tsr])
        if sub.n_segments >= MIN_PREFIT_SEGMENTS:
            sol = _least_squares(sub, x, base, lo, hi)
            x, nfev, fitted = sol.x, sol.nfev / PREFIT_EVERY, True
    data = fit_data(runs, windows, segment_s, base, x[tsr])
    if not data.n_segments:
        raise SpecError("no stretch of the logged windows is fit for the identification (the "
                        f"wind is below {U_MIN:g} m/s or the tip-speed ratio beyond the C_p "
                        "curve's useful range everywhere)")
    r_start = simulate(data, knob_plant(start, base))[1][data.valid]
    for _ in range(ROUNDS if fitted else ROUNDS + 1):
        if fitted:  # from the logged starts until knobs near the optimum are known
            _restart_segments(data, x, base)
        sol = _least_squares(data, x, base, lo, hi)
        x, nfev, fitted = sol.x, nfev + sol.nfev, True
    return data, sol, nfev, r_start


def _clusters(labels: np.ndarray) -> int:
    return int(np.unique(labels).size)


def _standard_errors(data: FitData, n_windows: int, r: np.ndarray, jac: np.ndarray):
    """(iid SE, cluster-robust SE over segments, over windows, the covariance behind the
    reported SE) from the residual r and Jacobian jac at the optimum (valid ticks only)."""
    n_par = jac.shape[1]
    dof = max(r.size - n_par - data.n_segments, 1)
    info_inv = np.linalg.pinv(jac.T @ jac)
    cov_iid = float(r @ r) / dof * info_inv
    segment = data.tick_segment[data.valid]

    def sandwich(cluster: np.ndarray, n: int, g: int) -> np.ndarray:
        """Cluster-robust covariance: n cluster labels, g of them with data."""
        scores = np.zeros((n, n_par))
        np.add.at(scores, cluster, jac * r[:, None])
        return info_inv @ (scores.T @ scores) @ info_inv * (g / max(g - 1, 1))

    cov_cl = sandwich(segment, data.n_segments, data.n_segments)
    cov_win = sandwich(data.seg_window[segment], n_windows, _clusters(data.seg_window))
    se_iid, se_cl, se_win = (np.sqrt(np.maximum(np.diag(c), 0.0))
                             for c in (cov_iid, cov_cl, cov_win))
    return se_iid, se_cl, se_win, (cov_cl if np.all(se_cl >= se_iid) else cov_iid)


def _gauss_newton(data: FitData, x: np.ndarray, base: PlantParams, lo: np.ndarray,
                  hi: np.ndarray, steps: int) -> np.ndarray:
    """``steps`` Gauss-Newton steps on the knobs from x (the refits of SIMEX start at the
    optimum, a few per cent from theirs: two steps converge)."""
    for _ in range(steps):
        _, r, jac = simulate(data, knob_plant(x, base), jacobian=True)
        j, r = jac[data.valid], r[data.valid]
        x = np.clip(x - np.linalg.solve(j.T @ j, j.T @ r), lo, hi)
    return x


def _simex(data: FitData, runs: list[LoggedRun], windows: list[Window], smoothing: str,
           base: PlantParams, x_fit: np.ndarray, se: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           seed: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """Simulation-extrapolation for the anemometer noise in the wind (docs/learning.md).

    Refit (Gauss-Newton from x_fit) with extra noise of variance lam sd^2 on the readings, through
    the windows' own wind filter (learner.twin.windnoise), SIMEX_DRAWS draws per lam in SIMEX_LAMBDAS;
    the slope of the estimates in lam (least squares through x_fit at lam = 0) extrapolated to
    lam = -1. Returns (corrected knobs, SE with the slope's SE added in quadrature, record)."""
    perturber = WindPerturber(runs, windows, smoothing, base)
    if not perturber.noisy:
        return x_fit, se, {"applied": False, "note": "anemometer noise off: nothing to correct"}
    mismatch = float(np.max(np.abs(perturber.winds() - data.wind)))
    if mismatch > 1e-6:
        return x_fit, se, {"applied": False,
                           "note": f"the windows' wind is not the '{smoothing}' reconstruction of "
                                   f"the readings (max difference {mismatch:.3g} m/s): pass the "
                                   "smoothing the windows were cut with"}
    lams, draws = [], []
    for i, lam in enumerate(SIMEX_LAMBDAS):
        for b in range(SIMEX_DRAWS):
            rng = np.random.default_rng([seed, SIMEX_TAG, i, b])
            noisy = dataclasses.replace(data, wind=perturber.winds(math.sqrt(lam), rng))
            draws.append(_gauss_newton(noisy, x_fit, base, lo, hi, SIMEX_STEPS) - x_fit)
            lams.append(lam)
    lam_a, dx = np.array(lams), np.array(draws)
    slope = lam_a @ dx / (lam_a @ lam_a)
    resid = dx - np.outer(lam_a, slope)
    se_slope = np.sqrt(np.sum(resid ** 2, axis=0) / max(len(lams) - 1, 1) / (lam_a @ lam_a))
    x = np.clip(x_fit - slope, lo, hi)
    record = {"applied": True, "lambdas": list(SIMEX_LAMBDAS), "draws": SIMEX_DRAWS,
              "gauss_newton_steps": SIMEX_STEPS, "seed": seed,
              "slope": dict(zip(KNOBS, slope.tolist())),
              "se_slope": dict(zip(KNOBS, se_slope.tolist())),
              "estimates": [dict(zip(KNOBS, (x_fit + d).tolist()), lam=l)
                            for l, d in zip(lams, dx)]}
    return x, np.sqrt(se ** 2 + se_slope ** 2), record
