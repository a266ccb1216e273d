"""Plant faults (a HIL fault-insertion unit): :class:`PlantFault` and its parser, pure Python.

``KIND:TARGET:T0:DURATION[:VALUE]`` (docs/plant-model.md "Fault insertion"): sensor faults
(stuck, offset, gain, noise) change what the plant publishes, never its physics; drop stops a
frame; load faults (open, short) change the physics. These are PLANT faults: the bus faults of
`bench soak` (bench/orchestration/spec.py Fault, injector.py) are a different thing. The numba
side (tables applied per tick) is plant_emulator/fault_kernels.py; the per-fault report is
:func:`fault_report`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dbc.errors import SpecError
from plant_emulator.winds.wind_checks import parse_number

SENSOR_TARGETS = ("U_w", "Omega_r", "I_L", "V_L")  # index = the measurement z's index
MESSAGE_TARGETS = ("PlantMeasA", "PlantMeasB")
LOAD_TARGETS = ("load",)
# kind -> (code of fault_kernels, targets, takes a VALUE)
KINDS = {"stuck": (1, SENSOR_TARGETS, False), "offset": (2, SENSOR_TARGETS, True),
         "gain": (3, SENSOR_TARGETS, True), "noise": (4, SENSOR_TARGETS, True),
         "drop": (5, MESSAGE_TARGETS, False), "open": (6, LOAD_TARGETS, False),
         "short": (7, LOAD_TARGETS, False)}
GRAMMAR = "KIND:TARGET:T0:DURATION[:VALUE]"
RECOVERY_TOLERANCE = 0.05  # within 5 % of the no-fault power
WINDOW_S = 1.0             # P_elec averaged over 1 s windows


def _text(x: float) -> str:
    """x short (%g) where that is exact, else repr: the spec parses back to the same float."""
    return f"{x:g}" if float(f"{x:g}") == x else repr(float(x))


@dataclass(frozen=True)
class PlantFault:
    """One inserted fault: ``kind`` on ``target`` from ``t0_s`` for ``duration_s`` [s]."""

    kind: str
    target: str
    t0_s: float
    duration_s: float
    value: float | None = None

    @property
    def code(self) -> int:
        return KINDS[self.kind][0]

    @property
    def index(self) -> int:
        """The measurement index of a sensor target, the message index of drop, else 0."""
        targets = KINDS[self.kind][1]
        return targets.index(self.target)

    @property
    def spec(self) -> str:
        """The fault as text that parses back to it exactly."""
        tail = "" if self.value is None else f":{_text(self.value)}"
        return f"{self.kind}:{self.target}:{_text(self.t0_s)}:{_text(self.duration_s)}{tail}"

    def ticks(self, dt_control_s: float) -> tuple[int, int]:
        """[k0, k1): the control ticks the fault is active (at least one)."""
        k0 = int(round(self.t0_s / dt_control_s))
        return k0, k0 + max(1, int(round(self.duration_s / dt_control_s)))

    def check_in_run(self, duration_s: float) -> "PlantFault":
        """SpecError unless 0 <= T0 and T0 + DURATION <= the run's duration."""
        if self.t0_s < 0 or self.t0_s + self.duration_s > duration_s + 1e-9:
            raise SpecError(f"fault {self.spec!r}: [{self.t0_s:g}, "
                            f"{self.t0_s + self.duration_s:g}] s is outside the run "
                            f"(0 .. {duration_s:g} s)")
        return self

    def plan(self, dt_control_s: float) -> dict:
        """The JSON of the fault (the run's report and the MCAP /faults channel)."""
        k0, k1 = self.ticks(dt_control_s)
        return {"fault": self.spec, "kind": self.kind, "target": self.target,
                "value": self.value, "t0_s": k0 * dt_control_s, "t1_s": k1 * dt_control_s,
                "k0": k0, "k1": k1}


def parse_fault(spec: str) -> PlantFault:
    """``KIND:TARGET:T0:DURATION[:VALUE]`` -> PlantFault; a one-line SpecError on bad input."""
    parts = str(spec).split(":")
    if len(parts) not in (4, 5):
        raise SpecError(f"fault {spec!r}: expected {GRAMMAR}")
    kind, target = parts[0], parts[1]
    if kind not in KINDS:
        raise SpecError(f"fault {spec!r}: unknown kind {kind!r} (one of {', '.join(KINDS)})")
    _, targets, takes_value = KINDS[kind]
    if target not in targets:
        raise SpecError(f"fault {spec!r}: {kind} acts on {', '.join(targets)}, not {target!r}")
    t0 = parse_number(spec, "T0", parts[2], "fault")
    duration = parse_number(spec, "DURATION", parts[3], "fault")
    if t0 < 0:
        raise SpecError(f"fault {spec!r}: T0 must be >= 0 s, got {t0:g}")
    if duration <= 0:
        raise SpecError(f"fault {spec!r}: DURATION must be > 0 s, got {duration:g}")
    if takes_value and len(parts) == 4:
        raise SpecError(f"fault {spec!r}: {kind} needs a VALUE ({GRAMMAR})")
    if not takes_value and len(parts) == 5:
        raise SpecError(f"fault {spec!r}: {kind} takes no VALUE")
    value = parse_number(spec, "VALUE", parts[4], "fault") if takes_value else None
    if kind == "noise" and value < 0:
        raise SpecError(f"fault {spec!r}: a noise sd must be >= 0, got {value:g}")
    return PlantFault(kind, target, t0, duration, value)


def parse_faults(specs, duration_s: float | None = None) -> tuple[PlantFault, ...]:
    """Every spec parsed (PlantFault objects pass through), checked against the run."""
    faults = tuple(s if isinstance(s, PlantFault) else parse_fault(s) for s in specs or ())
    if duration_s is not None:
        for f in faults:
            f.check_in_run(duration_s)
    return faults


def fault_table(faults, dt_control_s: float) -> np.ndarray:
    """(n, 5) float rows (code, index, k0, k1, value) for fault_kernels."""
    table = np.zeros((len(faults), 5))
    for row, f in zip(table, faults):
        k0, k1 = f.ticks(dt_control_s)
        row[:] = (f.code, f.index, k0, k1, 0.0 if f.value is None else f.value)
    return table


def fault_draws(faults, n_ticks: int, seed: int) -> np.ndarray:
    """(n, n_ticks) standard normal draws of each noise burst, seeded by (seed, fault's index)."""
    draws = np.zeros((len(faults), n_ticks))
    for i, f in enumerate(faults):
        if f.kind == "noise":
            draws[i] = np.random.default_rng([int(seed), i, 26]).standard_normal(n_ticks)
    return draws


def window_power(e_tick: np.ndarray, dt_control_s: float) -> np.ndarray:
    """Mean P_elec [W] of each WINDOW_S window from the per-tick electrical energies [J]."""
    n = max(1, int(round(WINDOW_S / dt_control_s)))
    m = len(e_tick) // n
    return e_tick[: m * n].reshape(m, n).sum(axis=1) / (n * dt_control_s)


def fault_report(faults, dt_control_s: float, omega: np.ndarray, prot: np.ndarray,
                 e_tick: np.ndarray, e_ref: np.ndarray | None) -> list[dict]:
    """Per fault: its plan, max omega_r during and after it, protection time during and after,
    and the time from its end to the first 1 s window whose mean P_elec is within 5 % of the
    no-fault run's (``e_ref``, per-tick energies; None: not reported)."""
    n = len(omega)
    win = window_power(e_tick, dt_control_s)
    ref = None if e_ref is None else window_power(e_ref, dt_control_s)
    per = max(1, int(round(WINDOW_S / dt_control_s)))
    out = []
    for f in faults:
        rep = f.plan(dt_control_s)
        k0, k1 = min(rep["k0"], n), min(rep["k1"], n)
        rep["max_omega_during_rad_s"] = float(omega[k0:k1].max()) if k1 > k0 else None
        rep["max_omega_after_rad_s"] = float(omega[k1:].max()) if n > k1 else None
        rep["protection_during_s"] = float(prot[k0:k1].sum() * dt_control_s)
        rep["protection_after_s"] = float(prot[k1:].sum() * dt_control_s)
        rep["recovery_s"] = None
        if ref is not None:
            for w in range(-(-k1 // per), len(win)):
                if abs(win[w] - ref[w]) <= RECOVERY_TOLERANCE * abs(ref[w]):
                    rep["recovery_s"] = w * per * dt_control_s - k1 * dt_control_s
                    break
        out.append(rep)
    return out
