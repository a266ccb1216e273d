"""The digital twin (learner/twin/identify.py): the knobs of an aged rotor identified from its log.

Logs: offline runs of rlmcmc on a training wind (learner.logs.logsignals.run_from_scenario: the readings
the plant node puts on the bus, the same kernel and noise draws), 300 s each of an aged rotor on a
Dryden and on a gusty Kaimal wind and of the nominal rotor; a short lockstep run on the virtual bus
checks that a real log reads the same.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dbc.errors import SpecError
from learner.logs.logsignals import run_from_scenario, window_signals
from learner.logs.logwindows import cut_windows
from learner.sim.simulator import Scenario
from learner.twin.fit_data import fit_data, fit_ticks
from learner.twin.fit_figure import fit_figure
from learner.twin.identify import ACCURACY_KNOBS, identify
from learner.twin.twin import KNOBS, Twin
from plant_emulator.params import PlantParams

AGED = "inertia=1.3,cp_amp=0.9,tsr_scale=1.15,friction=2"
WIND = "dryden:seed=1004"


def rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def offline_run(knobs: str, duration_s: float, wind: str = WIND, seed: int = 7):
    scenario = Scenario(wind, duration_s, PlantParams.from_knobs(knobs), seed=seed)
    return run_from_scenario(scenario, scenario.run("rlmcmc", record=True), knobs)


@pytest.fixture(scope="module")
def aged():
    run = offline_run(AGED, 300.0)
    return run, identify([run])


@pytest.fixture(scope="module")
def nominal():
    run = offline_run("", 300.0, wind="dryden:seed=1005")
    return run, identify([run])


def test_aged_rotor_is_identified_within_tolerance_and_its_interval_holds_the_truth(aged):
    _, twin = aged
    truth = PlantParams.from_knobs(AGED)
    assert twin.truth == {k: getattr(truth, k) for k in KNOBS}
    cmp = twin.comparison()
    for k in ACCURACY_KNOBS:
        assert abs(cmp[k]["rel_error"]) < 0.02, (k, cmp[k])
        assert cmp[k]["in_interval"], (k, cmp[k])          # value +- 3 SE holds the truth
        assert 0 < twin.se[k] < 0.02 * twin.knobs[k]
    assert abs(cmp["friction"]["rel_error"]) < 0.2
    # the twin explains the log far better than the nominal plant, down to the sensor noise
    assert twin.residual_rms_rad_s < 0.07
    assert twin.fit["residual_rms_start_rad_s"] > 0.2
    assert twin.windows_used == 5 and twin.fit["segments"] == 60
    assert twin.fit["ticks_left_out"] == 0 and twin.fit["simex"]["applied"]
    assert twin.plant_params() == PlantParams(**{k: twin.knobs[k] for k in KNOBS})


def test_gusty_wind_leaves_out_its_lulls_and_still_identifies_the_aged_rotor():
    """On a Kaimal wind of turbulence intensity 0.3 the lulls (omega high, U low: tip-speed
    ratios where T_w is steep in U) are left out of the fit; the rest identifies the rotor."""
    run = offline_run(AGED, 300.0, wind="kaimal:mean=7,ti=0.3,seed=1008")
    twin = identify([run])
    left_out = twin.fit["ticks_left_out"]
    assert 0.02 < left_out / (twin.fit["ticks"] + left_out) < 0.2
    for k in ACCURACY_KNOBS:
        cmp = twin.comparison()[k]
        assert abs(cmp["rel_error"]) < 0.02 and cmp["in_interval"], (k, cmp)


def test_fit_ticks_leave_out_lulls_and_low_wind():
    omega = np.array([20.0, 20.0, 20.0, 5.0, np.nan])
    wind = np.array([8.0, 5.0, 1.0, 1.5, 8.0])   # x = 1.25, 2.0, 10, 1.7 (but U < 2 m/s), -
    assert fit_ticks(omega, wind, 1.0).tolist() == [True, False, False, False, False]
    assert fit_ticks(omega, wind, 1.15).tolist() == [True, True, False, False, False]


def test_nominal_rotor_is_identified_within_two_percent(nominal):
    _, twin = nominal
    for k in ACCURACY_KNOBS:
        assert abs(twin.knobs[k] - 1.0) < 0.02, (k, twin.knobs[k])
        assert twin.comparison()[k]["in_interval"]


@pytest.mark.slow
def test_friction_of_the_nominal_rotor_is_within_two_percent_from_two_hours_of_log_not_30_min():
    """The campaign's nominal log (dryden:seed=1003, noise seed 0): from its first 30 min,
    friction's SE is above 2 % (the anemometer noise in the reconstructed wind; docs/learning.md
    "The nominal rotor's friction") and the twin names it as not pinned; the same wind
    continued to 2 h brings every knob within 2 % of nominal, each interval holding nominal."""
    short = identify([offline_run("", 1800.0, wind="dryden:seed=1003", seed=0)], seed=1)
    long = identify([offline_run("", 7200.0, wind="dryden:seed=1003", seed=0)], seed=1)
    assert short.se["friction"] > 0.02 and set(short.log_needed()) == {"friction"}
    assert long.se["friction"] < 0.011 and long.se["friction"] < short.se["friction"] / 2
    for k in KNOBS:
        assert abs(long.knobs[k] - 1.0) < 0.02, (k, long.knobs[k])
        assert long.comparison()[k]["in_interval"], (k, long.comparison()[k])


def test_log_needed_names_the_knobs_above_the_pinned_se_with_the_log_that_would_pin_them():
    se = {"inertia": 0.004, "friction": 0.03, "cp_amp": 0.002, "tsr_scale": 0.02}
    twin = Twin({k: 1.0 for k in KNOBS}, se, 0.05, 12, fit={"fitted_s": 1800.0})
    assert twin.log_needed() == {"friction": pytest.approx(1800.0 * 9),
                                 "tsr_scale": pytest.approx(1800.0 * 4)}
    assert twin.log_needed(0.05) == {}
    assert Twin({k: 1.0 for k in KNOBS}, se, 0.05, 12).log_needed() == {}   # no fit record


def test_the_fit_never_reads_the_logged_knobs(nominal):
    run, twin = nominal
    run.metadata = dict(run.metadata, plant=AGED)             # a log that claims aged knobs
    try:
        again = identify([run])
    finally:
        run.metadata["plant"] = ""
    assert again.knobs == twin.knobs and again.se == twin.se
    assert again.truth == {k: getattr(PlantParams.from_knobs(AGED), k) for k in KNOBS}


def test_twin_file_round_trips_and_plots(aged, tmp_path):
    run, twin = aged
    twin.provenance["command"] = "bench relearn --twin identify ..."
    path = tmp_path / "twin.json"
    twin.save(path)
    doc = json.loads(path.read_text())
    assert doc["format"] == "vawt-twin" and set(doc["knobs"]) == set(KNOBS)
    assert doc["knobs"]["inertia"]["se"] == twin.se["inertia"]
    back = Twin.load(path)
    assert back == twin and back.plant_params() == twin.plant_params()
    png = fit_figure(twin, [run], cut_windows(run, 0, 60.0).windows, tmp_path / "fit.png",
                     n_windows=1)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "fit.png").read_bytes() == png


@pytest.mark.parametrize("text, problem", [
    ("not json {", "not JSON"),
    ("[1, 2]", "not a twin file"),
    ('{"format": "vawt-twin", "version": 1}', "knobs"),
    ('{"format": "vawt-twin", "version": 1, "knobs": {"inertia": {"value": 1, "se": 0}}}',
     "'friction' is missing"),
    ("OUT_OF_RANGE", "outside its valid range"),
    ("NAN_SE", "finite se"),
])
def test_a_file_that_is_not_a_twin_is_one_line_spec_error(aged, tmp_path, text, problem):
    _, twin = aged
    doc = twin.to_dict()
    if text == "OUT_OF_RANGE":
        doc["knobs"]["inertia"]["value"] = 9.0
        text = json.dumps(doc)
    elif text == "NAN_SE":
        doc["knobs"]["cp_amp"]["se"] = float("nan")
        text = json.dumps(doc)
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(SpecError) as err:
        Twin.load(path)
    message = str(err.value)
    assert problem in message and "\n" not in message and str(path) in message
    with pytest.raises(SpecError, match="cannot read"):
        Twin.load(tmp_path / "missing.json")


def test_lost_current_frames_hold_the_previous_tick(aged):
    run, _ = aged
    window = cut_windows(run, 0, 60.0).windows[1]
    a = window.start_tick - run.first_tick
    saved = run.i_l_a[a + 5: a + 8].copy()
    run.i_l_a[a + 5: a + 8] = np.nan
    try:
        omega, current = window_signals(run, window)
    finally:
        run.i_l_a[a + 5: a + 8] = saved
    assert np.all(current[5:8] == current[4]) and np.all(np.isfinite(current))
    assert np.array_equal(omega, run.omega_rad_s[a: a + window.n_ticks])
    data = fit_data([run], [window])
    assert data.n_segments == 12 and data.wind.size == (window.n_ticks - 1) * 10 + 1


def test_a_bus_log_reads_as_the_offline_run(tmp_path):
    """The shortcut the other tests take: a lockstep log on the virtual bus holds the readings
    run_from_scenario gives for the same wind, plant, seed and controller."""
    from bench.orchestration.runner import run_bench
    from bench.orchestration.spec import BenchSpec
    from dbc.bus import resolve_bus
    from learner.logs.logwindows import group_logs, read_run

    knobs, wind, duration = "inertia=1.3,tsr_scale=0.8", "dryden:seed=1006", 10.0
    path = tmp_path / "bus.mcap"
    # a tick that timed out would step with the held command: never on a loaded machine either
    result = run_bench(BenchSpec(wind, "rlmcmc", duration, plant=knobs, seed=3,
                                 lockstep_timeout_s=10.0), resolve_bus("virtual"), log=str(path))
    assert result["command_timeouts"] == 0
    logged = read_run(group_logs([path])[0])
    offline = offline_run(knobs, duration, wind=wind, seed=3)
    assert logged.first_tick == 0 and logged.n_ticks == offline.n_ticks
    assert logged.metadata["plant"] == knobs
    for name in ("u_w_m_s", "omega_rad_s", "i_l_a"):
        np.testing.assert_allclose(getattr(logged, name), getattr(offline, name), atol=1e-9,
                                   err_msg=name)


def test_rotor_kernel_follows_the_plant_and_its_sensitivities_are_exact():
    """plant_emulator.rotor with the plant's true realised current and wind reproduces the
    plant's rotor speed (up to the current loop's lag inside a tick, which the held current
    leaves out), and its tangent sensitivities match central differences."""
    from plant_emulator.rotor import D_SIZE, rotor_segments

    knobs = "inertia=1.3,cp_amp=0.9,tsr_scale=1.15,friction=2"
    plant = PlantParams.from_knobs(knobs)
    scenario = Scenario("dryden:seed=1007", 30.0, plant, seed=1)
    result = scenario.run("rlmcmc", record=True)
    omega_true, current = result.column("omega_rad_s"), result.column("i_l_a")
    k0, n = 1000, 1000                                  # one 10 s segment from 10 s

    def run(p: PlantParams, start: float):
        out, sens = np.empty(n), np.empty((n, D_SIZE))
        rotor_segments(p.pack(), scenario.u[k0 * 10:], 10, 1e-3, current[k0:k0 + n],
                       np.array([0]), np.array([n]), np.array([0]), np.array([start]), out, sens)
        return out, sens

    out, sens = run(plant, omega_true[k0])
    # 10x below the speed sensor's noise while the rotor speeds up by > 2 rad/s
    assert np.max(np.abs(out - omega_true[k0:k0 + n])) < 5e-3
    assert np.ptp(out) > 2.0
    steps = {0: ("inertia", plant.j_r_kg_m2), 1: ("friction", plant.b_fr_nms_rad),
             2: ("cp_amp", 1.0), 3: ("tsr_scale", 1.0)}
    for column, (knob, unit) in steps.items():
        h = 1e-5
        value = getattr(plant, knob)
        up = run(dataclasses.replace(plant, **{knob: value + h}), omega_true[k0])[0]
        down = run(dataclasses.replace(plant, **{knob: value - h}), omega_true[k0])[0]
        np.testing.assert_allclose(sens[:, column] * unit, (up - down) / (2 * h), rtol=1e-4,
                                   atol=1e-5 * np.abs(sens[:, column] * unit).max(), err_msg=knob)
    fd = (run(plant, omega_true[k0] + 1e-5)[0] - run(plant, omega_true[k0] - 1e-5)[0]) / 2e-5
    np.testing.assert_allclose(sens[:, 4], fd, rtol=1e-4, atol=1e-6)


def test_wind_perturber_without_extra_noise_gives_the_windows_wind(aged):
    """SIMEX's perturbed winds go through the windows' own filter (learner.logs.logwindows.wind_gain
    then apply_gain, which is denoise_wind): with no extra noise they are the windows' winds."""
    from learner.twin.windnoise import WindPerturber

    run, _ = aged
    windows = cut_windows(run, 0, 60.0).windows[:3]
    perturber = WindPerturber([run], windows)
    np.testing.assert_allclose(perturber.winds(), fit_data([run], windows).wind, atol=1e-12)
    noisy = perturber.tick_winds(1.0, np.random.default_rng(0))
    assert 0.01 < rms(noisy[0], windows[0].wind.u_m_s) < 0.2
