"""Issue 14, case by case: each input the probing found is refused with one line (a SpecError)
that names the offending input. Every case passed (or crashed, or hung) before the fix.

Only names that existed before the fix are imported, so the table also runs against the old
code and shows each case failing there.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from controller.planning.oracle import solve_oracle
from controller.policies import rbf_policy
from controller.thetas import DATA_DIR, load_theta
from dbc.database import THETA_SIZES
from dbc.errors import SpecError
from learner.sim.simulator import Scenario
from plant_emulator.kernels import A_SIZE, S_SIZE
from plant_emulator.params import PlantParams
from plant_emulator.plant import metrics_from


def one_line(exc: pytest.ExceptionInfo, needles: tuple[str, ...]) -> None:
    message = str(exc.value)
    assert isinstance(exc.value, SpecError)
    assert "\n" not in message, message
    for needle in needles:
        assert needle in message, (needle, message)


# ---- winds: (spec, words the message must contain) -----------------------------------------
WINDS = [
    ("step:1e6", ("'step:1e6'", "the amplitude", "1e+06", "0 .. 40 m/s")),
    ("step:40.5", ("the amplitude", "40.5")),
    ("sine:10,20,0.2", ("'sine:10,20,0.2'", "amp", "20", "never goes negative")),
    ("sine:30,15,0.2", ("mean + amp", "45", "<= 40 m/s")),
    ("sine:50,0,0", ("mean", "50")),
    ("sine:10,2,1e6", ("omega", "1e+06")),
    ("dryden:scale=1e6", ("'dryden:scale=1e6'", "scale", "1e+06", "0 .. 5")),
    ("dryden:offset=1e6", ("offset", "1e+06")),
    ("dryden:v_m_s=1e-9", ("v_m_s", "1e-09")),
    ("dryden:w20=1e6", ("w20", "1e+06")),
    ("dryden:ts=1e9", ("ts", "1e+09")),
    ("dryden:seed=4294967296", ("seed", "4294967296")),
    ("dryden:scale=5,prob=1e-6,seed=3", ("'dryden:scale=5,prob=1e-6,seed=3'",
                                         "generated wind reaches 91.3753", "0 .. 40 m/s")),
    ("kaimal:mean=1e6,ti=0.2", ("'kaimal:mean=1e6,ti=0.2'", "mean", "1e+06")),
    ("kaimal:mean=8,ti=0.4", ("ti", "0.4", "0.05 .. 0.35")),
    ("kaimal:mean=8,ti=0.2,z=1e6", ("z", "1e+06")),
]


@pytest.mark.parametrize("spec, words", WINDS, ids=[w for w, _ in WINDS])
def test_a_wind_outside_its_range_is_refused(spec, words):
    with pytest.raises(SpecError) as exc:
        Scenario(spec, 2.0)
    one_line(exc, words)


FILES = [
    ("t,u\n0,5\n1,1e6\n", ("line 3", "1e+06 m/s", "0 .. 40 m/s")),
]


@pytest.mark.parametrize("text, words", FILES)
def test_a_wind_file_outside_the_range_names_file_and_line(tmp_path, text, words):
    path = tmp_path / "wind.csv"
    path.write_text(text)
    with pytest.raises(SpecError) as exc:
        Scenario(f"file:{path}", 20.0)
    one_line(exc, (str(path),) + words)


# ---- plant knobs ---------------------------------------------------------------------------
KNOBS = [
    ("inertia=1e-12", ("'inertia'", "1e-12", "valid range")),
    ("inertia=1e6", ("'inertia'", "1e+06")),
    ("cp_amp=1.6", ("'cp_amp'", "1.6", "Betz")),
    ("tsr_scale=3", ("'tsr_scale'", "3")),
    ("friction=100", ("'friction'", "100")),
    ("cp_amp=1,cp_amp=2", ("'cp_amp'", "given twice")),
    ("r_r_m=0.6", ("'r_r_m'", "cp_amp, tsr_scale, friction, inertia")),
    ("pole_pairs=4.7", ("'pole_pairs'",)),
    ("dt_plant_s=0.003", ("'dt_plant_s'",)),
]


@pytest.mark.parametrize("knobs, words", KNOBS, ids=[k for k, _ in KNOBS])
def test_a_plant_knob_outside_its_range_is_refused(knobs, words):
    with pytest.raises(SpecError) as exc:
        PlantParams.from_knobs(knobs)
    one_line(exc, words)


# ---- seed, duration --------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [-1, 2**32, True])
def test_a_seed_outside_0_to_2_32_is_refused(seed):
    with pytest.raises(SpecError) as exc:
        Scenario("step:10", 2.0, seed=seed)
    one_line(exc, ("seed", repr(seed), "0 .. 4294967295"))


@pytest.mark.parametrize("duration", [1e9, 1e15])
def test_a_duration_that_does_not_fit_in_memory_is_refused_before_allocating(duration):
    with pytest.raises(SpecError) as exc:
        Scenario("step:10", duration)
    one_line(exc, ("duration", f"{duration:g} s", "GiB"))


# ---- numerical failures are errors, not results --------------------------------------------
def test_non_finite_figures_are_a_numerical_failure_not_metrics():
    acc = np.zeros(A_SIZE)
    acc[1] = math.nan  # A_EAERO
    state = np.zeros(S_SIZE)
    with pytest.raises(SpecError) as exc:
        metrics_from(acc, state, PlantParams().pack(), 1.0)
    one_line(exc, ("numerical failure", "energy_aero_J is nan"))


def test_a_run_that_breaks_the_energy_balance_is_a_numerical_failure():
    """A plant set outside the model's range in code (a rotor 2000 times lighter than nominal
    at a 10 ms plant step): the explicit step breaks down with finite but wrong figures (the
    balance misses by 20 %), which are refused, not reported. (The instant wind fall that used
    to show this now runs: tests/test_wind_files.py.)"""
    plant = dataclasses.replace(PlantParams().without_noise(), j_r_kg_m2=1e-3, dt_plant_s=1e-2)
    with pytest.raises(SpecError) as exc:
        Scenario("step:10", 20.0, plant).run("kw2")
    one_line(exc, ("numerical failure", "energy balance"))


@pytest.mark.timeout(60)
def test_the_oracle_refuses_a_wind_it_would_grind_on():
    """step:1e6 --controller oracle hung (4e7 speed nodes per tick); the work is bounded."""
    with pytest.raises(SpecError) as exc:
        solve_oracle(np.full(1001, 1e6))
    one_line(exc, ("oracle", "1e+06 m/s", "speed nodes"))


# ---- theta files: (document or raw bytes, words) ---------------------------------------------
GOOD = {"policy": "rbf-paper", "theta": [20.0] * 6 + [1.0] * 6, "version": 1}
THETAS = [
    ("version 70000", dict(GOOD, version=70000), ("'version'", "70000", "0 .. 65535")),
    ("version 1e30", dict(GOOD, version=1e30), ("'version'", "1e+30")),
    ("version -1", dict(GOOD, version=-1), ("'version'", "-1")),
    ("version 2**31", dict(GOOD, version=2**31), ("'version'", "2147483648")),
    ("version true", dict(GOOD, version=True), ("'version'", "true")),
    ("strings", dict(GOOD, theta=[str(v) for v in GOOD["theta"]]), ("'theta'", "a string")),
    ("no policy", {k: v for k, v in GOOD.items() if k != "policy"}, ("'policy'", "missing")),
    ("no version", {k: v for k, v in GOOD.items() if k != "version"}, ("'version'", "missing")),
    ("wrapped values", dict(GOOD, theta=[[v] for v in GOOD["theta"]]),
     ("flat list of 12 numbers", "value 1 is a list")),
    ("sigma 1e-300", dict(GOOD, theta=[1e-300] * 6 + [1.0] * 6), ("sigma_1", "1e-300", "1e-06")),
    ("weight 1e300", dict(GOOD, theta=[20.0] * 6 + [1e300] * 6), ("weight 1", "1e+300")),
    ("policy a list", dict(GOOD, policy=["rbf-paper"]), ("unknown policy",)),
    ("not UTF-8", '{"policy": "rbf-paper", "note": "caf\xe9"}'.encode("latin-1"),
     ("not UTF-8", "0xe9")),
    ("a key twice", (b'{"policy": "rbf-paper", "theta": [20,20,20,20,20,20,1,1,1,1,1,1], '
                     b'"version": 1, "version": 2}'), ("'version' given twice",)),
    ("nested deeply", b"[" * 100_000 + b"]" * 100_000, ("nested too deeply",)),
]


@pytest.mark.parametrize("doc, words", [(d, w) for _, d, w in THETAS],
                         ids=[i for i, _, _ in THETAS])
def test_a_bad_theta_file_is_refused_in_one_line(tmp_path, doc, words):
    path = tmp_path / "theta.json"
    path.write_bytes(doc if isinstance(doc, bytes) else json.dumps(doc).encode())
    with pytest.raises(SpecError) as exc:
        load_theta(path)
    one_line(exc, (str(path),) + words)
    assert "needs 12 values, got 12" not in str(exc.value)


def test_a_sigma_below_the_minimum_never_reaches_the_kernel():
    """sigma = 1e-300: 1 / sigma^2 overflowed to a ZeroDivisionError in the rollout kernel."""
    with pytest.raises(SpecError) as exc:
        rbf_policy(np.array([1e-300] * 6 + [1.0] * 6))
    one_line(exc, ("sigma_1", "1e-300"))


@pytest.mark.parametrize("version", [0, 65535])
def test_the_ends_of_the_version_range_load(tmp_path, version):
    path = tmp_path / "theta.json"
    path.write_text(json.dumps(dict(GOOD, version=version)))
    assert load_theta(path)[1]["version"] == version


def test_the_shipped_thetas_still_load():
    shipped = sorted(Path(DATA_DIR).glob("theta_S*.json"))
    assert shipped
    for path in shipped:
        theta, doc = load_theta(path)
        assert theta.shape == (THETA_SIZES[doc["policy"]],) and 0 <= doc["version"] <= 65535
