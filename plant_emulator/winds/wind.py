"""Wind profiles U_w(t) [m/s] sampled at the plant step (docs/wind.md).

:func:`parse_wind` builds a wind from a spec string (``step:A``, ``sine:MEAN,AMP,OMEGA``,
``ramp:FROM,TO,RATE[,T0]``, ``dryden[:KEY=V,...]``, ``kaimal:KEY=V,...``,
``iec:COND,KEY=V,...`` (plant_emulator.winds.iec_wind), ``file:PATH``; grammar, keys and defaults in
docs/wind.md "Spec grammar"); ``sample(duration_s, dt_s)`` returns the float64 array U_w(k dt)
[m/s] for k = 0 .. round(duration_s / dt_s), clipped at 0, the same values on every call (random
winds re-seed numpy's PCG64 each time). A bad spec, a bad CSV file or a value outside the valid
ranges (the constants here, in plant_emulator.winds.turbulence and plant_emulator.winds.wind_checks;
docs/wind.md "Valid ranges", which says why each range holds) raises SpecError, one line naming
the input, its value and the range."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from dbc.errors import SpecError
from plant_emulator.winds.iec_wind import IecWind
from plant_emulator.winds.turbulence import DrydenWind, KaimalWind
from plant_emulator.winds.wind_checks import (
    WIND_MAX_M_S,
    keyword_values,
    parse_number,
    parse_seed,
    require,
    time_grid,
    within,
)

# ---- valid ranges of the deterministic winds (inclusive; docs/wind.md) -----------------------
SINE_OMEGA_MAX_RAD_S = 10.0            # >= 60 control ticks (10 ms) per period
RAMP_MAX_RATE_M_S2 = 20.0              # a ramp's rate, either way (the bus's dU_w/dt range)


class Wind(Protocol):
    """A wind profile: the spec it came from and its samples at the plant step."""

    spec: str

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """U_w [m/s] at t_k = k dt_s, k = 0 .. round(duration_s / dt_s), clipped at 0."""
        ...


def parse_wind(spec: str) -> Wind:
    """Build the wind a spec string names (grammar in docs/wind.md); SpecError if bad."""
    kind, _, args = spec.strip().partition(":")
    kind = kind.strip()
    if kind == "step":
        return StepWind(spec, *_positional(spec, args, ("the amplitude",)))
    if kind == "sine":
        return SineWind(spec, *_positional(spec, args, ("mean", "amp", "omega")))
    if kind == "ramp":
        return RampWind(spec, *_positional(spec, args, ("from", "to", "rate"), ("t0",)))
    if kind == "dryden":
        return DrydenWind(spec, **_keywords(spec, args, DrydenWind))
    if kind == "kaimal":
        return KaimalWind(spec, **_keywords(spec, args, KaimalWind))
    if kind == "iec":
        return IecWind.parse(spec, args)
    if kind == "file":
        return FileWind.load(spec, args.strip())
    raise SpecError(f"wind spec {spec!r}: unknown kind {kind!r} (kinds: step, sine, ramp, "
                    "dryden, kaimal, iec, file)")


def _positional(spec: str, args: str, names: tuple[str, ...],
                optional: tuple[str, ...] = ()) -> list[float]:
    """One comma-separated number per name, in order, then at most one per optional name."""
    items = args.split(",") if args.strip() else []
    if not len(names) <= len(items) <= len(names) + len(optional):
        count = f"{len(names)} .. {len(names) + len(optional)}" if optional else f"{len(names)}"
        listed = ", ".join(names) + "".join(f"[, {name}]" for name in optional)
        raise SpecError(f"wind spec {spec!r}: expected {count} comma-separated number(s) "
                        f"({listed}), got {len(items)}")
    return [parse_number(spec, name, item) for name, item in zip(names + optional, items)]


def _keywords(spec: str, args: str, cls: type) -> dict[str, float | int]:
    """``KEY=VALUE`` items checked against the fields of ``cls`` (all but ``spec``)."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and f.name != "spec"}
    def convert(key: str, text: str) -> float | int:
        return parse_seed(spec, text) if key == "seed" else parse_number(spec, key, text)

    values = keyword_values(spec, args.split(",") if args.strip() else [], tuple(fields), convert)
    missing = [name for name, f in fields.items()
               if f.default is dataclasses.MISSING and name not in values]
    if missing:
        raise SpecError(f"wind spec {spec!r}: missing required key(s) {', '.join(missing)}")
    return values


@dataclass(frozen=True)
class StepWind:
    """Constant ``amplitude`` [m/s] from t = 0 (the paper's stage-1 step)."""

    spec: str
    amplitude: float

    def __post_init__(self) -> None:
        within(self.spec, "the amplitude", self.amplitude, 0.0, WIND_MAX_M_S, "m/s")

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """U = amplitude [m/s] at every sample."""
        return np.full(len(time_grid(self.spec, duration_s, dt_s)), self.amplitude)


@dataclass(frozen=True)
class SineWind:
    """U = mean + amp sin(omega t): mean, amp [m/s], omega [rad/s] (paper stage 2: 10, 2, 0.2)."""

    spec: str
    mean: float
    amp: float
    omega: float

    def __post_init__(self) -> None:
        within(self.spec, "mean", self.mean, 0.0, WIND_MAX_M_S, "m/s")
        require(self.spec, "amp", self.amp, 0.0 <= self.amp <= self.mean,
                 f"within 0 .. mean = {self.mean:g} m/s (the wind never goes negative)")
        require(self.spec, "mean + amp", self.mean + self.amp,
                 self.mean + self.amp <= WIND_MAX_M_S, f"<= {WIND_MAX_M_S:g} m/s")
        within(self.spec, "omega", self.omega, 0.0, SINE_OMEGA_MAX_RAD_S, "rad/s")

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """mean + amp sin(omega t_k) [m/s] (clipped at 0 against rounding)."""
        t = time_grid(self.spec, duration_s, dt_s)
        return np.maximum(self.mean + self.amp * np.sin(self.omega * t), 0.0)


@dataclass(frozen=True)
class RampWind:
    """U = u_from [m/s] until t0 [s], then a straight line at ``rate`` [m/s per s] to u_to, held."""

    spec: str
    u_from: float
    u_to: float
    rate: float
    t0: float = 0.0

    def __post_init__(self) -> None:
        within(self.spec, "from", self.u_from, 0.0, WIND_MAX_M_S, "m/s")
        within(self.spec, "to", self.u_to, 0.0, WIND_MAX_M_S, "m/s")
        require(self.spec, "rate", self.rate, 0.0 < self.rate <= RAMP_MAX_RATE_M_S2,
                 f"> 0 and <= {RAMP_MAX_RATE_M_S2:g} m/s per s")
        require(self.spec, "t0", self.t0, self.t0 >= 0.0, ">= 0 s")

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """The ramp at t_k [m/s]; SpecError if t0 lies beyond the run's duration_s."""
        t = time_grid(self.spec, duration_s, dt_s)
        require(self.spec, "t0", self.t0, self.t0 <= duration_s,
                 f"within the run's 0 .. {duration_s:g} s")
        rise = np.clip(self.rate * (t - self.t0), 0.0, abs(self.u_to - self.u_from))
        return self.u_from + math.copysign(1.0, self.u_to - self.u_from) * rise


@dataclass(frozen=True, eq=False)
class FileWind:
    """A measured wind: samples u_m_s [m/s] at strictly increasing times t_s [s], read-only."""

    spec: str
    path: Path
    t_s: np.ndarray
    u_m_s: np.ndarray

    @classmethod
    def load(cls, spec: str, path: str) -> FileWind:
        """Read a ``t,u`` CSV; SpecError naming the file and line of the first problem."""
        if not path:
            raise SpecError(f"wind spec {spec!r}: expected file:PATH.csv")
        t, u = _read_wind_csv(Path(path))
        t.setflags(write=False)
        u.setflags(write=False)
        return cls(spec, Path(path), t, u)

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """The file's wind linearly interpolated at t_k [m/s], ends held."""
        return np.interp(time_grid(self.spec, duration_s, dt_s), self.t_s, self.u_m_s)


def _read_wind_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and speeds [m/s] of a CSV whose header names columns t and u (others ignored)."""
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"wind file '{path}': cannot read it ({exc})") from None
    rows = [(number, line) for number, line in enumerate(lines, 1) if line.strip()]
    if not rows:
        raise SpecError(f"wind file '{path}', line 1: file is empty, expected a header t,u")

    def fail(number: int, problem: str) -> SpecError:
        return SpecError(f"wind file '{path}', line {number}: {problem}")

    header_line, header = rows[0][0], [name.strip() for name in rows[0][1].split(",")]
    if "t" not in header or "u" not in header:
        raise fail(header_line, f"header must name columns t and u, got {rows[0][1].strip()!r}")
    if len(rows) == 1:
        raise fail(header_line, "no data rows after the header")
    i_t, i_u = header.index("t"), header.index("u")
    t = np.empty(len(rows) - 1)
    u = np.empty(len(rows) - 1)
    for k, (number, line) in enumerate(rows[1:]):
        fields = line.split(",")
        if len(fields) != len(header):
            raise fail(number, f"expected {len(header)} columns, got {len(fields)}")
        for column, index, out in (("t", i_t, t), ("u", i_u, u)):
            try:
                out[k] = float(fields[index])
            except ValueError:
                raise fail(number, f"{column} {fields[index].strip()!r} is not a number") from None
            if not math.isfinite(out[k]):
                raise fail(number, f"{column} is {fields[index].strip()}, expected a finite number")
        if k and t[k] <= t[k - 1]:
            raise fail(number, f"time {t[k]:g} s is not after the previous {t[k - 1]:g} s "
                               "(t must strictly increase)")
        if u[k] < 0:
            raise fail(number, f"negative wind speed {u[k]:g} m/s "
                               f"(valid: 0 .. {WIND_MAX_M_S:g} m/s)")
        if u[k] > WIND_MAX_M_S:
            raise fail(number, f"wind speed {u[k]:g} m/s is above the model's "
                               f"{WIND_MAX_M_S:g} m/s (valid: 0 .. {WIND_MAX_M_S:g} m/s)")
    return t, u
