"""The random winds of the wind grammar (:mod:`plant_emulator.winds.wind`, docs/wind.md): the paper's
MIL-F-8785C Dryden gust and IEC 61400-1 Kaimal turbulence, each seeded and sampled at the plant
step. Their valid ranges are the constants below; the reasons are in docs/wind.md "Valid
ranges"."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.fft
from scipy.signal import lfilter

from plant_emulator.winds.wind_checks import (
    WIND_MAX_M_S,
    check_wind_samples,
    require,
    time_grid,
    within,
)

FT_M = 0.3048  # metres per foot

# ---- valid ranges (inclusive; docs/wind.md "Valid ranges") -------------------------------
DRYDEN_V_RANGE_M_S = (1.0, WIND_MAX_M_S)  # airspeed V, the mean wind for a turbine; tau = L_u / V
DRYDEN_W20_RANGE_M_S = (0.0, WIND_MAX_M_S)
DRYDEN_TS_RANGE_S = (0.1, 3600.0)      # noise hold: 10 control periods .. one hour
DRYDEN_SCALE_RANGE = (0.0, 5.0)
KAIMAL_MEAN_RANGE_M_S = (0.5, 10.0)    # calm .. IEC 61400-2's top small-turbine class V_ave
KAIMAL_TI_RANGE = (0.05, 0.35)         # wind.md's TI 0.1 .. 0.4 but <= 0.35 (docs/wind.md)
KAIMAL_Z_RANGE_M = (1.0, 150.0)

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
        require(self.spec, "h_m", self.h_m,
                 _MIN_ALT_FT * FT_M <= self.h_m <= _HIGH_ALT_FT[-1] * FT_M,
                 f"within {_MIN_ALT_FT * FT_M:g} .. {_HIGH_ALT_FT[-1] * FT_M:g} m (10 .. 80000 ft)")
        within(self.spec, "v_m_s", self.v_m_s, *DRYDEN_V_RANGE_M_S, "m/s")
        within(self.spec, "w20", self.w20, *DRYDEN_W20_RANGE_M_S, "m/s")
        within(self.spec, "ts", self.ts, *DRYDEN_TS_RANGE_S, "s")
        within(self.spec, "scale", self.scale, *DRYDEN_SCALE_RANGE)
        within(self.spec, "offset", self.offset, 0.0, WIND_MAX_M_S, "m/s")
        table_prob = next((p for p in _HIGH_ALT_SIGMA_FT_S if math.isclose(p, self.prob)), None)
        require(self.spec, "prob", self.prob, table_prob is not None,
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
        n = len(time_grid(self.spec, duration_s, dt_s))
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
        within(self.spec, "mean", self.mean, *KAIMAL_MEAN_RANGE_M_S, "m/s")
        within(self.spec, "ti", self.ti, *KAIMAL_TI_RANGE)
        within(self.spec, "z", self.z, *KAIMAL_Z_RANGE_M, "m")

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
        return kaimal_psd(f_hz, self.sigma_m_s, self.length_m, self.mean)

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """mean + u'(t_k) [m/s], clipped at 0; SpecError if it exceeds WIND_MAX_M_S."""
        n = len(time_grid(self.spec, duration_s, dt_s))
        u_prime = kaimal_fluctuation(n, dt_s, self.sigma_m_s, self.length_m, self.mean, self.seed)
        u = np.maximum(self.mean + u_prime, 0.0)
        return check_wind_samples(f"wind {self.spec!r}", u, dt_s)


def kaimal_psd(f_hz: np.ndarray, sigma_m_s: float, length_m: float, mean_m_s: float) -> np.ndarray:
    """One-sided Kaimal spectrum S(f) = 4 sigma^2 (L/U) / (1 + 6 f L/U)^(5/3) [m^2/s^2/Hz]."""
    t_l = length_m / mean_m_s
    return 4.0 * sigma_m_s**2 * t_l / (1.0 + 6.0 * np.asarray(f_hz) * t_l) ** (5.0 / 3.0)


def kaimal_fluctuation(n: int, dt_s: float, sigma_m_s: float, length_m: float, mean_m_s: float,
                       seed: int) -> np.ndarray:
    """n samples u'(k dt_s) [m/s] of zero-mean Kaimal turbulence (:func:`kaimal_psd`), by the
    inverse FFT with seeded random phases of :class:`KaimalWind` (docs/wind.md "kaimal")."""
    period = scipy.fft.next_fast_len(n, real=True)
    f = scipy.fft.rfftfreq(period, dt_s)[1:]
    amplitude = np.sqrt(2.0 * kaimal_psd(f, sigma_m_s, length_m, mean_m_s) / (period * dt_s))
    if period % 2 == 0:
        amplitude[-1] = 0.0  # the Nyquist bin cannot carry a random phase
    phase = np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi, len(f))
    spectrum = np.concatenate(([0.0], 0.5 * period * amplitude * np.exp(1j * phase)))
    return scipy.fft.irfft(spectrum, period)[:n]
