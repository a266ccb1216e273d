"""Plant faults (plant_emulator/faults.py): each kind changes only what it should, on the bus
as offline, a load fault clears on time, drop stops exactly its frames, bad input is one line."""

from __future__ import annotations

import numpy as np
import pytest

from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec
from dbc.bus import resolve_bus
from dbc.errors import SpecError
from learner.sim.simulator import Scenario
from plant_emulator.faults import PlantFault, fault_report, parse_fault, parse_faults
from plant_emulator.kernels import S_IL, S_OMEGA, realised_current, short_circuit_current
from plant_emulator.params import PlantParams
from plant_emulator.plant import Plant
from tests.test_bus_run import ENERGY_KEYS, assert_same_energies

WIND, DURATION = "dryden:seed=1", 6.0


def scenario(noise: bool = True) -> Scenario:
    return Scenario(WIND, DURATION, PlantParams.from_knobs("", noise=noise), seed=3)


def test_the_grammar_parses_every_kind():
    assert parse_fault("offset:U_w:1.5:2:0.7") == PlantFault("offset", "U_w", 1.5, 2.0, 0.7)
    assert parse_fault("stuck:Omega_r:0:1").value is None
    assert parse_fault("drop:PlantMeasB:2:0.5").index == 1
    assert parse_fault("short:load:1:1").spec == "short:load:1:1"
    assert parse_fault("gain:V_L:1:1:0.5").ticks(0.01) == (100, 200)
    odd = parse_fault("offset:I_L:1.23456789:0.5:0.1234567891")
    assert parse_fault(odd.spec) == odd  # the text the bus run passes on is exact


@pytest.mark.parametrize("spec,words", [
    ("bogus:U_w:1:1", "unknown kind"), ("stuck:Pitch:1:1", "acts on"),
    ("open:I_L:1:1", "acts on"), ("stuck:U_w:1:-1", "DURATION"), ("stuck:U_w:1:0", "DURATION"),
    ("stuck:U_w:-1:1", "T0"), ("offset:U_w:1:1", "needs a VALUE"),
    ("open:load:1:1:2", "takes no VALUE"), ("gain:U_w:1:1:nan", "finite"),
    ("gain:U_w:inf:1:2", "finite"), ("noise:U_w:1:1:-1", "sd"), ("stuck:U_w:1", "expected"),
    ("stuck:U_w:x:1", "not a number"),
])
def test_bad_faults_are_one_line_spec_errors(spec, words):
    with pytest.raises(SpecError, match=words) as info:
        parse_fault(spec)
    assert "\n" not in str(info.value)


def test_a_fault_outside_the_run_is_refused():
    with pytest.raises(SpecError, match="outside the run"):
        parse_faults(["stuck:U_w:5:2"], 6.0)
    parse_faults(["stuck:U_w:4:2"], 6.0)


@pytest.mark.parametrize("argv", [
    ["run", "--fault", "bogus:U_w:1:1"], ["run", "--fault", "stuck:U_w:30:1"],
    ["simulate", "--fault", "offset:V_L:1:1"], ["simulate", "--fault", "drop:PlantMeasA:1:1"],
])
def test_bad_faults_on_the_cli_exit_2_with_one_line_and_run_nothing(cli, tmp_path, argv):
    log = tmp_path / "x.mcap"
    extra = ["--log", str(log)] if argv[0] == "run" else []
    status, out, err = cli(*argv, "--wind", WIND, "--controller", "kw2", "--duration", "6", *extra)
    assert status == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert not log.exists()


def test_a_u_w_fault_leaves_kw2_bit_identical():
    """kw2 uses the estimated omega only: a U_w sensor fault changes what is published, and
    nothing of the physics."""
    sc = scenario()
    ref = sc.run("kw2", record=True)
    for spec in ("offset:U_w:1:3:2.5", "gain:U_w:1:3:0.5", "stuck:U_w:0:6", "noise:U_w:2:2:1"):
        res = sc.run("kw2", record=True, faults=[spec])
        for key in ENERGY_KEYS:
            assert res.metrics[key] == ref.metrics[key], (spec, key)
        assert np.array_equal(res.column("omega_rad_s"), ref.column("omega_rad_s"))
        assert not np.array_equal(res.column("z_u_w_m_s"), ref.column("z_u_w_m_s"))


def test_a_sensor_fault_leaves_the_physics_alone_until_the_controller_reacts():
    sc = scenario()
    ref = sc.run("mppt1", record=True)
    res = sc.run("mppt1", record=True, faults=["offset:Omega_r:2:1:3"])
    k0 = 200
    for col in ("omega_rad_s", "i_l_a", "i_ref_a", "z_omega_rad_s"):
        assert np.array_equal(res.column(col)[:k0], ref.column(col)[:k0]), col
    assert not np.array_equal(res.column("omega_rad_s")[k0:], ref.column("omega_rad_s")[k0:])
    assert res.column("z_omega_rad_s")[k0] == pytest.approx(ref.column("z_omega_rad_s")[k0] + 3)


def test_sensor_semantics_on_the_published_z():
    sc = scenario(noise=False)
    plant = Plant(sc.plant, sc.u, 3)
    faulted = Plant(sc.plant, sc.u, 3, faults=["stuck:V_L:1:1", "gain:I_L:1:1:2",
                                               "noise:Omega_r:1:1:0.5"])
    z_stuck = None
    for k in range(300):
        z, zf = plant.measure(), faulted.measure()
        if 100 <= k < 200:
            assert zf[3] == z_stuck and zf[2] == pytest.approx(2 * z[2], abs=0.02)
            assert zf[1] != z[1] and zf[0] == z[0]
        else:
            assert np.array_equal(z, zf)
        if k == 99:
            z_stuck = zf[3]
        plant.step(4.0)
        faulted.step(4.0)
        assert plant.state[S_OMEGA] == faulted.state[S_OMEGA]  # the physics never changes


@pytest.mark.parametrize("kind", ["open", "short"])
def test_a_load_fault_changes_the_physics_and_clears_on_time(kind):
    sc = scenario(noise=False)
    p = sc.plant
    plant = Plant(p, sc.u, 3, faults=[f"{kind}:load:1:1"])
    ref = Plant(p, sc.u, 3)
    for k in range(400):
        i_cmd = 3.0
        current = realised_current(plant.state[S_OMEGA], plant.state[S_IL], plant.p)
        if 100 < k <= 200:  # after the fault's first step
            if kind == "open":
                assert current == 0.0
            else:
                i_sc = short_circuit_current(plant.state[S_OMEGA], plant.p)
                assert current == pytest.approx(min(p.i_max_a, i_sc), rel=0.02)
        plant.step(i_cmd)
        ref.step(i_cmd)
        if k == 99:
            assert plant.state[S_OMEGA] == ref.state[S_OMEGA]
    # after T0 + DURATION the current loop follows the command again (tau_i = a few ms)
    assert plant.state[S_IL] == pytest.approx(3.0, abs=1e-6)
    assert plant.state[S_OMEGA] != ref.state[S_OMEGA]


def test_the_fault_report_times_recovery_against_the_no_fault_power():
    dt, n = 0.01, 500
    omega, prot = np.linspace(0, 5, n), np.zeros(n)
    prot[250:260] = 1.0
    ref = np.full(n, 1.0)
    e = ref.copy()
    e[100:300] = 0.5  # a 1 s fault at 1 s, power back at 3 s
    rep = fault_report([parse_fault("open:load:1:1")], dt, omega, prot, e, ref)[0]
    assert rep["t0_s"] == 1.0 and rep["t1_s"] == 2.0
    assert rep["recovery_s"] == pytest.approx(1.0)
    assert rep["protection_during_s"] == 0.0 and rep["protection_after_s"] == pytest.approx(0.1)
    assert rep["max_omega_during_rad_s"] == omega[199] and rep["max_omega_after_rad_s"] == 5.0
    assert fault_report([parse_fault("open:load:1:1")], dt, omega, prot, e, None)[0][
        "recovery_s"] is None


@pytest.mark.parametrize("controller,faults", [
    ("kw2", ("offset:U_w:1:2:2", "short:load:3:0.5")),
    ("mppt1", ("stuck:Omega_r:1:0.5", "noise:V_L:2:1:3", "open:load:3.5:0.5",
               "gain:I_L:4:1:1.5")),
])
def test_a_faulted_lockstep_run_equals_the_faulted_offline_run(controller, faults):
    spec = BenchSpec(WIND, controller, DURATION, seed=3, plant_faults=faults)
    result = run_bench(spec, resolve_bus("virtual"))
    off = Scenario(WIND, DURATION, spec.plant_params(), seed=3).run(controller, faults=faults)
    assert_same_energies(result, off.metrics)
    assert result["plant_faults"] == off.metrics["plant_faults"]
    assert [f["fault"] for f in result["plant_faults"]] == list(faults)


def test_drop_stops_the_frame_for_exactly_its_ticks_and_the_mcap_shows_each_fault(tmp_path):
    from mcap.reader import make_reader

    log = tmp_path / "run.mcap"
    faults = ("drop:PlantMeasA:1:0.25", "drop:PlantMeasB:2:0.05", "offset:U_w:3:1:1")
    spec = BenchSpec(WIND, "kw2", 4.0, seed=3, plant_faults=faults)
    result = run_bench(spec, resolve_bus("virtual"), log=str(log))
    assert result["ticks"] == 400
    counts, events = {}, []
    with open(log, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/faults":
                events.append(message.data)
    assert counts["/can/PlantMeasA"] == 400 - 25 and counts["/can/PlantMeasB"] == 400 - 5
    import json

    events = [json.loads(e) for e in events]
    assert [(e["fault"], e["event"], e["tick"]) for e in events] == [
        (faults[0], "start", 100), (faults[0], "end", 125), (faults[1], "start", 200),
        (faults[1], "end", 205), (faults[2], "start", 300), (faults[2], "end", 400)]
