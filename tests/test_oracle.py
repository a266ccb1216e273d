"""The oracle (controller/planning/oracle.py): grid convergence, the DP's value against the closed loop
that follows its table, kw2 against the oracle, and a steady state whose optimum is known.

Measured when written (noise off, 150 s, default grids 0.1 rad/s x 0.25 A, one Heun step/tick):

| wind          | DP value [J] | closed loop [J] | closed/DP | kw2/oracle (closed) |
|---------------|--------------|-----------------|-----------|---------------------|
| step:10       | 30029.32     | 30029.44        | 1.000004  | 0.99473             |
| step:8        | 15480.98     | 15481.21        | 1.000015  | 0.99472             |
| sine:10,2,0.2 | 31410.78     | 31411.63        | 1.000027  | 0.99368             |

Halving both grid steps changed the DP's value by 8.7e-5 (sine, 20 s); the steady speed at
10 m/s is 25.455 rad/s against the analytic 25.496 (lambda* alone would give 25.104).
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.kernels import KIND_TABLE, TAB_T0
from controller.planning.oracle import DEFAULT_D_CURRENT, DEFAULT_D_OMEGA, solve_oracle
from learner.sim.simulator import Scenario
from plant_emulator.kernels import aero_torque, load_voltage
from plant_emulator.params import LAMBDA_STAR, PlantParams

DURATION_S = 150.0
PAPER_WINDS = ("step:10", "step:8", "sine:10,2,0.2")


def total(metrics: dict) -> float:
    """What the oracle maximises: E_elec + ke_end [J]."""
    return metrics["energy_elec_J"] + metrics["ke_end_J"]


@pytest.fixture(scope="module")
def quiet() -> PlantParams:
    return PlantParams().without_noise()


@pytest.fixture(scope="module")
def paper_runs(quiet):
    """Per paper wind: (scenario, DP solution, closed-loop oracle run with trace, kw2 run)."""
    runs = {}
    for spec in PAPER_WINDS:
        sc = Scenario(spec, DURATION_S, quiet)
        sol = solve_oracle(sc.u, quiet)
        runs[spec] = (sc, sol, sc.run(sol.policy(), record=True), sc.run("kw2"))
    return runs


def test_grid_refinement_changes_the_value_by_less_than_0_2_percent(quiet):
    sc = Scenario("sine:10,2,0.2", 20.0, quiet)  # start-up and a changing wind, kept short
    base = solve_oracle(sc.u, quiet)
    fine = solve_oracle(sc.u, quiet, d_omega=DEFAULT_D_OMEGA / 2, d_current=DEFAULT_D_CURRENT / 2)
    change = abs(fine.value_J - base.value_J) / fine.value_J
    assert change < 2e-3  # the requirement; measured 8.7e-5
    assert change < 5e-4  # and the margin seen when written
    # sub-stepping the tick: smooth winds do not need it (measured 2e-8)
    sub = solve_oracle(sc.u, quiet, substeps=2)
    assert abs(sub.value_J - base.value_J) / base.value_J < 1e-5


@pytest.mark.parametrize("spec", PAPER_WINDS)
def test_oracle_beats_kw2_and_kw2_reaches_98_5_percent(paper_runs, spec):
    _, _, oracle, kw2 = paper_runs[spec]
    ratio = total(kw2.metrics) / total(oracle.metrics)
    assert ratio >= 0.985  # the acceptance check; measured 0.9937 .. 0.9947
    assert ratio <= 0.997  # the oracle wins by a clear margin: measured 0.53 .. 0.63 %
    assert oracle.metrics["faults"] == []


@pytest.mark.parametrize("spec", PAPER_WINDS)
def test_dp_value_equals_the_closed_loop(paper_runs, spec):
    """The real plant (5 ms current lag, 1 ms plant step) following the table gets what the DP says."""
    _, sol, oracle, _ = paper_runs[spec]
    assert abs(total(oracle.metrics) / sol.value_J - 1.0) < 2e-4  # measured <= 2.7e-5


def steady_electrical_optimum(u_m_s: float, plant: PlantParams) -> float:
    """argmax over omega of the steady P_elec = V_L I with I from the torque balance [rad/s]."""
    p = plant.pack()
    omega = np.arange(15.0, 35.0, 1e-3)
    current = np.array([(aero_torque(w, u_m_s, p) - plant.b_fr_nms_rad * w) / plant.k_t_nm_a
                        for w in omega])
    power = np.array([load_voltage(w, i, p) * i for w, i in zip(omega, current)])
    return float(omega[np.argmax(power)])


def test_steady_speed_is_the_electrical_optimum(paper_runs, quiet):
    sc, sol, oracle, _ = paper_runs["step:10"]
    w_star = steady_electrical_optimum(10.0, quiet)
    w_lambda = LAMBDA_STAR * 10.0 / quiet.r_r_m
    assert 25.3 < w_star < 25.7 and w_star - w_lambda > 0.3  # generator losses shift it up
    t = oracle.column("t_s")
    w = oracle.column("omega_rad_s")
    mid = (t > 40.0) & (t < 110.0)  # start-up over, end-of-horizon banking not begun
    assert np.ptp(w[mid]) < 0.02  # it settles
    assert abs(w[mid].mean() - w_star) < DEFAULT_D_OMEGA  # measured 0.041 rad/s
    # the table alone: its fixed point at mid-horizon, where I_L_ref holds omega (domega/dt = 0)
    p = quiet.pack()
    k = int(75.0 / quiet.dt_control_s)
    grid = sol.omega_grid[: sol.table.shape[1]]
    hold = np.array([(aero_torque(x, 10.0, p) - quiet.b_fr_nms_rad * x) / quiet.k_t_nm_a
                     for x in grid])
    excess = sol.table[k].astype(float) - hold  # > 0: the table brakes
    near = (grid > 20.0) & (grid < 30.0)
    crossing = grid[near][np.argmax(excess[near] > 0.0)]
    assert abs(crossing - w_star) <= 1.5 * DEFAULT_D_OMEGA


def test_protection_is_modelled(quiet):
    """At 16 m/s I_max cannot hold 40 rad/s: both the DP and the plant trip, and agree."""
    sc = Scenario("step:16", 30.0, quiet)
    sol = solve_oracle(sc.u, quiet)
    run = sc.run(sol.policy()).metrics
    assert "overspeed" in run["faults"]
    assert abs(total(run) / sol.value_J - 1.0) < 2e-4  # measured 1.0e-5
    assert total(run) >= total(sc.run("kw2").metrics)


def test_policy_layout_and_the_spec_path(quiet):
    sc = Scenario("sine:10,2,0.2", 5.0, quiet)
    sol = solve_oracle(sc.u, quiet, keep_value=True)
    pol = sol.policy()
    n_ticks, n_om = sol.table.shape
    assert pol.name == "oracle" and pol.kind == KIND_TABLE and pol.prm.dtype == np.float64
    assert n_ticks == 500 and pol.prm.size == TAB_T0 + n_ticks * n_om
    assert tuple(pol.prm[:TAB_T0]) == (quiet.i_max_a, n_ticks, 0.0, DEFAULT_D_OMEGA, n_om)
    assert (n_om - 1) * DEFAULT_D_OMEGA == pytest.approx(quiet.omega_trip_rad_s)
    assert sol.table.min() >= 0.0 and sol.table.max() <= quiet.i_max_a
    assert sol.value.shape == (n_ticks + 1, sol.omega_grid.size)
    ke = 0.5 * quiet.j_r_kg_m2 * sol.omega_grid**2
    np.testing.assert_allclose(sol.value[-1], ke, rtol=1e-6)  # terminal value: ke_end
    np.testing.assert_allclose(sol.value[0], sol.value0, rtol=1e-6)
    assert sol.value_J == pytest.approx(np.interp(quiet.omega0_rad_s, sol.omega_grid, sol.value0))
    # `--controller oracle` (ControllerSpec.bind with the plant-step wind) is this same policy
    assert sc.run("oracle").metrics["energy_elec_J"] == sc.run(pol).metrics["energy_elec_J"]
    # a coarsened table (what a wind beyond the memory budget gets) still follows the DP
    coarse = sol.policy(stride=2)
    assert coarse.prm[3] == pytest.approx(2 * DEFAULT_D_OMEGA)
    assert total(sc.run(coarse).metrics) == pytest.approx(total(sc.run(pol).metrics), rel=1e-4)
