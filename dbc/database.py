"""The cantools model of dbc/vawt.dbc and the names the bus contract gives its numbers.

Every frame id, signal range and enum comes from the DBC itself: the PlantMode and TimingMode
values from its VAL_ tables, the CtrlStatus.Health bits and the policy ids from the contract
stated in its comments (docs/bus.md). Nodes never pack bytes themselves (:mod:`dbc.codec`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cantools

DBC_PATH = Path(__file__).resolve().parent / "vawt.dbc"

# CtrlStatus.Health bits
H_MEAS_STALE, H_HOLDING, H_PARAM_REJECTED, H_PARAM_LOADING, H_EST_SATURATED = 1, 2, 4, 8, 16
# CtrlStatus.PolicyId (0: any other policy) and ParamHeader.BlockPolicy
POLICY_IDS = {"kw2": 1, "mppt1": 2, "mppt2": 3, "rbf-paper": 4, "rbf-rich": 5, "oracle": 6,
              "rlmcmc": 7}
THETA_SIZES = {"rbf-paper": 12, "rbf-rich": 42}  # values of a theta block per policy
BLOCK_POLICIES = {POLICY_IDS[name]: (name, n) for name, n in THETA_SIZES.items()}
# the frames of one parameter block, in the order they are sent (docs/bus.md, "Parameter block")
PARAM_MESSAGES = ("ParamHeader", "ParamFresh", "ParamData", "ParamAuth")


@lru_cache(maxsize=4)
def database(path: str | Path = DBC_PATH) -> cantools.database.can.Database:
    """The cantools model of the DBC (loaded once per process)."""
    return cantools.database.load_file(str(path), strict=True)


def signal_range(message: str, signal: str) -> tuple[float, float]:
    """The DBC's [minimum, maximum] of one signal, in its physical unit."""
    s = database().get_message_by_name(message).get_signal_by_name(signal)
    return float(s.minimum), float(s.maximum)


def cycle_time_s(name: str) -> float | None:
    """The DBC's cycle time of one message [s] (None for event frames)."""
    ms = database().get_message_by_name(name).cycle_time
    return ms / 1000.0 if ms else None


def choices(message: str, signal: str) -> dict[str, int]:
    """A signal's VAL_ table as {name: value}."""
    sig = database().get_message_by_name(message).get_signal_by_name(signal)
    return {str(name): int(value) for value, name in sig.choices.items()}


PLANT_MODES = choices("PlantStatus", "PlantMode")
MODE_INIT = PLANT_MODES["INIT"]
MODE_CONTROLLER = PLANT_MODES["CONTROLLER"]
MODE_SAFE_LAW = PLANT_MODES["SAFE_LAW"]
MODE_PROTECTION = PLANT_MODES["PROTECTION"]
MODE_DONE = PLANT_MODES["DONE"]
MODE_STOPPED = PLANT_MODES["STOPPED"]
TIMING_MODES = choices("PlantStatus", "TimingMode")
