"""The mpc controller (controller/planning/mpc.py, controller/planning/mpc_kernel.py): causal, the oracle's own DP
kernel, the same energies on the bus as offline, and one-line bad input.

The campaign figures (E_elec / kw2 per wind class, cost per control period) are
`bench gusts`'s (docs/learning.md, "The causal MPC"); tests/test_gusts.py runs a short one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.cli import main
from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec
from controller.planning.mpc import MpcSettings, mpc_policy, parse_mpc
from controller.planning.mpc_kernel import plan
from controller.planning.oracle import solve_oracle
from dbc.bus import resolve_bus
from dbc.errors import SpecError
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams

GUSTY = "kaimal:mean=7,ti=0.35,seed=1001"


def _commands(sc: Scenario, controller: str) -> np.ndarray:
    return sc.run(controller, record=True).column("i_ref_a")


def test_command_at_tick_k_ignores_the_wind_after_tick_k():
    spinning = dataclasses.replace(PlantParams.from_knobs(noise=True), omega0_rad_s=20.0)
    sc = Scenario(GUSTY, 6.0, spinning, seed=3)
    k = 300  # 3 s in
    before = _commands(sc, "mpc")
    oracle_before = _commands(sc, "oracle")
    sc.u[k * sc.spc + 1:] += 2.0  # a stronger wind from just after tick k's sample on
    after = _commands(sc, "mpc")
    np.testing.assert_array_equal(after[:k + 1], before[:k + 1])
    assert not np.array_equal(after[k + 1:], before[k + 1:])  # the change is seen, later
    # the oracle knows the future: its commands up to tick k do change (the test can tell)
    assert not np.array_equal(_commands(sc, "oracle")[:k + 1], oracle_before[:k + 1])


def test_the_plan_is_the_oracles_table_on_the_forecast_wind():
    """One stage per control period on a constant forecast: the first row of the MPC's plan is
    the oracle's first row on that constant wind, node for node (one kernel, controller/planning/dp.py)."""
    plant = PlantParams()
    s = MpcSettings(horizon=0.5, stage=1, replan=1)
    pol = mpc_policy(s, plant)
    st = pol.initial_state()
    plan(pol.prm, st, 8.0, 0.7)  # ramp 0: the trend is ignored (persistence)
    wind = np.full(50 * plant.steps_per_control + 1, 8.0)
    sol = solve_oracle(wind, plant, d_omega=s.domega, d_current=s.dcurrent)
    np.testing.assert_array_equal(st, sol.table[0].astype(float))


def test_lockstep_on_the_bus_equals_offline():
    spec = BenchSpec(GUSTY, "mpc:replan=3,stage=2", 3.0, noise="on", seed=5)
    result = run_bench(spec, resolve_bus("virtual"))
    ref = Scenario(spec.wind, spec.duration_s, spec.plant_params(), seed=spec.seed).run(
        spec.controller).metrics
    for key in ("energy_elec_J", "energy_aero_J", "ke_end_J", "max_current_A", "max_omega_rad_s"):
        assert result[key] == ref[key], key
    assert result["commands_applied"] == 300 and result["command_timeouts"] == 0


@pytest.mark.parametrize("spec,needle", [
    ("mpc:horizon=-1", "horizon"),
    ("mpc:speed=3", "unknown option 'speed=3'"),
    ("mpc:replan=0", "replan"),
    ("mpc:stage=2.5", "stage=2.5 is not a whole number"),
    ("mpc:horizon=0.02,stage=1,replan=5", "cover the replan"),
    ("mpc:replan=5,replan=6", "twice"),
    ("mpc:domega=0.01,dcurrent=0.01", "DP nodes per solve"),
])
def test_bad_spec_is_one_line_exit_2(spec, needle, capsys):
    with pytest.raises(SpecError):
        parse_mpc(spec)
    assert main(["simulate", "--wind", "step:8", "--controller", spec, "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_spec_round_trips_its_options():
    s = parse_mpc("mpc:horizon=3,replan=2,ramp=0.5")
    assert (s.horizon, s.replan, s.ramp, s.stage) == (3.0, 2, 0.5, MpcSettings().stage)
    assert parse_mpc(s.spec) == s
