"""The cantools model of dbc/vawt.dbc and the names the bus contract gives its numbers.

Every frame id, signal range and enum comes from the DBC itself: the PlantMode and TimingMode
values, the policy ids, the PlantStatus.Faults and CtrlStatus.Health bits from its VAL_ tables,
whose kind its ``ValueTableKind`` attribute states (docs/bus.md). Nodes never pack bytes
themselves (:mod:`dbc.codec`).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cantools

DBC_PATH = Path(__file__).resolve().parent / "vawt.dbc"

VALUE_TABLE_KIND = "ValueTableKind"  # the DBC's signal attribute: what its VAL_ table is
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


def value_table_kind(signal: cantools.database.can.Signal) -> str | None:
    """What a signal's VAL_ table is, by its ``ValueTableKind`` attribute (default ``Names``):
    ``Names`` (each value a state, shown by its name in a log), ``Numbers`` (names of numbers
    that stay numbers in a log: PolicyId) or ``Bits`` (each entry one bit's mask, a value their
    sum: Faults, Health); None without a table."""
    if not signal.choices:
        return None
    specifics = signal.dbc
    attribute = specifics.attributes.get(VALUE_TABLE_KIND) if specifics else None
    if attribute is None:
        definition = specifics.attribute_definitions.get(VALUE_TABLE_KIND) if specifics else None
        return str(getattr(definition, "default_value", None) or "Names")
    value = attribute.value
    return attribute.definition.choices[value] if isinstance(value, int) else str(value)


def bits(message: str, signal: str) -> dict[str, int]:
    """A bit field's VAL_ table (kind ``Bits``) as {name: mask}; ValueError unless every mask is
    one bit."""
    sig = database().get_message_by_name(message).get_signal_by_name(signal)
    table = choices(message, signal)
    if value_table_kind(sig) != "Bits" or any(v <= 0 or v & (v - 1) for v in table.values()):
        raise ValueError(f"{message}.{signal}: not a VAL_ table of single-bit masks")
    return table


PLANT_MODES = choices("PlantStatus", "PlantMode")
MODE_INIT = PLANT_MODES["INIT"]
MODE_CONTROLLER = PLANT_MODES["CONTROLLER"]
MODE_SAFE_LAW = PLANT_MODES["SAFE_LAW"]
MODE_PROTECTION = PLANT_MODES["PROTECTION"]
MODE_DONE = PLANT_MODES["DONE"]
MODE_STOPPED = PLANT_MODES["STOPPED"]
TIMING_MODES = choices("PlantStatus", "TimingMode")
FAULT_BITS = bits("PlantStatus", "Faults")   # {name: mask}; the plant's kernels copy them as ints
HEALTH_BITS = bits("CtrlStatus", "Health")
H_MEAS_STALE = HEALTH_BITS["meas_stale"]
H_HOLDING = HEALTH_BITS["holding"]
H_PARAM_REJECTED = HEALTH_BITS["param_rejected"]
H_PARAM_LOADING = HEALTH_BITS["param_loading"]
H_EST_SATURATED = HEALTH_BITS["est_saturated"]
# CtrlStatus.PolicyId (0: any other policy) and ParamHeader.BlockPolicy
POLICY_IDS = choices("CtrlStatus", "PolicyId")
THETA_SIZES = {"rbf-paper": 12, "rbf-rich": 42}  # values of a theta block per policy
BLOCK_POLICIES = {POLICY_IDS[name]: (name, n) for name, n in THETA_SIZES.items()}
