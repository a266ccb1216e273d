"""Physics of the plant: the spec's reference figure, step-size convergence, energy balance,
the optimal-torque equilibrium, the R_L >= 0 clamp, protection, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.policies import rbf_policy
from controller.runtime import ControllerRuntime
from learner.sim.simulator import Scenario
from plant_emulator.kernels import cp, load_voltage, short_circuit_current
from plant_emulator.params import CP_STAR, LAMBDA_STAR, PlantParams, kw2_gain
from plant_emulator.plant import Plant


def test_cp_polynomial_optimum():
    assert LAMBDA_STAR == pytest.approx(1.2552, abs=1e-4)
    assert CP_STAR == pytest.approx(0.39873, abs=1e-5)
    p = PlantParams().pack()
    assert cp(2.17, p) > 0 > cp(2.19, p)
    assert kw2_gain() == pytest.approx(0.015122, abs=1e-6)


def test_knobs_scale_the_power_coefficient():
    p = PlantParams().with_knobs("cp_amp=0.9,tsr_scale=1.15").pack()
    assert cp(1.15 * LAMBDA_STAR, p) == pytest.approx(0.9 * CP_STAR, rel=1e-12)


def test_generator_model_energy_consistent_and_short_circuit():
    params = PlantParams()
    p = params.pack()
    assert load_voltage(20.0, 0.0, p) == pytest.approx(params.k_t_nm_a * 20.0, rel=1e-12)
    for omega in (1.0, 5.0, 20.0, 40.0):
        i_sc = short_circuit_current(omega, p)
        assert load_voltage(omega, i_sc, p) == pytest.approx(0.0, abs=1e-9)
    assert short_circuit_current(60.0, p) == np.inf  # R_dc + R_D <= p omega L_dc: no limit


def test_reference_figure_kw2_step10(quiet_plant):
    """plant-model.md: step 10 m/s, 150 s, noise off, kw2 -> 0.971 / 0.815."""
    m = Scenario("step:10", 150.0, quiet_plant).run("kw2").metrics
    assert m["efficiency_aero"] == pytest.approx(0.971, abs=0.005)
    assert m["efficiency_elec"] == pytest.approx(0.815, abs=0.01)
    assert m["faults"] == []


ENERGIES = ("energy_star_J", "energy_aero_J", "energy_elec_J", "energy_friction_J",
            "energy_copper_J", "ke_end_J")


RBF_TEST = rbf_policy(np.array([3.0] * 6 + [0.25] * 6))


@pytest.mark.parametrize("wind,controller", [("sine:10,2,0.2", "kw2"), ("step:10", "mppt1"),
                                             ("step:8", "mppt2"), ("sine:9,3,0.5", RBF_TEST)])
def test_halving_the_plant_step_changes_energies_below_0p1_percent(quiet_plant, wind, controller):
    """(P&O on a sine wind is left out: its comparisons of period means flip on differences far
    below the integration error, so its trajectory, not the integrator, changes.)"""
    coarse = Scenario(wind, 60.0, quiet_plant).run(controller).metrics
    fine_plant = dataclasses.replace(quiet_plant, dt_plant_s=quiet_plant.dt_plant_s / 2)
    fine = Scenario(wind, 60.0, fine_plant).run(controller).metrics
    for key in ENERGIES:
        assert fine[key] == pytest.approx(coarse[key], rel=1e-3), key


@pytest.mark.parametrize("controller", ["kw2", "mppt1"])
def test_power_balance(plant, controller):
    """E_aero - friction - copper losses - d(KE) = E_elec within 0.5 %."""
    m = Scenario("sine:10,2,0.2", 150.0, plant, seed=3).run(controller).metrics
    ke0 = 0.5 * plant.j_r_kg_m2 * plant.omega0_rad_s**2
    balance = (m["energy_aero_J"] - m["energy_friction_J"] - m["energy_copper_J"]
               - (m["ke_end_J"] - ke0))
    assert balance == pytest.approx(m["energy_elec_J"], rel=5e-3)
    assert m["energy_copper_J"] > 0.01 * m["energy_elec_J"]  # the losses are really there


def test_kw2_settles_at_lambda_star(quiet_plant):
    result = Scenario("step:9", 150.0, quiet_plant).run("kw2", record=True)
    omega_end = result.column("omega_rad_s")[-100:]
    lam = omega_end * quiet_plant.r_r_m / 9.0
    assert np.ptp(lam) < 1e-4
    assert lam.mean() == pytest.approx(LAMBDA_STAR, abs=0.005)


def test_greedy_controller_cannot_drive_the_load_voltage_negative(quiet_plant, constant_current):
    """Asking for I_max from a slow rotor: the clamp to I_sc keeps R_L = V_L / I_L >= 0."""
    result = Scenario("step:6", 20.0, quiet_plant).run(constant_current(10.0), record=True)
    v = result.column("v_l_v")
    i = result.column("i_l_a")
    assert v.min() >= -1e-9
    assert np.all(i <= 10.0 + 1e-9)
    # the clamp really binds: at omega = 1 rad/s the short circuit current is ~5.5 A < I_max
    p = quiet_plant.pack()
    assert short_circuit_current(1.0, p) < 6.0
    assert result.metrics["max_omega_rad_s"] < 2.0  # the rotor is held stalled


def test_protection_trips_at_40_rad_s(quiet_plant, constant_current):
    """No load on 11 m/s: the rotor runs away, protection forces I_max between 35 and 40 rad/s."""
    result = Scenario("step:11", 120.0, quiet_plant).run(constant_current(0.0), record=True)
    m = result.metrics
    assert "overspeed" in m["faults"]
    omega = result.column("omega_rad_s")
    assert m["max_omega_rad_s"] == pytest.approx(40.0, abs=0.1)
    late = omega[len(omega) // 2:]
    assert late.min() > 34.5 and late.max() < 40.1
    assert result.column("i_l_a").max() > 9.0  # the protection load was applied


def test_overvoltage_flag(quiet_plant, constant_current):
    """V_L > 45 V raises its fault bit (a low trip level to reach it on a nominal rotor)."""
    low_trip = dataclasses.replace(quiet_plant, v_trip_v=20.0)
    m = Scenario("step:10", 30.0, low_trip).run(constant_current(0.0)).metrics
    assert "overvoltage" in m["faults"]
    assert m["max_voltage_V"] > 20.0
    assert "overvoltage" not in Scenario("step:10", 30.0, quiet_plant).run("kw2").metrics["faults"]


def test_seeded_noise_is_deterministic_and_seed_dependent(plant):
    a = Scenario("sine:10,2,0.2", 30.0, plant, seed=7).run("mppt1").metrics
    b = Scenario("sine:10,2,0.2", 30.0, plant, seed=7).run("mppt1").metrics
    c = Scenario("sine:10,2,0.2", 30.0, plant, seed=8).run("mppt1").metrics
    assert a == b
    assert a["energy_elec_J"] != c["energy_elec_J"]


def test_plant_object_steps_exactly_like_the_rollout_kernel(plant):
    """The CAN emulator's stepping path (Plant + ControllerRuntime) is bit-identical offline."""
    scenario = Scenario("sine:10,2,0.2", 20.0, plant, seed=11)
    policy = rbf_policy(np.array([3.0] * 6 + [0.25] * 6))
    offline = scenario.run(policy).metrics
    stepper = Plant(plant, scenario.u, noise_seed=11)
    runtime = ControllerRuntime(policy, plant)
    z = stepper.reset()
    while not stepper.done:
        z = stepper.step(runtime.step(z))
    online = stepper.metrics()
    for key in ENERGIES:
        assert online[key] == offline[key]


def test_measurements_are_quantised_to_the_bus_resolution(plant):
    result = Scenario("step:10", 5.0, plant, seed=2).run("kw2", record=True)
    z_u = result.column("z_u_w_m_s")
    assert np.allclose(np.round(z_u / 0.01) * 0.01, z_u, atol=1e-12)
    assert np.std(z_u - 10.0) == pytest.approx(0.2, rel=0.1)


def test_power_deficit_metric_equals_the_trace_sum(plant):
    """The paper's reward state, accumulated in the kernel, equals the sum over the trace."""
    from plant_emulator.params import CP_STAR

    result = Scenario("sine:10,2,0.2", 30.0, plant, seed=5).run("kw2", record=True)
    u = result.column("u_w_m_s")
    p_star = plant.rho_kg_m3 * CP_STAR * plant.r_r_m * plant.l_b_m * u**3
    want = np.sum((p_star - result.column("p_aero_w")) ** 2) * plant.dt_control_s
    assert result.metrics["power_deficit_sq_W2s"] == pytest.approx(want, rel=1e-12)
