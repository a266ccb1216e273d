"""The plant and controller nodes of a bus run (built in this process with thread nodes, or inside
their own processes, bench/orchestration/child.py) and the run's scenario they share."""

from __future__ import annotations

from bench.orchestration.spec import BenchSpec
from controller.node import ControllerNode
from controller.runtime import ControllerRuntime
from dbc.auth import controller_auth
from dbc.bus import BusConfig
from dbc.errors import SpecError
from learner.sim.simulator import Scenario
from plant_emulator.faults import parse_faults
from plant_emulator.node import PlantNode
from plant_emulator.plant import Plant


def run_scenario(spec: BenchSpec) -> Scenario:
    """The run's wind sampled and its inputs checked (one-line SpecErrors), as `bench simulate`
    builds them: the same wind samples reach the plant node, bit for bit."""
    scenario = Scenario(spec.wind, spec.duration_s, spec.plant_params(), seed=spec.seed)
    parse_faults(spec.plant_faults, scenario.duration_s)  # plant faults inside the run
    return scenario


def make_plant_node(spec: BenchSpec, bus: BusConfig, scenario=None, tick_hook=None) -> PlantNode:
    scenario = scenario or run_scenario(spec)
    plant = Plant(scenario.plant, scenario.u, noise_seed=spec.seed, faults=spec.plant_faults)
    node = PlantNode(bus, plant, mode=spec.mode, timeout_s=spec.lockstep_timeout_s,
                     safe_wait_s=spec.safe_wait_s, tick_hook=tick_hook)
    if spec.plant_faults:  # the fault report's no-fault power: the same run offline
        try:
            node.fault_reference = scenario.reference_energies(spec.controller)
        except SpecError:  # a controller with no offline twin (c:): no recovery times
            node.fault_reference = None
    return node


def make_controller_node(spec: BenchSpec, bus: BusConfig, scenario=None,
                         policy=None) -> ControllerNode:
    if policy is None:
        scenario = scenario or run_scenario(spec)
        policy = scenario.bind(spec.controller)
    auth = controller_auth(spec.key_file) if spec.key_file else None
    return ControllerNode(bus, ControllerRuntime(policy, spec.plant_params()), auth=auth)
