"""Issue 14, physics: random winds and plants inside the valid ranges give finite figures that
obey the plant's energy balance; just outside, a one-line SpecError that names the input.

The balance (plant_emulator.plant.energy_balance, docs/plant-model.md "Valid ranges"):
E_aero = E_elec + E_friction + E_copper + (ke_end - ke_0), the kernel's accumulators A_EAERO,
A_EELEC, A_EFRIC, A_ECU and the rotor's kinetic energy. Short runs (2-5 s) keep the file fast.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.policies import SIGMA_RANGE, WEIGHT_MAX, rbf_policy
from dbc.errors import SpecError
from learner.sim.simulator import Scenario
from plant_emulator.params import KNOB_RANGES, P_J, PlantParams
from plant_emulator.plant import energy_balance
from plant_emulator.winds.turbulence import (
    _HIGH_ALT_SIGMA_FT_S,
    DRYDEN_SCALE_RANGE,
    DRYDEN_TS_RANGE_S,
    DRYDEN_V_RANGE_M_S,
    DRYDEN_W20_RANGE_M_S,
    FT_M,
    KAIMAL_MEAN_RANGE_M_S,
    KAIMAL_TI_RANGE,
    KAIMAL_Z_RANGE_M,
)
from plant_emulator.winds.wind import SINE_OMEGA_MAX_RAD_S
from plant_emulator.winds.wind_checks import WIND_MAX_M_S
from tests.conftest import constant_current_policy

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # issue 14, item 6

# every wind of the ranges closes the balance to 1e-8 .. 3e-4 of the energy scale (measured
# worst: 8.5e-5, an instant fall from 20 to 0.3 m/s at a knob corner, tests/test_wind_files.py;
# 4.2e-5 over 150 random Kaimal runs of 5 s at ti 0.25 .. 0.35). Half the run's own
# BALANCE_TOLERANCE: these winds never come near it.
SMOOTH_TOLERANCE = 5e-3
DRYDEN_H_RANGE_M = (10 * FT_M, 80000 * FT_M)
PROBS = sorted(_HIGH_ALT_SIGMA_FT_S)
RBF_SHIPPED = rbf_policy(np.array([26.5, 22.3, 18.8, 7.6, 18.9, 24.2,
                                   -4.53, 0.05, -5.53, 4.88, -5.20, 11.5]))
CONTROLLERS = ["kw2", "mppt1", constant_current_policy(0.0), constant_current_policy(10.0),
               RBF_SHIPPED]
FAST = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def within(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Floats in [lo, hi], both ends included (hypothesis tries them)."""
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def knobs() -> st.SearchStrategy[str]:
    """A --plant string with every knob inside its range."""
    return st.fixed_dictionaries({k: within(lo, hi) for k, (lo, hi) in KNOB_RANGES.items()}).map(
        lambda d: ",".join(f"{k}={v!r}" for k, v in d.items()))


seeds = st.integers(0, 2**32 - 1)
step_winds = within(0.0, WIND_MAX_M_S).map(lambda a: f"step:{a!r}")


@st.composite
def sine_winds(draw) -> str:
    mean = draw(within(0.0, WIND_MAX_M_S))
    amp = draw(within(0.0, min(mean, WIND_MAX_M_S - mean)))
    return f"sine:{mean!r},{amp!r},{draw(within(0.0, SINE_OMEGA_MAX_RAD_S))!r}"


@st.composite
def dryden_winds(draw) -> str:
    keys = {"seed": draw(seeds), "h_m": draw(within(*DRYDEN_H_RANGE_M)),
            "v_m_s": draw(within(*DRYDEN_V_RANGE_M_S)), "w20": draw(within(*DRYDEN_W20_RANGE_M_S)),
            "prob": draw(st.sampled_from(PROBS)), "ts": draw(within(*DRYDEN_TS_RANGE_S)),
            "scale": draw(within(*DRYDEN_SCALE_RANGE)), "offset": draw(within(0.0, WIND_MAX_M_S))}
    return "dryden:" + ",".join(f"{k}={v!r}" for k, v in keys.items())


@st.composite
def kaimal_winds(draw) -> str:
    mean = draw(within(*KAIMAL_MEAN_RANGE_M_S))
    return (f"kaimal:mean={mean!r},ti={draw(within(*KAIMAL_TI_RANGE))!r},"
            f"z={draw(within(*KAIMAL_Z_RANGE_M))!r},seed={draw(seeds)}")


@st.composite
def file_rows(draw) -> list[tuple[float, float]]:
    """Rows of a wind file inside the range 0 .. 40 m/s, rising or falling at any rate."""
    t, u = draw(within(-1.0, 1.0)), draw(within(0.0, WIND_MAX_M_S))
    rows = [(t, u)]
    for _ in range(draw(st.integers(0, 8))):
        t, u = t + draw(within(1e-3, 2.0)), draw(within(0.0, WIND_MAX_M_S))
        rows.append((t, u))
    return rows


def write_rows(rows: list[tuple[float, float]]) -> str:
    path = Path(tempfile.mkdtemp(prefix="wind-")) / "wind.csv"
    path.write_text("t,u\n" + "".join(f"{t!r},{u!r}\n" for t, u in rows))
    return f"file:{path}"


def assert_sound(wind: str, plant_knobs: str, duration_s: float, controller,
                 tolerance: float) -> None:
    """Inside the ranges: a result whose floats are finite and whose energy balance closes."""
    plant = PlantParams.from_knobs(plant_knobs)
    try:
        scenario = Scenario(wind, duration_s, plant, seed=3)
    except SpecError as exc:  # only a generated wind that left 0 .. 40 m/s may be refused
        assert "the generated wind reaches" in str(exc), exc
        return
    assert scenario.u.min() >= 0.0 and scenario.u.max() <= WIND_MAX_M_S
    m = scenario.run(controller).metrics
    for key, value in m.items():
        assert not isinstance(value, float) or math.isfinite(value), (key, value)
    residual, scale = energy_balance(m, 0.5 * scenario.p[P_J] * plant.omega0_rad_s**2)
    assert abs(residual) <= tolerance * scale, (residual, scale)
    assert m["max_omega_rad_s"] >= 0.0 and m["max_voltage_V"] < 1e4


@FAST
@given(wind=st.one_of(step_winds, sine_winds(), dryden_winds()), plant=knobs(),
       duration=within(2.0, 5.0), controller=st.sampled_from(CONTROLLERS))
def test_inside_the_ranges_figures_are_finite_and_balanced(wind, plant, duration, controller):
    assert_sound(wind, plant, duration, controller, SMOOTH_TOLERANCE)


@FAST
@given(rows=file_rows(), plant=knobs(), controller=st.sampled_from(CONTROLLERS))
def test_inside_the_ranges_file_winds_are_finite_and_balanced(rows, plant, controller):
    assert_sound(write_rows(rows), plant, 3.0, controller, SMOOTH_TOLERANCE)


@FAST
@given(wind=kaimal_winds(), plant=knobs(), duration=within(2.0, 5.0),
       controller=st.sampled_from(CONTROLLERS))
def test_inside_the_ranges_kaimal_is_finite_and_balanced(wind, plant, duration, controller):
    """Kaimal's 1 ms record can fall to near 0 within a few steps while the rotor is fast; beyond
    the C_p fit the rotor's lift and drag keep the step sound (docs/plant-model.md), where the
    fit's lambda^5 torque used to break a rare run near the top of the ranges."""
    assert_sound(wind, plant, duration, controller, SMOOTH_TOLERANCE)


# ---- just outside: one line naming the input ---------------------------------------------

def beyond(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Values just outside [lo, hi] (within 50 % of the range's size, and the next floats)."""
    span = hi - lo
    return st.one_of(st.just(math.nextafter(hi, math.inf)), within(hi, hi + 0.5 * span + 1.0),
                     st.just(math.nextafter(lo, -math.inf)), within(lo - 0.5 * span - 1.0, lo)
                     ).filter(lambda v: not lo <= v <= hi)


@st.composite
def outside_wind(draw) -> tuple[str, str, float]:
    """(spec, the parameter's name in the message, value) with ONE parameter outside."""
    case = draw(st.sampled_from(["step", "mean", "amp", "omega", "v_m_s", "w20", "ts", "scale",
                                 "offset", "h_m", "kmean", "ti", "z"]))
    if case == "step":
        a = draw(beyond(0.0, WIND_MAX_M_S))
        return f"step:{a!r}", "the amplitude", a
    if case in ("mean", "amp", "omega"):
        mean, amp, omega = 10.0, 2.0, 0.2
        if case == "mean":
            mean = draw(beyond(0.0, WIND_MAX_M_S))
            amp = min(amp, abs(mean))
        elif case == "amp":
            amp = draw(beyond(0.0, mean))
        else:
            omega = draw(beyond(0.0, SINE_OMEGA_MAX_RAD_S))
        value = {"mean": mean, "amp": amp, "omega": omega}[case]
        return f"sine:{mean!r},{amp!r},{omega!r}", case, value
    if case == "kmean":
        mean = draw(beyond(*KAIMAL_MEAN_RANGE_M_S))
        return f"kaimal:mean={mean!r},ti=0.2", "mean", mean
    if case in ("ti", "z"):
        rng = {"ti": KAIMAL_TI_RANGE, "z": KAIMAL_Z_RANGE_M}[case]
        v = draw(beyond(*rng))
        return f"kaimal:mean=8,ti=0.2,{case}={v!r}".replace("ti=0.2,ti", "ti"), case, v
    rng = {"v_m_s": DRYDEN_V_RANGE_M_S, "w20": DRYDEN_W20_RANGE_M_S, "ts": DRYDEN_TS_RANGE_S,
           "scale": DRYDEN_SCALE_RANGE, "offset": (0.0, WIND_MAX_M_S),
           "h_m": DRYDEN_H_RANGE_M}[case]
    v = draw(beyond(*rng))
    return f"dryden:{case}={v!r}", case, v


def assert_one_line(exc: pytest.ExceptionInfo, *needles: str) -> None:
    message = str(exc.value)
    assert "\n" not in message and "Traceback" not in message, message
    for needle in needles:
        assert needle in message, (needle, message)


@FAST
@given(case=outside_wind())
def test_just_outside_a_wind_range_is_one_line_naming_it(case):
    spec, name, value = case
    with pytest.raises(SpecError) as exc:
        Scenario(spec, 2.0)
    assert_one_line(exc, spec, name, f"{value:g}")


@FAST
@given(data=st.data())
def test_just_outside_a_knob_range_is_one_line_naming_it(data):
    knob = data.draw(st.sampled_from(sorted(KNOB_RANGES)))
    value = data.draw(beyond(*KNOB_RANGES[knob]))
    with pytest.raises(SpecError) as exc:
        PlantParams.from_knobs(f"{knob}={value!r}")
    assert_one_line(exc, f"'{knob}'", "valid range")


@FAST
@given(rows=file_rows(), at=st.integers(0, 8), speed=beyond(0.0, WIND_MAX_M_S))
def test_a_file_row_outside_the_range_names_file_and_line(rows, at, speed):
    at = min(at, len(rows) - 1)
    rows = [(t, speed if i == at else u) for i, (t, u) in enumerate(rows)]
    spec = write_rows(rows)
    with pytest.raises(SpecError) as exc:
        Scenario(spec, 2.0)
    assert_one_line(exc, spec[5:], "line ")


@FAST
@given(sigma=st.one_of(beyond(*SIGMA_RANGE), st.just(0.0), st.just(1e-300)),
       weight=st.one_of(st.none(), beyond(-WEIGHT_MAX, WEIGHT_MAX)))
def test_a_theta_outside_its_ranges_is_refused_before_it_runs(sigma, weight):
    theta = np.array([20.0] * 6 + [1.0] * 6)
    if weight is None:
        theta[2] = sigma
    else:
        theta[8] = weight
    with pytest.raises(SpecError) as exc:
        rbf_policy(theta)
    assert_one_line(exc, "sigma_3" if weight is None else "weight 3")


@pytest.mark.parametrize("sigma", SIGMA_RANGE)
def test_the_extreme_sigmas_of_the_range_run_without_warnings(sigma):
    """Item 6: at the ends of SIGMA_RANGE no RuntimeWarning (an error in this file)."""
    theta = np.array([sigma] * 6 + [WEIGHT_MAX, -WEIGHT_MAX] * 3)
    assert_sound("sine:10,2,0.2", "", 3.0, rbf_policy(theta), SMOOTH_TOLERANCE)
