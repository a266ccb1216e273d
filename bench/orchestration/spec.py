"""One bus run's inputs (:class:`BenchSpec`) and its fault plan (:class:`Fault`).

Light on purpose (no wind, plant or controller code): the process supervisor imports it, and
under qemu TCG every module a process imports costs seconds. The run's scenario (the sampled
wind) is built where a node needs it: :func:`bench.orchestration.nodes.run_scenario`."""

from __future__ import annotations

from dataclasses import dataclass

from dbc.protocol import LOCKSTEP_TIMEOUT_S
from plant_emulator.params import PlantParams

SUPERVISOR_ACTIONS = ("kill_controller", "restart_controller")
SOAK_PROFILES = ("none", "standard")  # `bench soak --faults`: bench/soak/soak_faults.py's fault plans
FAULT_ACTIONS = ("kill_controller", "restart_controller", "corrupt_crc", "bad_dlc", "unknown_id",
                 "out_of_range", "replay", "flood", "corrupt_meas", "param_block")


@dataclass(frozen=True)
class BenchSpec:
    """One bus run's inputs (picklable: processes rebuild their node from it)."""

    wind: str
    controller: str
    duration_s: float
    plant: str = ""
    noise: str = "on"
    seed: int = 0
    mode: str = "lockstep"
    lockstep_timeout_s: float = LOCKSTEP_TIMEOUT_S
    safe_wait_s: float = 0.01
    key_file: str | None = None  # the controller's parameter key file (dbc/auth.py); None: no key
    plant_faults: tuple[str, ...] = ()  # `--fault` specs (plant_emulator/faults.py), not Fault

    def plant_params(self) -> PlantParams:
        return PlantParams.from_knobs(self.plant, noise=self.noise == "on")


@dataclass(frozen=True)
class Fault:
    """Fault injection: ``action`` (one of FAULT_ACTIONS) when the plant reports ``tick``."""

    tick: int
    action: str
    count: int = 1
    payload: tuple = ()  # param_block: (version, theta values, crc32 override or None)

    def __post_init__(self):
        if self.action not in FAULT_ACTIONS:
            raise ValueError(f"unknown fault action {self.action}")
