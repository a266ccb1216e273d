"""Wind profiles U_w(t) [m/s] sampled at the plant step (docs/wind.md).

A wind is a plain object built from a spec string by :func:`parse_wind`; ``sample(duration_s,
dt_s)`` returns the float64 array U_w(k dt) for k = 0 .. round(duration_s / dt_s), clipped at 0.
Every call with the same arguments returns the same values: random winds re-seed
``numpy.random.default_rng(seed)`` on each call (the stream is numpy's PCG64, identical on every
machine for a given numpy version).

Spec grammar (``KIND[:ARGS]``; spaces around items are ignored; keys may come in any order, at
most once)::

    step:A                    U = A from t = 0 (m/s)
    sine:MEAN,AMP,OMEGA       U = MEAN + AMP sin(OMEGA t) (m/s, m/s, rad/s; AMP <= MEAN, so the
                              wind never goes negative)
    dryden[:KEY=V,...]        MIL-F-8785C longitudinal Dryden gust, scaled and offset;
                              keys and defaults (the paper's setting): seed=0, h_m=970 (altitude),
                              v_m_s=9 (airspeed), w20=15 (wind at 20 ft, m/s), prob=1e-2
                              (probability of exceedance of the high-altitude intensity, one of
                              2e-1 1e-1 1e-2 1e-3 1e-4 1e-5 1e-6), ts=5 (band-limited noise sample
                              time, s), scale=0.7, offset=8 (m/s)
    kaimal:KEY=V,...          IEC 61400-1 Kaimal longitudinal turbulence; keys mean (m/s) and ti
                              (0.05 .. 0.35) are required, z=10 (hub height, m) and seed=0 optional
    file:PATH                 CSV file with header ``t,u`` (s, m/s); PATH is the rest of the spec

Decisions:

- A missing seed means seed=0 (still reproducible); ``dryden`` alone is the paper's wind.
- Dryden altitudes must lie within 10 .. 80000 ft (3.048 .. 24384 m): the low-altitude formulas of
  MIL-F-8785C start at 10 ft and the high-altitude table ends at 80000 ft. The band-limited noise
  is held for round(ts / dt) plant steps (at least one).
- A Kaimal record holds the spectrum between about 1 / duration and the Nyquist frequency only, so
  its standard deviation falls short of TI * mean for short records (about 2 % for 600 s at
  mean = 8 m/s, z = 10 m).
- A file's columns are found by header name (other columns are ignored), blank lines are skipped,
  and the first and last values are held before the first and after the last time.
- Valid ranges (the constants below; docs/wind.md "Valid ranges"): every sample of every wind
  lies within 0 .. WIND_MAX_M_S = 40 m/s; every parameter has its range, and a random wind is
  checked again after generation (a big scale or intensity can leave the range). Anything outside
  is refused with one line naming the input, its value and the range. The ranges keep the rotor
  where the plant model holds: a wind that falls to near 0 faster than the rotor can slow down
  (an instant drop in a file, a 1 ms Kaimal record with high intensity, a Dryden gust driven by
  noise held for single steps) drives the tip-speed ratio far beyond the C_p fit, whose torque
  then grows like lambda^5, and the explicit step fails. Hence the sine never goes negative and
  its omega is bounded, Dryden's noise is held at least 0.1 s with V at most 40 m/s, a file's wind
  falls at most FILE_MAX_FALL_M_S2, and Kaimal keeps mean 0.5 .. 10 m/s, ti <= 0.35. Near the
  Kaimal limits a rare record still fails that way; the run's energy-balance check then refuses
  it (plant_emulator.plant.NumericalFailure) instead of reporting it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import scipy.fft
from scipy.signal import lfilter

from dbc.errors import SpecError
from plant_emulator.params import check_seed

FT_M = 0.3048  # metres per foot

# ---- valid ranges (inclusive; module docstring) -------------------------------------------
WIND_MAX_M_S = 40.0                    # every sample of every wind: 0 .. 40 m/s
SINE_OMEGA_MAX_RAD_S = 10.0            # >= 60 control ticks (10 ms) per period
DRYDEN_V_RANGE_M_S = (1.0, WIND_MAX_M_S)  # airspeed V, the mean wind for a turbine; tau = L_u / V
DRYDEN_W20_RANGE_M_S = (0.0, WIND_MAX_M_S)
DRYDEN_TS_RANGE_S = (0.1, 3600.0)      # noise hold: 10 control periods .. one hour
DRYDEN_SCALE_RANGE = (0.0, 5.0)
KAIMAL_MEAN_RANGE_M_S = (0.5, 10.0)    # calm .. IEC 61400-2's top small-turbine class V_ave
KAIMAL_TI_RANGE = (0.05, 0.35)         # wind.md's TI 0.1 .. 0.4 but <= 0.35 (docstring)
KAIMAL_Z_RANGE_M = (1.0, 150.0)
FILE_MAX_FALL_M_S2 = 20.0              # a file's wind falls <= 20 m/s per s (the bus's dU_w/dt)

# MIL-F-8785C Fig. 7 as transcribed by JSBSim (FGWinds.cpp): high-altitude sigma_u [ft/s] against
# altitude [ft], one row per probability of exceedance.
_HIGH_ALT_FT = np.array([500, 1750, 3750, 7500, 15000, 25000, 35000, 45000, 55000, 65000, 75000,
                         80000], dtype=float)
_HIGH_ALT_SIGMA_FT_S = {
    2e-1: (3.2, 2.2, 1.5, 0, 0, 0, 0, 0, 0, 0, 0, 0),
    1e-1: (4.2, 3.6, 3.3, 1.6, 0, 0, 0, 0, 0, 0, 0, 0),
    1e-2: (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0, 0, 0, 0, 0),
    1e-3: (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0, 0, 0),
    1e-4: (11.8, 13.0, 16.0, 15.1, 11.6, 9.7, 8.1, 8.2, 7.9, 4.9, 3.2, 2.1),
    1e-5: (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1),
    1e-6: (18.7, 21.5, 28.4, 30.2, 30.7, 31.0, 25.2, 23.1, 17.5, 10.7, 8.4, 7.2),
}
_LOW_ALT_MAX_FT = 1000.0
_HIGH_ALT_MIN_FT = 2000.0
_HIGH_ALT_SCALE_FT = 1750.0  # L_u at medium/high altitude
_MIN_ALT_FT = 10.0


class Wind(Protocol):
    """A wind profile: the spec it came from and its samples at the plant step."""

    spec: str

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """U_w [m/s] at t_k = k dt_s, k = 0 .. round(duration_s / dt_s), clipped at 0."""
        ...


def parse_wind(spec: str) -> Wind:
    """Build the wind a spec string names (grammar in the module docstring); SpecError if bad."""
    kind, _, args = spec.strip().partition(":")
    kind = kind.strip()
    if kind == "step":
        return StepWind(spec, *_positional(spec, args, ("the amplitude",)))
    if kind == "sine":
        return SineWind(spec, *_positional(spec, args, ("mean", "amp", "omega")))
    if kind == "dryden":
        return DrydenWind(spec, **_keywords(spec, args, DrydenWind))
    if kind == "kaimal":
        return KaimalWind(spec, **_keywords(spec, args, KaimalWind))
    if kind == "file":
        return FileWind.load(spec, args.strip())
    raise SpecError(f"wind spec {spec!r}: unknown kind {kind!r} (kinds: step, sine, dryden, "
                    "kaimal, file)")


def _number(spec: str, name: str, text: str) -> float:
    """A finite float parsed from ``text``, else SpecError naming the spec and the parameter."""
    try:
        value = float(text)
    except ValueError:
        raise SpecError(f"wind spec {spec!r}: {name} {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise SpecError(f"wind spec {spec!r}: {name} must be finite, got {text.strip()!r}")
    return value


def _seed(spec: str, text: str) -> int:
    """An integer seed 0 .. SEED_MAX parsed from ``text`` (plant_emulator.params.check_seed)."""
    try:
        return check_seed(text.strip())
    except SpecError as exc:
        raise SpecError(f"wind spec {spec!r}: {exc}") from None


def _positional(spec: str, args: str, names: tuple[str, ...]) -> list[float]:
    """One comma-separated number per name, in order."""
    items = args.split(",") if args.strip() else []
    if len(items) != len(names):
        raise SpecError(f"wind spec {spec!r}: expected {len(names)} comma-separated number(s) "
                        f"({', '.join(names)}), got {len(items)}")
    return [_number(spec, name, item) for name, item in zip(names, items)]


def _keywords(spec: str, args: str, cls: type) -> dict[str, float | int]:
    """``KEY=VALUE`` items checked against the fields of ``cls`` (all but ``spec``)."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and f.name != "spec"}
    values: dict[str, float | int] = {}
    for item in args.split(",") if args.strip() else []:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq:
            raise SpecError(f"wind spec {spec!r}: expected KEY=VALUE, got {item.strip()!r}")
        if key not in fields:
            raise SpecError(f"wind spec {spec!r}: unknown key {key!r} (keys: {', '.join(fields)})")
        if key in values:
            raise SpecError(f"wind spec {spec!r}: key {key!r} given twice")
        values[key] = _seed(spec, text) if key == "seed" else _number(spec, key, text)
    missing = [name for name, f in fields.items()
               if f.default is dataclasses.MISSING and name not in values]
    if missing:
        raise SpecError(f"wind spec {spec!r}: missing required key(s) {', '.join(missing)}")
    return values


def _require(spec: str, name: str, value: float, ok: bool, requirement: str) -> None:
    """SpecError ``<spec>: <name> must be <requirement>, got <value>`` unless ``ok``."""
    if not ok:
        raise SpecError(f"wind spec {spec!r}: {name} must be {requirement}, got {value:g}")


def _within(spec: str, name: str, value: float, lo: float, hi: float, unit: str = "") -> None:
    """SpecError ``<spec>: <name> must be within <lo> .. <hi> <unit>, got <value>`` unless
    lo <= value <= hi."""
    _require(spec, name, value, lo <= value <= hi,
             f"within {lo:g} .. {hi:g}" + (f" {unit}" if unit else ""))


def check_wind_samples(source: str, u: np.ndarray, dt_s: float) -> np.ndarray:
    """``u`` (a wind sampled every dt_s [s]) if every sample is within 0 .. WIND_MAX_M_S, else
    SpecError ``<source>: the generated wind reaches <first bad sample> m/s at t = <its time>``.
    A min and a max over the array, nothing more unless it fails."""
    lo, hi = float(np.min(u, initial=0.0)), float(np.max(u, initial=0.0))
    if lo >= 0.0 and hi <= WIND_MAX_M_S:  # nan fails both
        return u
    bad = np.flatnonzero(~((u >= 0.0) & (u <= WIND_MAX_M_S)))[0]
    raise SpecError(f"{source}: the generated wind reaches {u[bad]:g} m/s at t = "
                    f"{bad * dt_s:g} s, outside the model's 0 .. {WIND_MAX_M_S:g} m/s")


def _time_grid(spec: str, duration_s: float, dt_s: float) -> np.ndarray:
    """Sample times k dt_s [s], k = 0 .. round(duration_s / dt_s)."""
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise SpecError(f"wind {spec!r}: duration_s must be a finite number >= 0, "
                        f"got {duration_s!r}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise SpecError(f"wind {spec!r}: dt_s must be a finite number > 0, got {dt_s!r}")
    return np.arange(round(duration_s / dt_s) + 1) * float(dt_s)


@dataclass(frozen=True)
class StepWind:
    """Constant ``amplitude`` [m/s] from t = 0 (the paper's stage-1 step)."""

    spec: str
    amplitude: float

    def __post_init__(self) -> None:
        _within(self.spec, "the amplitude", self.amplitude, 0.0, WIND_MAX_M_S, "m/s")

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """U = amplitude [m/s] at every sample."""
        return np.full(len(_time_grid(self.spec, duration_s, dt_s)), self.amplitude)


@dataclass(frozen=True)
class SineWind:
    """U = mean + amp sin(omega t): mean, amp [m/s], omega [rad/s] (paper stage 2: 10, 2, 0.2)."""

    spec: str
    mean: float
    amp: float
    omega: float

    def __post_init__(self) -> None:
        _within(self.spec, "mean", self.mean, 0.0, WIND_MAX_M_S, "m/s")
        _require(self.spec, "amp", self.amp, 0.0 <= self.amp <= self.mean,
                 f"within 0 .. mean = {self.mean:g} m/s (the wind never goes negative)")
        _require(self.spec, "mean + amp", self.mean + self.amp,
                 self.mean + self.amp <= WIND_MAX_M_S, f"<= {WIND_MAX_M_S:g} m/s")
        _within(self.spec, "omega", self.omega, 0.0, SINE_OMEGA_MAX_RAD_S, "rad/s")

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """mean + amp sin(omega t_k) [m/s] (clipped at 0 against rounding)."""
        t = _time_grid(self.spec, duration_s, dt_s)
        return np.maximum(self.mean + self.amp * np.sin(self.omega * t), 0.0)


def _mil_f_8785c_u(h_m: float, w20_m_s: float, prob: float) -> tuple[float, float]:
    """Longitudinal intensity sigma_u [m/s] and scale length L_u [m] of MIL-F-8785C.

    Below 1000 ft the low-altitude formulas (driven by the wind at 20 ft), above 2000 ft
    L_u = 1750 ft and sigma_u from the high-altitude table (linear in altitude), in between a
    linear blend in altitude of the 1000 ft and 2000 ft values.
    """
    row = _HIGH_ALT_SIGMA_FT_S[prob]

    def low(h_ft: float) -> tuple[float, float]:
        d = 0.177 + 0.000823 * h_ft
        return 0.1 * w20_m_s / d**0.4, h_ft / d**1.2 * FT_M

    def high(h_ft: float) -> tuple[float, float]:
        return float(np.interp(h_ft, _HIGH_ALT_FT, row)) * FT_M, _HIGH_ALT_SCALE_FT * FT_M

    h_ft = h_m / FT_M
    if h_ft <= _LOW_ALT_MAX_FT:
        return low(h_ft)
    if h_ft >= _HIGH_ALT_MIN_FT:
        return high(h_ft)
    w = (h_ft - _LOW_ALT_MAX_FT) / (_HIGH_ALT_MIN_FT - _LOW_ALT_MAX_FT)
    (s0, l0), (s1, l1) = low(_LOW_ALT_MAX_FT), high(_HIGH_ALT_MIN_FT)
    return s0 + w * (s1 - s0), l0 + w * (l1 - l0)


def _held_lag_variances(one_minus_a: float, hold: int) -> tuple[float, float]:
    """Variances of y[k+1] = a y[k] + (1 - a) w[k] with unit-variance w held ``hold`` steps.

    Returns (variance at the first step of a hold, long-run variance averaged over the hold).
    At step j of a hold y = a^j Y + (1 - a^j) v with Y the value at the hold's start and v the
    held noise, independent of Y; Y itself is a stationary AR(1) with pole a^hold.
    """
    a = 1.0 - one_minus_a
    a_hold = a**hold
    var_start = (1.0 - a_hold) / (1.0 + a_hold)
    mean_a = (1.0 - a_hold) / (hold * one_minus_a)                   # mean of a^j, j < hold
    mean_a2 = (1.0 - a_hold**2) / (hold * one_minus_a * (1.0 + a))   # mean of a^(2j)
    return var_start, mean_a2 * var_start + 1.0 - 2.0 * mean_a + mean_a2


@dataclass(frozen=True)
class DrydenWind:
    """The paper's "realistic wind": offset + scale * u_g, u_g the MIL-F-8785C Dryden gust.

    u_g is H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u / V) s) driven by band-limited
    white noise held for ``ts`` seconds, discretised exactly (zero-order hold) at the plant step.
    Its amplitude is then normalised so that the long-run standard deviation of u_g is exactly
    sigma_u (for the filter above that amounts to a white-noise PSD of about pi). Since only the
    shape of H_u survives that normalisation, the filter runs at unit static gain on unit-variance
    noise and the result is scaled by sigma_u. The initial state is drawn from the stationary
    law, so there is no spin-up transient.

    Fields: seed, h_m (altitude, m), v_m_s (airspeed, m/s), w20 (wind at 20 ft, m/s), prob
    (probability of exceedance), ts (noise sample time, s), scale (-), offset (m/s).
    """

    spec: str
    seed: int = 0
    h_m: float = 970.0
    v_m_s: float = 9.0
    w20: float = 15.0
    prob: float = 1e-2
    ts: float = 5.0
    scale: float = 0.7
    offset: float = 8.0

    def __post_init__(self) -> None:
        _require(self.spec, "h_m", self.h_m,
                 _MIN_ALT_FT * FT_M <= self.h_m <= _HIGH_ALT_FT[-1] * FT_M,
                 f"within {_MIN_ALT_FT * FT_M:g} .. {_HIGH_ALT_FT[-1] * FT_M:g} m (10 .. 80000 ft)")
        _within(self.spec, "v_m_s", self.v_m_s, *DRYDEN_V_RANGE_M_S, "m/s")
        _within(self.spec, "w20", self.w20, *DRYDEN_W20_RANGE_M_S, "m/s")
        _within(self.spec, "ts", self.ts, *DRYDEN_TS_RANGE_S, "s")
        _within(self.spec, "scale", self.scale, *DRYDEN_SCALE_RANGE)
        _within(self.spec, "offset", self.offset, 0.0, WIND_MAX_M_S, "m/s")
        table_prob = next((p for p in _HIGH_ALT_SIGMA_FT_S if math.isclose(p, self.prob)), None)
        _require(self.spec, "prob", self.prob, table_prob is not None,
                 "one of " + " ".join(f"{p:g}" for p in _HIGH_ALT_SIGMA_FT_S))
        object.__setattr__(self, "prob", table_prob)  # the table's own key, e.g. 0.01 for 1e-2

    @property
    def sigma_u_m_s(self) -> float:
        """Longitudinal turbulence intensity sigma_u [m/s] at h_m."""
        return _mil_f_8785c_u(self.h_m, self.w20, self.prob)[0]

    @property
    def length_m(self) -> float:
        """Longitudinal scale length L_u [m] at h_m."""
        return _mil_f_8785c_u(self.h_m, self.w20, self.prob)[1]

    @property
    def tau_s(self) -> float:
        """Time constant L_u / V [s] of the shaping filter."""
        return self.length_m / self.v_m_s

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """offset + scale * u_g(t_k) [m/s], clipped at 0; SpecError if it exceeds WIND_MAX_M_S."""
        n = len(_time_grid(self.spec, duration_s, dt_s))
        hold = max(1, round(self.ts / dt_s))
        one_minus_a = -math.expm1(-dt_s / self.tau_s)  # ZOH pole a = exp(-dt / tau)
        var_start, var_mean = _held_lag_variances(one_minus_a, hold)
        rng = np.random.default_rng(self.seed)
        y0 = rng.standard_normal() * math.sqrt(var_start)
        noise = rng.standard_normal(-(-n // hold))[np.arange(n) // hold]
        y = lfilter([0.0, one_minus_a], [1.0, one_minus_a - 1.0], noise, zi=[y0])[0]
        u_g = y * (self.sigma_u_m_s / math.sqrt(var_mean))
        u = np.maximum(self.offset + self.scale * u_g, 0.0)
        return check_wind_samples(f"wind {self.spec!r}", u, dt_s)


@dataclass(frozen=True)
class KaimalWind:
    """IEC 61400-1 Kaimal longitudinal turbulence around ``mean`` [m/s].

    S(f) = 4 sigma^2 (L/U) / (1 + 6 f L/U)^(5/3) (one-sided, m^2/s^2/Hz), sigma = ti * mean,
    L = 8.1 Lambda, Lambda = 0.7 min(z, 60 m). Synthesised by inverse FFT with seeded uniform
    random phases: cosines of amplitude sqrt(2 S(f_j) df) at f_j = j df, 0 < f_j < 1/(2 dt),
    df = 1 / (M dt), on the period M dt of the smallest fast FFT length M >= N, N the number of
    samples (M exceeds N by at most 7 % beyond 1000 samples, 3 % beyond 100 000); the first N
    samples are kept.

    Fields: mean (m/s), ti (turbulence intensity, -), z (hub height, m), seed.
    """

    spec: str
    mean: float
    ti: float
    z: float = 10.0
    seed: int = 0

    def __post_init__(self) -> None:
        _within(self.spec, "mean", self.mean, *KAIMAL_MEAN_RANGE_M_S, "m/s")
        _within(self.spec, "ti", self.ti, *KAIMAL_TI_RANGE)
        _within(self.spec, "z", self.z, *KAIMAL_Z_RANGE_M, "m")

    @property
    def sigma_m_s(self) -> float:
        """Standard deviation ti * mean [m/s] of the full spectrum."""
        return self.ti * self.mean

    @property
    def length_m(self) -> float:
        """Integral scale parameter L = 8.1 Lambda [m]."""
        return 8.1 * 0.7 * min(self.z, 60.0)

    def psd(self, f_hz: np.ndarray) -> np.ndarray:
        """One-sided Kaimal spectrum S(f) [m^2/s^2/Hz] at frequencies f_hz [Hz]."""
        t_l = self.length_m / self.mean
        return 4.0 * self.sigma_m_s**2 * t_l / (1.0 + 6.0 * np.asarray(f_hz) * t_l) ** (5.0 / 3.0)

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """mean + u'(t_k) [m/s], clipped at 0; SpecError if it exceeds WIND_MAX_M_S."""
        n = len(_time_grid(self.spec, duration_s, dt_s))
        period = scipy.fft.next_fast_len(n, real=True)
        f = scipy.fft.rfftfreq(period, dt_s)[1:]
        amplitude = np.sqrt(2.0 * self.psd(f) / (period * dt_s))
        if period % 2 == 0:
            amplitude[-1] = 0.0  # the Nyquist bin cannot carry a random phase
        phase = np.random.default_rng(self.seed).uniform(0.0, 2.0 * np.pi, len(f))
        spectrum = np.concatenate(([0.0], 0.5 * period * amplitude * np.exp(1j * phase)))
        u = np.maximum(self.mean + scipy.fft.irfft(spectrum, period)[:n], 0.0)
        return check_wind_samples(f"wind {self.spec!r}", u, dt_s)


@dataclass(frozen=True, eq=False)
class FileWind:
    """A measured wind: samples u_m_s [m/s] at strictly increasing times t_s [s], read-only."""

    spec: str
    path: Path
    t_s: np.ndarray
    u_m_s: np.ndarray

    @classmethod
    def load(cls, spec: str, path: str) -> FileWind:
        """Read a ``t,u`` CSV; SpecError naming the file and line of the first problem."""
        if not path:
            raise SpecError(f"wind spec {spec!r}: expected file:PATH.csv")
        t, u = _read_wind_csv(Path(path))
        t.setflags(write=False)
        u.setflags(write=False)
        return cls(spec, Path(path), t, u)

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """The file's wind linearly interpolated at t_k [m/s], ends held."""
        return np.interp(_time_grid(self.spec, duration_s, dt_s), self.t_s, self.u_m_s)


def _read_wind_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and speeds [m/s] of a CSV whose header names columns t and u (others ignored)."""
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"wind file '{path}': cannot read it ({exc})") from None
    rows = [(number, line) for number, line in enumerate(lines, 1) if line.strip()]
    if not rows:
        raise SpecError(f"wind file '{path}', line 1: file is empty, expected a header t,u")

    def fail(number: int, problem: str) -> SpecError:
        return SpecError(f"wind file '{path}', line {number}: {problem}")

    header_line, header = rows[0][0], [name.strip() for name in rows[0][1].split(",")]
    if "t" not in header or "u" not in header:
        raise fail(header_line, f"header must name columns t and u, got {rows[0][1].strip()!r}")
    if len(rows) == 1:
        raise fail(header_line, "no data rows after the header")
    i_t, i_u = header.index("t"), header.index("u")
    t = np.empty(len(rows) - 1)
    u = np.empty(len(rows) - 1)
    for k, (number, line) in enumerate(rows[1:]):
        fields = line.split(",")
        if len(fields) != len(header):
            raise fail(number, f"expected {len(header)} columns, got {len(fields)}")
        for column, index, out in (("t", i_t, t), ("u", i_u, u)):
            try:
                out[k] = float(fields[index])
            except ValueError:
                raise fail(number, f"{column} {fields[index].strip()!r} is not a number") from None
            if not math.isfinite(out[k]):
                raise fail(number, f"{column} is {fields[index].strip()}, expected a finite number")
        if k and t[k] <= t[k - 1]:
            raise fail(number, f"time {t[k]:g} s is not after the previous {t[k - 1]:g} s "
                               "(t must strictly increase)")
        if u[k] < 0:
            raise fail(number, f"negative wind speed {u[k]:g} m/s "
                               f"(valid: 0 .. {WIND_MAX_M_S:g} m/s)")
        if u[k] > WIND_MAX_M_S:
            raise fail(number, f"wind speed {u[k]:g} m/s is above the model's "
                               f"{WIND_MAX_M_S:g} m/s (valid: 0 .. {WIND_MAX_M_S:g} m/s)")
        if k and u[k - 1] - u[k] > FILE_MAX_FALL_M_S2 * (t[k] - t[k - 1]):
            raise fail(number, f"the wind falls from {u[k - 1]:g} to {u[k]:g} m/s in "
                               f"{t[k] - t[k - 1]:g} s, faster than {FILE_MAX_FALL_M_S2:g} m/s "
                               "per s (the rotor cannot follow; spread the fall over more time)")
    return t, u
