"""Wind profiles (plant_emulator/winds/wind.py against docs/wind.md)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import welch

from dbc.errors import SpecError
from plant_emulator.winds.turbulence import FT_M
from plant_emulator.winds.wind import parse_wind

SPECS = ["step:10", "sine:10,2,0.2", "dryden:seed=3", "kaimal:mean=8,ti=0.25,seed=1"]


def write_csv(tmp_path: Path, text: str, name: str = "wind.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def autocorrelation(u: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """Sample autocorrelation of u at integer lags (samples)."""
    c = u - u.mean()
    return np.array([np.dot(c[:-k], c[k:]) / (len(c) - k) for k in lags]) / c.var()


def held_noise_correlation(lag_s: float, tau_s: float, hold_s: float) -> float:
    """Autocorrelation at lag_s >= hold_s of a first-order lag (time constant tau_s) driven by
    white noise held for hold_s: exp(-lag/tau) times the hold's correction (1 + hold/(3 tau)..)."""
    x = hold_s / tau_s
    return math.exp(-lag_s / tau_s) * (math.cosh(x) - 1) / x / (1 - (1 - math.exp(-x)) / x)


# --- every kind -------------------------------------------------------------------------------

@pytest.mark.parametrize("spec", SPECS)
@pytest.mark.parametrize("duration_s, dt_s, n", [(600, 1e-3, 600_001), (1.0, 0.3, 4), (0, 0.1, 1)])
def test_sample_grid_length_and_dtype(spec: str, duration_s: float, dt_s: float, n: int) -> None:
    u = parse_wind(spec).sample(duration_s, dt_s)
    assert u.dtype == np.float64 and u.shape == (n,)
    assert np.all(u >= 0)


@pytest.mark.parametrize("spec", SPECS)
def test_spec_string_is_kept(spec: str) -> None:
    assert parse_wind(spec).spec == spec


@pytest.mark.parametrize("duration_s, dt_s", [(-1, 0.1), (10, 0), (10, -0.1), (math.nan, 0.1),
                                              (10, math.inf)])
def test_bad_duration_or_step_is_refused(duration_s: float, dt_s: float) -> None:
    with pytest.raises(SpecError, match=r"^wind 'step:10': (duration_s|dt_s) must be"):
        parse_wind("step:10").sample(duration_s, dt_s)


# --- step and sine ----------------------------------------------------------------------------

def test_step_is_constant_from_t0() -> None:
    np.testing.assert_array_equal(parse_wind("step:10").sample(2, 0.5), [10.0] * 5)


def test_sine_values() -> None:
    u = parse_wind("sine:10,2,0.2").sample(10, 0.25)
    assert u[0] == 10.0
    assert u[10] == pytest.approx(10.958851077208406, abs=1e-12)  # t = 2.5 s: 10 + 2 sin(0.5)
    assert u[40] == pytest.approx(11.818594853651363, abs=1e-12)  # t = 10 s: 10 + 2 sin(2)


def test_sine_never_goes_negative() -> None:
    """amp <= mean (a sine that would go negative is refused, see the bad specs below): at
    amp = mean the wind just touches 0 at the troughs and is never clipped."""
    t = np.arange(101) * 0.1
    u = parse_wind("sine:2,2,1").sample(10, 0.1)
    raw = 2 + 2 * np.sin(t)
    assert u.min() >= 0.0 and raw.min() < 0.01
    np.testing.assert_allclose(u, raw, rtol=0, atol=1e-12)


# --- Dryden: MIL-F-8785C parameters -----------------------------------------------------------

def test_dryden_paper_setting() -> None:
    wind = parse_wind("dryden:seed=3")
    assert wind.sigma_u_m_s == pytest.approx(7.258104 * FT_M, rel=1e-6)  # 2.2123 m/s
    assert wind.sigma_u_m_s == pytest.approx(2.2123, abs=1e-4)
    assert wind.length_m == pytest.approx(533.4, rel=1e-12)
    assert wind.tau_s == pytest.approx(59.267, abs=1e-3)
    assert wind.scale * wind.sigma_u_m_s == pytest.approx(1.5486, abs=1e-4)


def test_dryden_low_altitude_formula_at_500_ft() -> None:
    wind = parse_wind("dryden:h_m=152.4")  # 500 ft: 0.177 + 0.000823 h = 0.5885
    assert wind.length_m == pytest.approx(944.657 * FT_M, rel=1e-6)   # 500 / 0.5885^1.2 ft
    assert wind.sigma_u_m_s == pytest.approx(1.854354, rel=1e-6)     # 1.5 / 0.5885^0.4 m/s


def test_dryden_interpolates_between_1000_and_2000_ft() -> None:
    wind = parse_wind("dryden:h_m=457.2")  # 1500 ft, halfway
    # low-altitude end (1000 ft): L = 1000 ft, sigma = 0.1 W20 = 1.5 m/s;
    # high-altitude end (2000 ft): L = 1750 ft, sigma = 6.9625 ft/s from the light row.
    assert wind.length_m == pytest.approx(1375 * FT_M, rel=1e-9)
    assert wind.sigma_u_m_s == pytest.approx((1.5 + 6.9625 * FT_M) / 2, rel=1e-9)


@pytest.mark.parametrize("prob, sigma_ft_s", [("2e-1", 1.698655), ("0.1", 3.385138),
                                              ("1e-2", 7.258104), ("1e-3", 10.316207),
                                              ("1e-4", 15.148622), ("1e-5", 21.467520),
                                              ("1e-6", 26.441831)])
def test_dryden_high_altitude_table_rows(prob: str, sigma_ft_s: float) -> None:
    wind = parse_wind(f"dryden:prob={prob}")  # 3182.4 ft, between the 1750 and 3750 ft columns
    assert wind.sigma_u_m_s == pytest.approx(sigma_ft_s * FT_M, rel=1e-6)


# --- Dryden: statistics -----------------------------------------------------------------------

@pytest.mark.parametrize("spec, dt_s", [
    ("dryden:seed=3", 0.5),                                          # paper: hold 10 steps
    ("dryden:seed=3,h_m=100,scale=1,offset=10,ts=0.5", 0.5),         # low altitude, hold 1 step
    ("dryden:seed=3,h_m=100,scale=1,offset=10,ts=20", 1.0),          # hold comparable to tau
])
def test_dryden_long_run_std_and_correlation_time(spec: str, dt_s: float) -> None:
    wind = parse_wind(spec)
    u = wind.sample(1e6, dt_s)   # about 17 000 (paper) to 34 000 time constants
    hold_s = max(1, round(wind.ts / dt_s)) * dt_s
    assert u.mean() == pytest.approx(wind.offset, abs=0.08)
    assert u.std() == pytest.approx(wind.scale * wind.sigma_u_m_s, rel=0.02)
    lag = round(wind.tau_s / dt_s)
    rho = autocorrelation(u, np.array([lag]))[0]
    assert rho == pytest.approx(held_noise_correlation(lag * dt_s, wind.tau_s, hold_s), abs=0.02)
    lags = np.unique(np.round((hold_s + wind.tau_s * np.linspace(0, 1.5, 16)) / dt_s)).astype(int)
    tau_fit = -1 / np.polyfit(lags * dt_s, np.log(autocorrelation(u, lags)), 1)[0]
    assert tau_fit == pytest.approx(wind.tau_s, rel=0.1)


def test_dryden_paper_correlation_at_tau_is_about_exp_minus_one() -> None:
    wind = parse_wind("dryden:seed=3")
    rho = autocorrelation(wind.sample(1e6, 0.5), np.array([round(wind.tau_s / 0.5)]))[0]
    assert rho == pytest.approx(math.exp(-1), abs=0.03)


def test_dryden_starts_stationary() -> None:
    """Across seeds, the first sample already has the long-run spread: no spin-up from zero."""
    first = np.array([parse_wind(f"dryden:seed={s}").sample(0, 0.5)[0] for s in range(4000)])
    assert first.mean() == pytest.approx(8.0, abs=0.1)
    assert first.std() == pytest.approx(1.5486, rel=0.05)


# --- Kaimal -----------------------------------------------------------------------------------

def test_kaimal_parameters() -> None:
    wind = parse_wind("kaimal:mean=8,ti=0.25,seed=1")
    assert wind.sigma_m_s == 2.0
    assert wind.length_m == pytest.approx(56.7)                      # 8.1 * 0.7 * 10 m
    assert parse_wind("kaimal:mean=8,ti=0.25,z=80").length_m == pytest.approx(340.2)  # 8.1 * 42
    # one-sided spectrum integrates to sigma^2
    f = np.logspace(-6, 6, 200_001)
    assert np.trapezoid(wind.psd(f), f) == pytest.approx(4.0, rel=1e-3)


def test_kaimal_std_mean_and_inertial_slope() -> None:
    wind = parse_wind("kaimal:mean=8,ti=0.25,seed=1")
    u = wind.sample(3600, 0.01)
    assert u.mean() == pytest.approx(8.0, abs=0.05)
    assert u.std() == pytest.approx(0.25 * 8, rel=0.03)
    f, psd = welch(u, fs=100, nperseg=4096)
    inertial = (f >= 1) & (f <= 10)                                  # 6 f L/U from 43 to 425
    slope = np.polyfit(np.log(f[inertial]), np.log(psd[inertial]), 1)[0]
    assert slope == pytest.approx(-5 / 3, abs=0.04)
    band = (f >= 0.1) & (f <= 10)
    assert np.mean(psd[band] / wind.psd(f[band])) == pytest.approx(1.0, rel=0.05)


# --- determinism ------------------------------------------------------------------------------

@pytest.mark.parametrize("spec, other", [("dryden:seed=3", "dryden:seed=4"),
                                         ("kaimal:mean=8,ti=0.25,seed=1",
                                          "kaimal:mean=8,ti=0.25,seed=2")])
def test_random_winds_are_seeded(spec: str, other: str) -> None:
    wind = parse_wind(spec)
    first = wind.sample(600, 0.01)
    np.testing.assert_array_equal(first, wind.sample(600, 0.01))
    np.testing.assert_array_equal(first, parse_wind(spec).sample(600, 0.01))
    assert np.abs(first - parse_wind(other).sample(600, 0.01)).max() > 0.5


def test_missing_seed_means_seed_zero() -> None:
    np.testing.assert_array_equal(parse_wind("dryden").sample(100, 0.1),
                                  parse_wind("dryden:seed=0").sample(100, 0.1))


# --- files ------------------------------------------------------------------------------------

def test_file_is_resampled_linearly_and_holds_its_ends(tmp_path: Path) -> None:
    path = write_csv(tmp_path, "t,u\n1, 2\n 2 ,4\n4,8\n\n")
    u = parse_wind(f"file:{path}").sample(5, 0.5)
    np.testing.assert_allclose(u, [2, 2, 2, 3, 4, 5, 6, 7, 8, 8, 8], rtol=0, atol=1e-12)


def test_file_columns_found_by_header_name(tmp_path: Path) -> None:
    path = write_csv(tmp_path, "u,note,t\n3,a,0\n5,b,2\n")
    np.testing.assert_allclose(parse_wind(f"file:{path}").sample(2, 1), [3, 4, 5])


@pytest.mark.parametrize("text, line, problem", [
    ("", 1, "file is empty"),
    ("\n\n", 1, "file is empty"),
    ("time,speed\n0,1\n", 1, "header must name columns t and u"),
    ("t\n0\n", 1, "header must name columns t and u"),
    ("t,u\n", 1, "no data rows"),
    ("t,u\n0,1\n1\n", 3, "expected 2 columns, got 1"),
    ("t,u\n0,1\n1,fast\n", 3, "u 'fast' is not a number"),
    ("t,u\n0,1\nx,2\n", 3, "t 'x' is not a number"),
    ("t,u\n0,1\n1,nan\n", 3, "u is nan"),
    ("t,u\n0,1\ninf,1\n", 3, "t is inf"),
    ("t,u\n0,1\n2,1\n2,1\n", 4, "not after the previous"),
    ("t,u\n0,1\n\n2,1\n1,1\n", 5, "not after the previous"),
    ("t,u\n0,1\n1,-0.5\n", 3, "negative wind speed -0.5 m/s"),
])
def test_bad_file_names_file_line_and_problem(tmp_path: Path, text: str, line: int,
                                              problem: str) -> None:
    path = write_csv(tmp_path, text, "bad.csv")
    with pytest.raises(SpecError) as excinfo:
        parse_wind(f"file:{path}")
    message = str(excinfo.value)
    assert message.startswith(f"wind file '{path}', line {line}: ")
    assert problem in message
    assert "\n" not in message


def test_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match=r"wind file '.*nowhere\.csv': cannot read it"):
        parse_wind(f"file:{tmp_path / 'nowhere.csv'}")


# --- bad specs --------------------------------------------------------------------------------

@pytest.mark.parametrize("spec, problem", [
    ("", "unknown kind ''"),
    ("gust:10", "unknown kind 'gust'"),
    ("step", "expected 1 comma-separated number(s)"),
    ("step:10,2", "expected 1 comma-separated number(s)"),
    ("step:ten", "the amplitude 'ten' is not a number"),
    ("step:-1", "the amplitude must be within 0 .. 40 m/s, got -1"),
    ("step:nan", "the amplitude must be finite"),
    ("sine:10,2", "expected 3 comma-separated number(s) (mean, amp, omega), got 2"),
    ("sine:10,-2,0.2", "amp must be within 0 .. mean = 10 m/s"),
    ("dryden:sed=3", "unknown key 'sed' (keys: seed, h_m, v_m_s, w20, prob, ts, scale, offset)"),
    ("dryden:seed=3,seed=4", "key 'seed' given twice"),
    ("dryden:seed", "expected KEY=VALUE, got 'seed'"),
    ("dryden:seed=3,", "expected KEY=VALUE, got ''"),
    ("dryden:seed=-1", "seed must be an integer within 0 .. 4294967295, got '-1'"),
    ("dryden:seed=1.5", "seed must be an integer within 0 .. 4294967295"),
    ("dryden:prob=0.05", "prob must be one of 0.2 0.1 0.01 0.001 0.0001 1e-05 1e-06"),
    ("dryden:h_m=2", "h_m must be within 3.048 .. 24384 m"),
    ("dryden:h_m=30000", "h_m must be within"),
    ("dryden:v_m_s=0", "v_m_s must be within 1 .. 40 m/s, got 0"),
    ("dryden:ts=0", "ts must be within 0.1 .. 3600 s, got 0"),
    ("dryden:scale=-0.7", "scale must be within 0 .. 5, got -0.7"),
    ("kaimal:ti=0.25", "missing required key(s) mean"),
    ("kaimal:mean=8", "missing required key(s) ti"),
    ("kaimal:mean=8,ti=0.7", "ti must be within 0.05 .. 0.35, got 0.7"),
    ("kaimal:mean=0,ti=0.2", "mean must be within 0.5 .. 10 m/s, got 0"),
    ("kaimal:mean=8,ti=0.2,z=-10", "z must be within 1 .. 150 m, got -10"),
    ("kaimal:mean=8,ti=0.2,h_m=10", "unknown key 'h_m' (keys: mean, ti, z, seed)"),
    ("file:", "expected file:PATH.csv"),
])
def test_bad_spec_is_refused(spec: str, problem: str) -> None:
    with pytest.raises(SpecError) as excinfo:
        parse_wind(spec)
    message = str(excinfo.value)
    assert message.startswith(f"wind spec {spec!r}: ")
    assert problem in message
    assert "\n" not in message
