"""The range rule every wind obeys (docs/wind.md "Valid ranges", with the reasons below its
table): every sample within 0 .. WIND_MAX_M_S, every parameter
within its range, each refusal one line naming the input, its value and the range."""

from __future__ import annotations

import math
from typing import Callable, TypeVar

import numpy as np

from dbc.errors import SpecError
from plant_emulator.params import check_seed

T = TypeVar("T")

WIND_MAX_M_S = 40.0                    # every sample of every wind: 0 .. 40 m/s


def require(spec: str, name: str, value: float, ok: bool, requirement: str) -> None:
    """SpecError ``<spec>: <name> must be <requirement>, got <value>`` unless ``ok``."""
    if not ok:
        raise SpecError(f"wind spec {spec!r}: {name} must be {requirement}, got {value:g}")


def within(spec: str, name: str, value: float, lo: float, hi: float, unit: str = "") -> None:
    """SpecError ``<spec>: <name> must be within <lo> .. <hi> <unit>, got <value>`` unless
    lo <= value <= hi."""
    require(spec, name, value, lo <= value <= hi,
             f"within {lo:g} .. {hi:g}" + (f" {unit}" if unit else ""))


def check_wind_samples(source: str, u: np.ndarray, dt_s: float) -> np.ndarray:
    """``u`` (a wind sampled every dt_s [s]) if every sample is within 0 .. WIND_MAX_M_S, else
    SpecError ``<source>: the generated wind reaches <first bad sample> m/s at t = <its time>``.
    A min and a max over the array, nothing more unless it fails."""
    lo, hi = float(np.min(u, initial=0.0)), float(np.max(u, initial=0.0))
    if lo >= 0.0 and hi <= WIND_MAX_M_S:  # nan fails both
        return u
    bad = np.flatnonzero(~((u >= 0.0) & (u <= WIND_MAX_M_S)))[0]
    raise SpecError(f"{source}: the generated wind reaches {u[bad]:g} m/s at t = "
                    f"{bad * dt_s:g} s, outside the model's 0 .. {WIND_MAX_M_S:g} m/s")


def time_grid(spec: str, duration_s: float, dt_s: float) -> np.ndarray:
    """Sample times k dt_s [s], k = 0 .. round(duration_s / dt_s)."""
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise SpecError(f"wind {spec!r}: duration_s must be a finite number >= 0, "
                        f"got {duration_s!r}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise SpecError(f"wind {spec!r}: dt_s must be a finite number > 0, got {dt_s!r}")
    return np.arange(round(duration_s / dt_s) + 1) * float(dt_s)


def parse_number(spec: str, name: str, text: str, noun: str = "wind spec") -> float:
    """A finite float parsed from ``text``, else SpecError naming the spec (``noun`` and the
    spec: a wind spec, a plant fault) and the parameter."""
    try:
        value = float(text)
    except ValueError:
        raise SpecError(f"{noun} {spec!r}: {name} {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise SpecError(f"{noun} {spec!r}: {name} must be finite, got {text.strip()!r}")
    return value


def parse_seed(spec: str, text: str) -> int:
    """An integer seed 0 .. SEED_MAX parsed from ``text`` (plant_emulator.params.check_seed)."""
    try:
        return check_seed(text.strip())
    except SpecError as exc:
        raise SpecError(f"wind spec {spec!r}: {exc}") from None


def keyword_values(spec: str, items: list[str], keys: tuple[str, ...],
                   convert: Callable[[str, str], T]) -> dict[str, T]:
    """``KEY=VALUE`` items as {key: convert(key, value text)}, each key one of ``keys`` and at
    most once, else SpecError naming the spec and the item (items checked in order)."""
    values: dict[str, T] = {}
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq:
            raise SpecError(f"wind spec {spec!r}: expected KEY=VALUE, got {item.strip()!r}")
        if key not in keys:
            raise SpecError(f"wind spec {spec!r}: unknown key {key!r} (keys: {', '.join(keys)})")
        if key in values:
            raise SpecError(f"wind spec {spec!r}: key {key!r} given twice")
        values[key] = convert(key, text)
    return values
