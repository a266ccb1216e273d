"""The digital twin: the plant's variation knobs identified from logged runs (field relearning's
plant model; docs/learning.md "Identifying the twin" has the measured accuracy and speed).

A log holds, every 10 ms tick, the anemometer U_w, the rotor speed omega_r and the realised load
current I_L. The knobs that aging and manufacture change (docs/plant-model.md "Variation knobs":
inertia, friction, cp_amp, tsr_scale) are estimated by an output-error fit of the plant's own rotor
model to the logged rotor speed:

- Model: :func:`plant_emulator.rotor.rotor_segments`, the rotor equation
  J_r domega/dt = T_w(omega, U; cp_amp, tsr_scale) - b_fr friction omega - K_t I as the plant's
  kernels evaluate it (same C_q kernel, midpoint rule and 1 ms step), driven by the logged
  current (held over its tick) and the window's denoised wind (learner.logwindows: a FileWind at
  the 1 ms plant step). Every other parameter is the base (nominal) PlantParams'.
- Multiple shooting: each window is cut into segments of ``segment_s`` (default 5 s); each
  segment restarts from the logged omega_r, so the error of the reconstructed wind does not
  accumulate over a window. The logged start is noisy (0.05 rad/s), so each segment's start
  speed is a nuisance parameter, projected out in closed form along the start-speed sensitivity
  the kernel returns (variable projection, Kaufman's Jacobian); before each least-squares round
  the segments restart from their fitted start speeds, so the projection's shift is ~0 there
  and the fit converges to the joint optimum.
- Residual: simulated minus logged omega_r at every tick of every segment. Solver:
  scipy.optimize.least_squares (trf, bounded by KNOB_RANGES) with the kernel's exact Jacobian
  (the tangent of the midpoint step, computed in the same pass as the residual), from the
  nominal knobs; a pre-fit on every 4th window first, so most iterations are cheap.
- Anemometer noise in the wind (errors in variables): the reconstructed wind still carries the
  sensor noise where the wind's own spectrum dominates it, and a fit on a noisy input is biased
  (towards a rotor that reacts less to the wind: inertia up; up to 2 % on 30 min of Dryden wind
  at tsr_scale 0.8). SIMEX corrects it: refits with extra noise of variance lam sd^2 on the
  readings, through the windows' own wind filter (learner.windnoise), lam = 1, 2, two draws each,
  one Gauss-Newton step each from the optimum; the estimates' slope in lam is extrapolated to
  lam = -1 (no noise).
- Uncertainty: the Jacobian J at the optimum gives the iid covariance sigma^2 (J^T J)^-1,
  sigma^2 = sum r^2 / (ticks - knobs - segments). The residuals are not white (a wind error
  drives the rotor for seconds), so that covariance is ~5x too optimistic (measured); the fit's
  standard error is the larger of it and the cluster-robust (sandwich) one with segments as
  clusters, (J^T J)^-1 (sum_g J_g^T r_g r_g^T J_g) (J^T J)^-1 G / (G - 1), which allows any
  correlation inside a segment (with windows as clusters it is the same within a few per cent);
  the reported SE adds the SIMEX slope's SE in quadrature. Every variant is kept in Twin.fit.
- The knobs in a bench log's metadata (``bench`` record, ``plant``) are never read by the fit;
  :func:`logged_truth` reads them separately, so a report can compare (Twin.truth).

The result is a :class:`Twin` (to_json / from_json: a TWIN file) whose :meth:`Twin.plant_params`
is the PlantParams a relearning rolls out instead of the nominal plant.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import time
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from controller.twin import (
    TWIN_FORMAT,
    TWIN_KNOBS,
    TWIN_VERSION,
    finite_number,
    twin_document,
    twin_knobs,
    twin_plant,
)
from dbc.errors import SpecError
from learner.logsignals import window_signals
from learner.logwindows import DT_TICK_S, LoggedRun, Window, cut_windows
from learner.windnoise import WindPerturber
from plant_emulator.params import KNOB_RANGES, PlantParams
from plant_emulator.rotor import D_B, D_CPAMP, D_J, D_OMEGA0, D_SIZE, D_TSR, rotor_segments

KNOBS = TWIN_KNOBS       # the fitted knobs, in this order
ACCURACY_KNOBS = ("inertia", "cp_amp", "tsr_scale")      # the ones relearning needs most
SEGMENT_S = 5.0        # multiple-shooting segment [s of simulated time]
WINDOW_S = 60.0        # windows cut by identify() when given runs only
INTERVAL_SE = 3.0      # Twin.interval: value +- this many standard errors
MIN_SEGMENT_TICKS = 50
U_MIN = 2.0            # [m/s] ticks with less wind are not fitted (fit_ticks)
X_MAX = 1.8            # ticks beyond this scaled tip-speed ratio are not fitted
XTOL = 1e-6            # least_squares: relative step in the knobs at which the fit stops
MAX_NFEV = 100
ROUNDS = 1             # least_squares rounds, each from the previous one's knobs and starts
PREFIT_EVERY = 4       # the pre-fit uses every 4th window
MIN_PREFIT_SEGMENTS = 20
SIMEX_LAMBDAS = (1.0, 2.0)   # extra anemometer-noise variance, in units of its own sd^2
SIMEX_DRAWS = 2              # noise draws per lambda
SIMEX_STEPS = 1              # Gauss-Newton steps per refit
SIMEX_TAG = 11               # draw b of lambda i uses default_rng([seed, SIMEX_TAG, i, b])


def library_version() -> str:
    """The installed project's version (pyproject), 'unknown' where it is not installed."""
    try:
        return importlib_metadata.version("vawt-hil-bench")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


# ---- the twin -------------------------------------------------------------------------------


@dataclass
class Twin:
    """Identified knobs (docs/plant-model.md names) with their standard errors.

    knobs / se: knob -> value, knob -> standard error (same unit: a factor on the nominal);
    residual_rms_rad_s: RMS of simulated - logged omega_r over the fitted ticks; windows_used;
    provenance: logs, command, library version, time; truth: the knobs the logs' metadata says
    the plant ran with (None when unknown; never used by the fit); fit: the method's numbers
    (segments, ticks, iid and cluster SEs, correlation, nominal residual RMS, wall time, ...).
    """

    knobs: dict[str, float]
    se: dict[str, float]
    residual_rms_rad_s: float
    windows_used: int
    provenance: dict = field(default_factory=dict)
    truth: dict[str, float] | None = None
    fit: dict = field(default_factory=dict)

    # -- use ----------------------------------------------------------------------------------
    def plant_params(self, base: PlantParams | None = None) -> PlantParams:
        """``base`` (default the nominal plant) with the twin's four knobs."""
        return twin_plant(self.knobs, base)

    def plant_text(self) -> str:
        """The twin as ``--plant`` knobs, K=V,... (each value's exact shortest repr)."""
        return ",".join(f"{k}={self.knobs[k]!r}" for k in KNOBS)

    def interval(self, knob: str, k_se: float = INTERVAL_SE) -> tuple[float, float]:
        """value -/+ k_se standard errors of ``knob``."""
        return (self.knobs[knob] - k_se * self.se[knob], self.knobs[knob] + k_se * self.se[knob])

    def comparison(self, k_se: float = INTERVAL_SE) -> dict | None:
        """Per knob: truth, identified, SE, relative error and whether +-k_se SE holds the truth
        (None without a truth)."""
        if self.truth is None:
            return None
        out = {}
        for k in KNOBS:
            lo, hi = self.interval(k, k_se)
            t = self.truth[k]
            v, se = self.knobs[k], self.se[k]
            z = (v - t) / se if se > 0 else (0.0 if v == t else math.inf)
            out[k] = {"truth": t, "value": v, "se": se, "rel_error": v / t - 1.0, "z": z,
                      "in_interval": bool(lo <= t <= hi)}
        return out

    # -- the TWIN file ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"format": TWIN_FORMAT, "version": TWIN_VERSION,
                "knobs": {k: {"value": self.knobs[k], "se": self.se[k]} for k in KNOBS},
                "plant": self.plant_text(),
                "residual_rms_rad_s": self.residual_rms_rad_s,
                "windows_used": self.windows_used,
                "provenance": self.provenance, "truth": self.truth, "fit": self.fit}

    def to_json(self) -> str:
        """The TWIN file's text (JSON, one object, newline-terminated)."""
        return json.dumps(self.to_dict(), indent=1, default=_jsonable) + "\n"

    @classmethod
    def from_json(cls, text: str | bytes, source: str = "twin") -> Twin:
        """Parse a TWIN file's text; SpecError (one line naming ``source``) if it is not one.
        The format and the knobs are controller.twin's (the one reader, which kw2:twin uses)."""

        def bad(problem: str) -> SpecError:
            return SpecError(f"twin file {source}: {problem}")

        doc = twin_document(text, source)
        knobs, se = twin_knobs(doc, source)
        rms = finite_number(doc.get("residual_rms_rad_s"))
        windows = doc.get("windows_used")
        if rms is None or rms < 0 or not isinstance(windows, int) or windows < 0:
            raise bad("needs residual_rms_rad_s (a number >= 0) and windows_used (an integer)")
        truth = doc.get("truth")
        if truth is not None and not (isinstance(truth, dict)
                                      and all(finite_number(truth.get(k)) is not None
                                              for k in KNOBS)):
            raise bad("\"truth\" must be null or an object with a number per knob")
        prov, fit = doc.get("provenance", {}), doc.get("fit", {})
        if not isinstance(prov, dict) or not isinstance(fit, dict):
            raise bad("\"provenance\" and \"fit\" must be objects")
        return cls(knobs, se, float(rms), windows, prov,
                   {k: float(truth[k]) for k in KNOBS} if truth is not None else None, fit)

    def save(self, path: str | Path) -> None:
        """Write the TWIN file (to a temporary name, then renamed: never half-written)."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp")
        try:
            tmp.write_text(self.to_json())
            tmp.replace(path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise SpecError(f"cannot write twin file {path} ({exc.strerror})") from None

    @classmethod
    def load(cls, path: str | Path) -> Twin:
        """Read a TWIN file; SpecError (one line) if it is missing, unreadable or not one."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise SpecError(f"twin file {path}: cannot read it ({exc.strerror})") from None
        return cls.from_json(data, str(path))


def _jsonable(x: object):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def logged_truth(runs: list[LoggedRun]) -> dict[str, float] | None:
    """The knobs the runs' ``bench`` metadata says the plant had (``plant``, '' = nominal), if
    every run names the same; None when a run has no such record or they differ. For reports
    only: the identification never reads it."""
    texts = {r.metadata.get("plant") for r in runs}
    if len(texts) != 1 or None in texts:
        return None
    try:
        plant = PlantParams().with_knobs(texts.pop())
    except SpecError:
        return None
    return {k: float(getattr(plant, k)) for k in KNOBS}


# ---- the data of a fit ----------------------------------------------------------------------


@dataclass
class FitData:
    """Every window's ticks, concatenated: logged omega_r and I_L per tick, the wind at the plant
    step and at the ticks, and the multiple-shooting segments (tick offset, length, wind offset,
    window). Ticks outside every segment (tick_segment -1) are not fitted."""

    omega: np.ndarray
    current: np.ndarray
    wind: np.ndarray
    wind_ticks: np.ndarray
    seg_tick: np.ndarray
    seg_len: np.ndarray
    seg_wind: np.ndarray
    seg_window: np.ndarray
    omega_start: np.ndarray
    valid: np.ndarray
    tick_segment: np.ndarray
    window_ticks: list[tuple[int, int]]
    spc: int
    dt: float

    @property
    def n_segments(self) -> int:
        return int(self.seg_tick.size)


def fit_ticks(omega: np.ndarray, wind: np.ndarray, tsr_scale: float,
              base: PlantParams | None = None) -> np.ndarray:
    """Ticks fit for the fit: omega_r logged, wind >= U_MIN and the scaled tip-speed ratio
    x = omega_r r_r / (U tsr_scale) (logged speed, reconstructed wind) at most X_MAX.

    Beyond, C_q falls steeply to its root (x = 2.18) and below: the torque's sensitivity to the
    wind, d ln T / d ln U = 2 - x C_q'/C_q, is 3 at the optimum, 5.3 at x = 1.8 and 10 at x = 2,
    and in a lull of a gusty wind (omega high, U near 0) T_w is hundreds of N m negative; there
    the wind's reconstruction error, not the knobs, decides omega_r (measured: on Kaimal ti 0.3
    winds, leaving the lulls in biased inertia by up to +10 % and tsr_scale by -6 %)."""
    base = base or PlantParams()
    ok = np.isfinite(omega)
    x = np.where(ok, omega, 0.0) * base.r_r_m / (np.maximum(wind, base.u_floor_m_s) * tsr_scale)
    return ok & (wind >= U_MIN) & (x <= X_MAX)


def _stretches(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def fit_data(runs: list[LoggedRun], windows: list[Window], segment_s: float = SEGMENT_S,
             plant: PlantParams | None = None, tsr_scale: float = 1.0) -> FitData:
    """Concatenate the windows' logged signals and winds and cut them into segments.

    The segments cover the stretches of :func:`fit_ticks` (with ``tsr_scale``) in each window:
    each stretch of at least MIN_SEGMENT_TICKS is cut into round(length / segment_s) equal
    segments (at least one), so a segment restarts after every tick left out."""
    plant = plant or PlantParams()
    spc, dt = plant.steps_per_control, plant.dt_plant_s
    seg_ticks = round(segment_s / DT_TICK_S)
    if not seg_ticks >= MIN_SEGMENT_TICKS:
        raise SpecError(f"segment must be >= {MIN_SEGMENT_TICKS * DT_TICK_S:g} s, "
                        f"got {segment_s!r}")
    if not windows:
        raise SpecError("no window to identify the plant from")
    omegas, currents, winds, wind_ticks = [], [], [], []
    seg_tick, seg_len, seg_wind, seg_window, window_ticks = [], [], [], [], []
    tick0 = wind0 = 0
    for j, w in enumerate(windows):
        if not 0 <= w.run < len(runs):
            raise SpecError(f"window {j} belongs to run {w.run}, but {len(runs)} run(s) given")
        omega, current = window_signals(runs[w.run], w)
        n = w.n_ticks
        u = np.ascontiguousarray(w.wind.sample((n - 1) * DT_TICK_S, dt), dtype=float)
        if u.size != (n - 1) * spc + 1:
            raise SpecError(f"window {j}: its wind has {u.size} plant steps, expected "
                            f"{(n - 1) * spc + 1}")
        u_ticks = np.asarray(w.wind.u_m_s, dtype=float)
        for a, b in _stretches(fit_ticks(omega, u_ticks, tsr_scale, plant)):
            if b - a < MIN_SEGMENT_TICKS:
                continue
            edges = np.linspace(a, b, max(1, round((b - a) / seg_ticks)) + 1)
            for c, e in zip(edges[:-1].round().astype(int), edges[1:].round().astype(int)):
                seg_tick.append(tick0 + c)
                seg_len.append(e - c)
                seg_wind.append(wind0 + c * spc)
                seg_window.append(j)
        window_ticks.append((tick0, n))
        omegas.append(omega)
        currents.append(current)
        winds.append(u)
        wind_ticks.append(u_ticks)
        tick0 += n
        wind0 += u.size
    omega = np.concatenate(omegas)
    seg_tick_a = np.asarray(seg_tick, dtype=np.int64)
    seg_len_a = np.asarray(seg_len, dtype=np.int64)
    tick_segment = np.full(omega.size, -1, dtype=np.int64)
    for g, (a, n) in enumerate(zip(seg_tick_a, seg_len_a)):
        tick_segment[a:a + n] = g
    valid = tick_segment >= 0
    return FitData(np.where(np.isfinite(omega), omega, 0.0), np.concatenate(currents),
                   np.concatenate(winds), np.concatenate(wind_ticks), seg_tick_a, seg_len_a,
                   np.asarray(seg_wind, dtype=np.int64), np.asarray(seg_window, dtype=np.int64),
                   np.maximum(omega[seg_tick_a], 0.0), valid, tick_segment, window_ticks, spc, dt)


def knob_plant(values: np.ndarray, base: PlantParams | None = None) -> PlantParams:
    """``base`` (nominal by default) with the knobs KNOBS set to ``values`` (in KNOBS order)."""
    return twin_plant(dict(zip(KNOBS, (float(v) for v in values))), base)


def simulate(data: FitData, plant: PlantParams, jacobian: bool = False
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(omega_r per tick [rad/s], residual simulated - logged per tick (0 where not logged),
    Jacobian of the residual with respect to KNOBS (ticks x 4) or None) of ``plant`` on every
    segment.

    Each segment's start speed is the value that minimises its squared residual: the logged
    start plus one Gauss-Newton step along the start-speed sensitivity (exact for the small
    offsets of sensor noise: the rotor is linear in them). The Jacobian is projected the same
    way (variable projection, Kaufman's form), so it is that of the knobs alone.
    """
    n = data.omega.size
    out = np.full(n, np.nan)
    sens = np.zeros((n, D_SIZE))
    if not data.n_segments:
        return out, np.zeros(n), (np.zeros((n, len(KNOBS))) if jacobian else None)
    rotor_segments(plant.pack(), data.wind, data.spc, data.dt, data.current, data.seg_tick,
                   data.seg_len, data.seg_wind, data.omega_start, out, sens)
    valid = data.valid
    s = np.where(valid, sens[:, D_OMEGA0], 0.0)
    den = np.add.reduceat(s * s, data.seg_tick)
    den = np.where(den > 0, den, np.inf)

    seg = np.maximum(data.tick_segment, 0)

    def along_start(col: np.ndarray) -> np.ndarray:
        """Per tick, the segment's least-squares coefficient of col on the sensitivity s (ticks
        outside the segments: s = col = 0 there, so they add nothing to the sums)."""
        return (np.add.reduceat(s * col, data.seg_tick) / den)[seg]

    r = np.where(valid, out - data.omega, 0.0)
    shift = along_start(r)
    omega = out - shift * sens[:, D_OMEGA0]
    r = r - shift * s
    if not jacobian:
        return omega, r, None
    jac = np.empty((n, len(KNOBS)))
    scale = (plant.j_r_kg_m2, plant.b_fr_nms_rad, 1.0, 1.0)
    for j, (c, f) in enumerate(zip((D_J, D_B, D_CPAMP, D_TSR), scale)):
        col = np.where(valid, sens[:, c] * f, 0.0)
        jac[:, j] = col - along_start(col) * s
    return omega, r, jac


# ---- the identification ---------------------------------------------------------------------


def identify(runs: list[LoggedRun], windows: list[Window] | None = None, *,
             segment_s: float = SEGMENT_S, window_s: float = WINDOW_S,
             smoothing: str = "spectral", base: PlantParams | None = None,
             simex: bool = True, seed: int = 0, command: str = "",
             x0: dict[str, float] | None = None) -> Twin:
    """Identify the twin's knobs from logged runs.

    runs: the LoggedRuns (learner.logwindows.read_run); windows: the windows to fit (each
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
    the windows' own wind filter (learner.windnoise), SIMEX_DRAWS draws per lam in SIMEX_LAMBDAS;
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


# ---- the fit figure -------------------------------------------------------------------------


def fit_figure(twin: Twin, runs: list[LoggedRun], windows: list[Window],
               path: str | Path | None = None, n_windows: int = 3, segment_s: float | None = None,
               base: PlantParams | None = None) -> bytes:
    """PNG: logged vs twin omega_r (and the nominal plant's, dashed) on ``n_windows`` windows
    spread over ``windows``, each simulated as in the fit (segments restarted from their best
    start speed; the segments the fit leaves out shaded); written to ``path`` when given.
    Returns the PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    segment_s = segment_s or float(twin.fit.get("segment_s", SEGMENT_S))
    pick = np.unique(np.linspace(0, len(windows) - 1, min(n_windows, len(windows)))
                     .round().astype(int))
    chosen = [windows[k] for k in pick]
    data = fit_data(runs, chosen, segment_s, base, twin.knobs["tsr_scale"])
    sim_twin, r_twin, _ = simulate(data, twin.plant_params(base))
    sim_nom, r_nom, _ = simulate(data, base or PlantParams())
    fig, axes = plt.subplots(len(chosen), 1, figsize=(10, 2.6 * len(chosen) + 0.6), squeeze=False)
    for j, (ax, w, (a, n)) in enumerate(zip(axes[:, 0], chosen, data.window_ticks)):
        t = w.start_s + np.arange(n) * DT_TICK_S
        sl = slice(a, a + n)
        ok = data.valid[sl]
        rms_t = float(np.sqrt(np.mean(r_twin[sl][ok] ** 2))) if ok.any() else math.nan
        rms_n = float(np.sqrt(np.mean(r_nom[sl][ok] ** 2))) if ok.any() else math.nan
        ax.plot(t, data.omega[sl], ".", ms=1.5, color="0.55", label="logged")
        ax.plot(t, sim_nom[sl], "--", lw=0.9, color="tab:red",
                label=f"nominal plant (RMS {rms_n:.3f} rad/s)")
        ax.plot(t, sim_twin[sl], lw=1.0, color="tab:blue",
                label=f"twin (RMS {rms_t:.3f} rad/s)")
        for g in np.flatnonzero(data.seg_window == j):
            ax.axvline(w.start_s + (data.seg_tick[g] - a) * DT_TICK_S, color="0.85", lw=0.5)
        for c, e in _stretches(~data.valid[sl]):
            ax.axvspan(t[c], t[e - 1] + DT_TICK_S, color="tab:orange", alpha=0.15, lw=0)
        ax.set_ylabel("omega_r [rad/s]")
        ax.set_title(f"run {w.run}, {w.start_s:g} .. {w.start_s + w.duration_s:g} s "
                     f"({segment_s:g} s segments; shaded: not fitted, fit_ticks)",
                     fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("simulated time [s]")
    knobs = ", ".join(f"{k} {twin.knobs[k]:.4g}+-{twin.se[k]:.2g}" for k in KNOBS)
    fig.suptitle(f"twin: {knobs}", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    png = buf.getvalue()
    if path is not None:
        Path(path).write_bytes(png)
    return png
