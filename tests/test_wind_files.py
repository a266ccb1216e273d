"""Issue 24, every real wind file runs: a wind may fall at any rate. Beyond the C_p fit's edge
the rotor's torque is lift minus blade drag (docs/plant-model.md, "Beyond the fit"), so a rotor
left fast in a near-calm wind stays bounded and the 1 ms step holds; inside the fit every figure
is what it was before the extension."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from learner.sim.simulator import Scenario
from plant_emulator.kernels import aero_torque, cp, cq_nominal
from plant_emulator.params import (
    CP_FIT_EDGE,
    CP_POLY,
    CQ_DRAG,
    CQ_LIFT,
    KNOB_RANGES,
    P_J,
    PlantParams,
    cq_fit,
)
from plant_emulator.plant import BALANCE_TOLERANCE, energy_balance
from plant_emulator.winds.wind import parse_wind
from plant_emulator.winds.wind_checks import WIND_MAX_M_S

ENERGIES = ("energy_star_J", "energy_aero_J", "energy_elec_J", "energy_friction_J",
            "energy_copper_J", "ke_end_J")
CORNERS = ["", "tsr_scale=0.75,inertia=0.5,cp_amp=1.486", "tsr_scale=1.5,inertia=2,friction=0.1",
           "tsr_scale=0.75,inertia=0.5,cp_amp=0.5,friction=10"]


def balance_share(metrics: dict, plant: PlantParams) -> float:
    """|energy-balance residual| over the run's energy scale (plant_emulator.plant)."""
    residual, scale = energy_balance(metrics, 0.5 * plant.pack()[P_J] * plant.omega0_rad_s**2)
    return abs(residual) / scale


def write_csv(path: Path, t_s: np.ndarray, u_m_s: np.ndarray) -> str:
    rows = zip(t_s.tolist(), u_m_s.tolist())
    path.write_text("t,u\n" + "".join(f"{t!r},{u!r}\n" for t, u in rows))
    return f"file:{path}"


def test_a_20_hz_gusty_record_runs_through_bench_simulate(tmp_path, cli):
    """Kaimal ti 0.35 at 8 m/s sampled at 20 Hz: hundreds of falls faster than the 20 m/s per s
    the bench refused before; it runs, exit 0, finite figures, the balance closed."""
    duration_s, dt_s = 300.0, 0.05
    u = parse_wind("kaimal:mean=8,ti=0.35,seed=11").sample(duration_s, dt_s)
    t = np.arange(u.size) * dt_s
    assert np.count_nonzero(-np.diff(u) / dt_s > 20.0) > 100
    spec = write_csv(tmp_path / "sonic.csv", t, u)
    status, out, err = cli("simulate", "--wind", spec, "--controller", "kw2",
                           "--duration", str(duration_s), "--json")
    assert status == 0, err
    m = json.loads(out)
    for key in ENERGIES:
        assert math.isfinite(m[key]), (key, m[key])
    assert balance_share(m, PlantParams()) <= BALANCE_TOLERANCE


@pytest.mark.parametrize("knobs", CORNERS)
@pytest.mark.parametrize("controller", ["kw2", "mppt1", "oracle"])
def test_an_instant_fall_from_20_to_0p3_m_s_runs_with_the_balance_closed(tmp_path, knobs,
                                                                         controller):
    """The rotor at full speed when the wind falls 20 -> 0.3 m/s from one 1 ms sample to the
    next; before the extension: NaN energies (docs/wind.md). Measured: within 8.5e-5 of the
    scale."""
    spec = write_csv(tmp_path / "fall.csv", np.array([0.0, 10.0, 10.001, 30.0]),
                     np.array([20.0, 20.0, 0.3, 0.3]))
    plant = PlantParams.from_knobs(knobs)
    m = Scenario(spec, 30.0, plant, seed=1).run(controller).metrics
    assert m["max_omega_rad_s"] > 20.0  # so lambda / s > 20 / 0.3 r / 1.5 = 22 after the fall
    assert balance_share(m, plant) <= 1e-3 < BALANCE_TOLERANCE


def test_the_extension_joins_the_fit_in_value_and_slope():
    """C_q = CQ_LIFT - CQ_DRAG lambda^2 beyond CP_FIT_EDGE; C_q and C_p continuous in value and
    slope there; the fit itself is evaluated exactly as before up to the edge."""
    x = CP_FIT_EDGE
    below, above = np.nextafter(x, 0.0), np.nextafter(x, np.inf)
    assert cq_nominal(x) == cq_fit(x) and cq_nominal(below) == cq_fit(below)
    assert cq_nominal(above) == CQ_LIFT - CQ_DRAG * above * above
    assert cq_nominal(above) == pytest.approx(cq_fit(x), abs=1e-14)
    slope_fit = np.polyval(np.polyder(np.array(CP_POLY)), x)
    h = 1e-6
    assert (cq_nominal(x + h) - cq_nominal(x)) / h == pytest.approx(slope_fit, rel=1e-5)
    assert (cq_nominal(x) - cq_nominal(x - h)) / h == pytest.approx(slope_fit, rel=1e-5)
    p = PlantParams().pack()
    assert cp(above, p) == pytest.approx(cp(x, p), abs=1e-14)
    assert (cp(x + h, p) - cp(x, p)) / h == pytest.approx((cp(x, p) - cp(x - h, p)) / h,
                                                          rel=1e-5)


@pytest.mark.parametrize("omega_rad_s", [5.0, 40.0, 130.0])
def test_the_torque_beyond_the_fit_is_bounded_as_the_wind_goes_to_0(omega_rad_s):
    """|T_w| <= rho r^2 l_b (a / s) (c_L U^2 + c_D (omega r / s)^2) at every wind; at the floor
    the blade drag remains (the polynomial gave -omega^5 / U^3 there)."""
    plant = PlantParams()
    p = plant.pack()
    k = plant.rho_kg_m3 * plant.r_r_m**2 * plant.l_b_m
    tip = omega_rad_s * plant.r_r_m
    winds = np.concatenate(([0.0], np.geomspace(1e-9, 1.0, 200)))
    torque = np.array([aero_torque(omega_rad_s, u, p) for u in winds])
    assert np.all(np.isfinite(torque)) and np.all(torque <= 0.0)
    assert np.all(np.abs(torque) <= k * (CQ_LIFT * winds**2 + CQ_DRAG * tip**2) * (1 + 1e-12))
    floor = plant.u_floor_m_s
    assert aero_torque(omega_rad_s, floor, p) == pytest.approx(
        k * (CQ_LIFT * floor**2 - CQ_DRAG * tip**2), rel=1e-12)


def test_beyond_the_fit_the_rotor_is_not_stiff_for_the_1_ms_step():
    """dt |d omega' / d omega| of the aerodynamic torque beyond the edge, at the knob corner that
    makes it largest and the fastest rotor of the 40 m/s range (its runaway speed), stays below
    the fit's own at its edge in a 40 m/s wind and far below the midpoint step's limit 2: no
    sub-steps needed (docs/plant-model.md)."""
    corner = PlantParams(cp_amp=KNOB_RANGES["cp_amp"][1], tsr_scale=KNOB_RANGES["tsr_scale"][0],
                         inertia=KNOB_RANGES["inertia"][0])
    p = corner.pack()
    s, dt = corner.tsr_scale, corner.dt_plant_s
    omega_top = 2.17893 * s * WIND_MAX_M_S / corner.r_r_m

    def stiffness(omega: float, u: float) -> float:
        h = 1e-6 * omega
        return dt * abs(aero_torque(omega + h, u, p) - aero_torque(omega - h, u, p)) / (
            2 * h * p[P_J])

    beyond = max(stiffness(w, u) for w in np.linspace(1.0, omega_top, 50)
                 for u in (0.1, 1.0, 5.0) if w * corner.r_r_m / (u * s) > CP_FIT_EDGE)
    edge = stiffness(CP_FIT_EDGE * s * WIND_MAX_M_S / corner.r_r_m * 0.999, WIND_MAX_M_S)
    assert beyond <= edge < 0.05


# recorded on main before the extension (150 s, noise on, sensor seed 1): these runs stay below
# the fit's edge (largest lambda / s 1.26, 1.35, 1.88, 1.89), so every figure is bit-identical
INSIDE_THE_FIT = [
    ("step:10", "kw2", (35886.1124908419, 34839.25092053317, 29240.959703406243,
                        1813.7912571007741, 3155.309133749301, 630.1895514221377)),
    ("dryden:seed=1", "rlmcmc", (20154.362234121138, 19439.077664260447, 16445.73367351247,
                                 1225.2678952388337, 1388.3187583188665, 380.7565118206634)),
    ("dryden:seed=1", "mppt1", (20154.362234121138, 16796.32740277363, 13813.116901025545,
                                1407.1534244867776, 1211.0247517739524, 366.02905380985635)),
    ("kaimal:mean=8,ti=0.15,seed=1", "kw2", (19570.04617532957, 18492.714989834993,
                                             15564.822016930542, 1166.669298225664,
                                             1284.4058514884173, 477.70292341869623)),
]


@pytest.mark.parametrize("wind, controller, energies", INSIDE_THE_FIT,
                         ids=[f"{w}-{c}" for w, c, _ in INSIDE_THE_FIT])
def test_inside_the_fit_every_energy_is_what_it_was_before_the_extension(wind, controller,
                                                                         energies):
    m = Scenario(wind, 150.0, PlantParams(), seed=1).run(controller).metrics
    assert tuple(float(m[key]) for key in ENERGIES) == energies
