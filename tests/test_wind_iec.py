"""The IEC wind conditions and the ramp (plant_emulator/winds/iec_wind.py, plant_emulator/winds/wind.py)
against their formulas in docs/wind.md, their bad input, and the start from standstill."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbc.errors import SpecError
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams
from plant_emulator.winds.wind import parse_wind

DT_S = 1e-3
D_M = 2 * PlantParams().r_r_m          # the rotor diameter, 1 m
Z_HUB_M = PlantParams().hub_height_m   # 10 m
V_REF_M_S = {"I": 50.0, "II": 42.5, "III": 37.5, "IV": 30.0}


def ntm_sigma_61400_2(v_hub: float, i15: float = 0.18, a: float = 2.0) -> float:
    return i15 * (15 + a * v_hub) / (a + 1)


def ntm_sigma_61400_1(v_hub: float, i_ref: float = 0.18) -> float:
    return i_ref * (0.75 * v_hub + 5.6)


def etm_sigma(v_hub: float, v_ave: float, i_ref: float = 0.18) -> float:
    return 2 * i_ref * (0.072 * (v_ave / 2 + 3) * (v_hub / 2 - 4) + 10)


def times(u: np.ndarray) -> np.ndarray:
    return np.arange(len(u)) * DT_S


# --- EOG ----------------------------------------------------------------------------------------

EOG_TAU_MIN = 0.2340578597937307   # the dips of sin(3 pi x)(1 - cos(2 pi x)) on [0, 1]: x, 1 - x
EOG_F_MAX = 0.7244860247099318     # its value there; its minimum is -2 at x = 1/2


@pytest.mark.parametrize("extra, v_gust, period_s", [
    ("", 4.8 * ntm_sigma_61400_2(10.5) / (1 + 0.1 * D_M / (0.7 * Z_HUB_M)), 10.5),
    (",years=50", 6.4 * ntm_sigma_61400_2(10.5) / (1 + 0.1 * D_M / (0.7 * Z_HUB_M)), 14.0),
    (",form=61400-1", min(1.35 * (0.8 * 1.4 * 42.5 - 10.5),
                          3.3 * ntm_sigma_61400_1(10.5) / (1 + 0.1 * D_M / (0.7 * Z_HUB_M))),
     10.5),
])
def test_eog_is_its_formula_with_its_extremes(extra: str, v_gust: float, period_s: float) -> None:
    wind = parse_wind(f"iec:eog,class=II,v_hub=10.5,t0=30{extra}")
    assert wind.v_gust_m_s == pytest.approx(v_gust, rel=1e-12)
    u = wind.sample(60, DT_S)
    t = times(u)
    tau = np.clip(t - 30, 0, period_s)
    expected = 10.5 - 0.37 * v_gust * np.sin(3 * math.pi * tau / period_s) * (
        1 - np.cos(2 * math.pi * tau / period_s))
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-12)
    assert np.all(u[t < 30] == 10.5) and np.all(u[t > 30 + period_s] == pytest.approx(10.5))
    assert u.max() == pytest.approx(10.5 + 0.74 * v_gust, abs=1e-9)
    assert t[u.argmax()] == pytest.approx(30 + period_s / 2, abs=DT_S)
    assert u.min() == pytest.approx(10.5 - 0.37 * v_gust * EOG_F_MAX, abs=1e-5)
    first_dip = t[np.argmin(np.where(t < 30 + period_s / 2, u, np.inf))]
    assert first_dip == pytest.approx(30 + EOG_TAU_MIN * period_s, abs=DT_S)
    second_dip = t[np.argmin(np.where(t > 30 + period_s / 2, u, np.inf))]
    assert second_dip == pytest.approx(30 + (1 - EOG_TAU_MIN) * period_s, abs=DT_S)


def test_eog_is_the_same_gust_in_every_class_in_the_small_turbine_form() -> None:
    """I_15 and a are the same in classes I..IV, so the 61400-2 form's gust is too."""
    gusts = {parse_wind(f"iec:eog,class={k},v_hub=10.5").v_gust_m_s for k in V_REF_M_S}
    assert len(gusts) == 1


def test_eog_with_a_seed_rides_on_ntm_turbulence() -> None:
    plain = parse_wind("iec:eog,class=II,v_hub=11,t0=30").sample(120, DT_S)
    gusty = parse_wind("iec:eog,class=II,v_hub=11,t0=30,seed=1").sample(120, DT_S)
    ntm = parse_wind("iec:ntm,class=II,v_hub=11,seed=1").sample(120, DT_S)
    np.testing.assert_allclose(gusty, np.maximum(plain + ntm - 11, 0), rtol=0, atol=1e-9)


# --- NTM and ETM --------------------------------------------------------------------------------

@pytest.mark.parametrize("form, sigma", [("61400-2", ntm_sigma_61400_2(10)),
                                         ("61400-1", ntm_sigma_61400_1(10))])
def test_ntm_sigma_over_long_seeds_is_the_formula(form: str, sigma: float) -> None:
    """Ten 600 s records: their pooled standard deviation within 3 % of sigma_1 (a record holds
    the spectrum above 1 / 600 s only, so it falls short by about 1 %)."""
    winds = [parse_wind(f"iec:ntm,class=II,v_hub=10,form={form},seed={s}") for s in range(10)]
    assert winds[0].sigma_m_s == pytest.approx(sigma, rel=1e-12)
    u = np.concatenate([w.sample(600, DT_S) for w in winds])
    assert u.mean() == pytest.approx(10, abs=0.05)
    assert u.std() == pytest.approx(sigma, rel=0.03)


def test_etm_sigma_exceeds_ntm_sigma() -> None:
    for k, v_ave in zip(V_REF_M_S, (10.0, 8.5, 7.5, 6.0)):
        for v_hub in (3.0, 10.5, 15.0):
            etm = parse_wind(f"iec:etm,class={k},v_hub={v_hub}")
            assert etm.sigma_m_s == pytest.approx(etm_sigma(v_hub, v_ave), rel=1e-12)
            for form in ("61400-2", "61400-1"):
                ntm = parse_wind(f"iec:ntm,class={k},v_hub={v_hub},form={form}")
                assert etm.sigma_m_s > ntm.sigma_m_s
    etm = np.concatenate([parse_wind(f"iec:etm,class=IV,v_hub=8,seed={s}").sample(600, DT_S)
                          for s in range(3)])
    ntm = np.concatenate([parse_wind(f"iec:ntm,class=IV,v_hub=8,seed={s}").sample(600, DT_S)
                          for s in range(3)])
    assert etm.std() > 1.3 * ntm.std()


def test_class_s_takes_its_values() -> None:
    wind = parse_wind("iec:ntm,class=S,v_ref=20,v_ave=5,i15=0.1,a=3,v_hub=6")
    assert wind.sigma_m_s == pytest.approx(ntm_sigma_61400_2(6, 0.1, 3), rel=1e-12)
    assert parse_wind("iec:ntm,class=S,v_ref=20,v_ave=5,i15=0.1,v_hub=6").a == 2.0


# --- ECD, EWM, ramp -----------------------------------------------------------------------------

def test_ecd_rises_15_m_s_over_10_s() -> None:
    u = parse_wind("iec:ecd,class=III,v_hub=10,t0=20").sample(60, DT_S)
    t = times(u)
    tau = np.clip(t - 20, 0, 10)
    np.testing.assert_allclose(u, 10 + 7.5 * (1 - np.cos(math.pi * tau / 10)), rtol=0, atol=1e-12)
    assert np.all(u[t <= 20] == 10) and np.all(u[t >= 30] == 25)
    assert u[round(25 / DT_S)] == pytest.approx(17.5, abs=1e-12)


@pytest.mark.parametrize("spec, level", [("iec:ewm,class=IV", 0.8 * 1.4 * 30),
                                         ("iec:ewm,class=S,v_ref=25,years=50", 1.4 * 25)])
def test_ewm_is_its_steady_level(spec: str, level: float) -> None:
    np.testing.assert_allclose(parse_wind(spec).sample(600, DT_S), level, rtol=1e-15)


def test_ewm_beyond_the_model_range_is_refused() -> None:
    """Classes I..III's V_e1 (56, 47.6, 42 m/s) lie above the model's 40 m/s."""
    for k in ("I", "II", "III"):
        with pytest.raises(SpecError, match=r"generated wind reaches 4[0-9.]*|5[0-9.]* m/s"):
            parse_wind(f"iec:ewm,class={k}").sample(600, DT_S)


def test_ramp_values() -> None:
    u = parse_wind("ramp:2,12,0.5,10").sample(60, DT_S)
    t = times(u)
    np.testing.assert_allclose(u, np.clip(2 + 0.5 * (t - 10), 2, 12), rtol=0, atol=1e-12)
    down = parse_wind("ramp:12,3,2").sample(10, DT_S)
    np.testing.assert_allclose(down, np.clip(12 - 2 * times(down), 3, 12), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(parse_wind("ramp:7,7,1").sample(5, DT_S), 7.0)


def test_plant_geometry_comes_from_the_plant_parameters() -> None:
    wind = parse_wind("iec:ntm,class=I,v_hub=8")
    assert (wind.rotor_diameter_m, wind.hub_height_m) == (D_M, Z_HUB_M)
    assert wind.lambda1_m == pytest.approx(0.7 * Z_HUB_M)


def test_start_from_standstill() -> None:
    """--plant omega0_rad_s=0 starts the rotor at rest; it starts itself (C_q(0) > 0)."""
    plant = PlantParams.from_knobs("omega0_rad_s=0", noise=False)
    run = Scenario("ramp:0,8,0.5", 40, plant).run("kw2", record=True)
    assert run.column("omega_rad_s")[0] == 0.0
    assert run.metrics["max_omega_rad_s"] > 15
    assert PlantParams.from_knobs().omega0_rad_s == 1.0


# --- bad input ----------------------------------------------------------------------------------

BAD = [
    ("iec:eog,class=V,v_hub=10", "unknown class 'V' (classes: I, II, III, IV, S)"),
    ("iec:eog,v_hub=10", "missing required key class"),
    ("iec:eog,class=II,v_hub=30", "v_hub must be within 1 .. 21.25 m/s"),
    ("iec:ntm,class=IV,v_hub=0.5", "v_hub must be within 1 .. 15 m/s"),
    ("iec:ntm,class=II", "missing required key v_hub"),
    ("iec:eog,class=II,v_hub=10,t0=-1", "t0 must be >= 0 s, got -1"),
    ("iec:eog,class=II,v_hub=10,t0=145", "t0 must be <= 139.5 s"),
    ("iec:ecd,class=II,v_hub=10,t0=1e9", "t0 must be <= 140 s"),
    ("iec:ecd,class=II,v_hub=10,t0=141", "t0 must be <= 140 s"),
    ("ramp:0,10,1,200", "t0 must be within the run's 0 .. 150 s"),
    ("ramp:0,10,1,-1", "t0 must be >= 0 s"),
    ("ramp:0,10,0", "rate must be > 0 and <= 20 m/s per s, got 0"),
    ("ramp:0,10,-2", "rate must be > 0"),
    ("ramp:0,10,25", "rate must be > 0 and <= 20 m/s per s, got 25"),
    ("ramp:0,50,1", "to must be within 0 .. 40 m/s"),
    ("ramp:0,10", "expected 3 .. 4 comma-separated number(s) (from, to, rate[, t0]), got 2"),
    ("ramp:0,10,inf", "rate must be finite"),
    ("iec:ntm,class=II,v_hub=nan", "v_hub must be finite"),
    ("iec:eog,class=II,v_hub=10,t0=inf", "t0 must be finite"),
    ("iec:ntm,class=II,v_hub=10,t0=3", "unknown key 't0' (keys: class, v_hub, seed, form"),
    ("iec:ewm,class=IV,v_hub=10", "unknown key 'v_hub' (keys: class, years, v_ref)"),
    ("iec:ntm,class=II,v_hub=10,vhub=3", "unknown key 'vhub'"),
    ("iec:ntm,class=II,v_hub=10,v_hub=11", "key 'v_hub' given twice"),
    ("iec:ntm,class=II,v_hub=10,seed=-1", "seed must be an integer"),
    ("iec:ntm,class=II,v_ref=40,v_hub=3", "v_ref is set by class II; only class=S takes it"),
    ("iec:ntm,class=S,v_hub=3", "class=S needs v_ref, v_ave, i15"),
    ("iec:ntm,class=S,v_ref=5,v_ave=3,i15=0.1,v_hub=3", "v_ref must be within 10 .. 70 m/s"),
    ("iec:ntm,class=S,v_ref=20,v_ave=3,i15=0.9,v_hub=3", "i15 must be within 0.05 .. 0.35"),
    ("iec:ntm,class=II,v_hub=10,form=61400-3", "unknown form '61400-3' (forms: 61400-2, 61400-1)"),
    ("iec:eog,class=II,v_hub=10,years=10", "years must be 1 or 50, got 10"),
    ("iec:eog,class=II,v_hub=10,form=61400-1,years=50", "years must be 1 with form=61400-1"),
    ("iec:edc,class=II,v_hub=10",
     "unknown IEC condition 'edc' (conditions: ntm, etm, eog, ecd, ewm)"),
    ("iec:ewm,class=I", "the generated wind reaches 56 m/s"),
    ("gust:10", "unknown kind 'gust' (kinds: step, sine, ramp, dryden, kaimal, iec, file)"),
]


@pytest.mark.parametrize("spec, needle", BAD)
def test_bad_wind_is_one_line(spec: str, needle: str) -> None:
    with pytest.raises(SpecError) as info:
        parse_wind(spec).sample(150, DT_S)
    message = str(info.value)
    assert needle in message and "\n" not in message and spec in message


@pytest.mark.parametrize("spec, needle", [BAD[0], BAD[2], BAD[6], BAD[11], BAD[19], BAD[32]])
def test_bad_wind_at_the_command_line(cli, spec: str, needle: str) -> None:
    status, out, err = cli("simulate", "--wind", spec, "--controller", "kw2")
    assert status == 2 and out == ""
    assert len(err.splitlines()) == 1 and needle in err


def test_bad_start_knob_at_the_command_line(cli) -> None:
    status, _, err = cli("simulate", "--wind", "ramp:0,8,1", "--controller", "kw2",
                         "--plant", "omega0_rad_s=-1")
    assert status == 2 and len(err.splitlines()) == 1
    assert "plant knob 'omega0_rad_s': -1 is outside its valid range 0 .. 40" in err


def test_default_t0_outside_a_short_run_at_the_command_line(cli) -> None:
    """The EOG's default t0 = 60 s does not fit a 30 s run: refused before the run."""
    status, _, err = cli("simulate", "--wind", "iec:eog,class=II,v_hub=10", "--controller", "kw2",
                         "--duration", "30")
    assert status == 2 and len(err.splitlines()) == 1 and "t0 must be <= 19.5 s" in err
