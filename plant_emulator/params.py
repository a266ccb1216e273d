"""The one parameter definition of the plant (docs/plant-model.md), with units.

Everything numeric about the turbine lives here; kernels receive it packed as a float64 array
(:meth:`PlantParams.pack`) whose layout is the ``P_*`` index constants below.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from dbc.errors import SpecError

CP_POLY = (-0.3015, 1.9004, -4.3520, 4.1121, -1.2969, 0.2954)  # p1..p6, C_p = sum p_k l^(7-k)
# The polynomial holds up to CP_FIT_EDGE (lambda of the nominal rotor, lambda / s with the knobs);
# beyond it C_q = CQ_LIFT - CQ_DRAG lambda^2, matched in value and slope at the edge
# (docs/plant-model.md, "Beyond the fit: lift and blade drag").
CP_FIT_EDGE = 2.5


def cq_fit(lam: float) -> float:
    """C_q = C_p / lambda of the fitted polynomial, by the kernels' Horner rule (bit for bit)."""
    p1, p2, p3, p4, p5, p6 = CP_POLY
    return ((((p1 * lam + p2) * lam + p3) * lam + p4) * lam + p5) * lam + p6


def _cq_extension() -> tuple[float, float]:
    """(CQ_LIFT, CQ_DRAG) of c - g lambda^2 with the fit's value and slope at CP_FIT_EDGE."""
    x = CP_FIT_EDGE
    slope = float(np.polyval(np.polyder(np.array(CP_POLY)), x))
    drag = -slope / (2.0 * x)
    return cq_fit(x) + drag * x * x, drag


CQ_LIFT, CQ_DRAG = _cq_extension()


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the additive Gaussian sensor noise (SI units)."""

    u_w_m_s: float = 0.2
    omega_rad_s: float = 0.05
    i_l_a: float = 0.01
    v_l_v: float = 0.05

    def as_array(self) -> np.ndarray:
        return np.array([self.u_w_m_s, self.omega_rad_s, self.i_l_a, self.v_l_v])


@dataclass(frozen=True)
class Quantisation:
    """Resolution of each bus signal (the DBC scaling), applied offline too so both paths agree."""

    u_w_m_s: float = 0.01
    omega_rad_s: float = 0.01
    i_l_a: float = 0.001
    v_l_v: float = 0.01
    i_ref_a: float = 0.001

    def measurement_array(self) -> np.ndarray:
        return np.array([self.u_w_m_s, self.omega_rad_s, self.i_l_a, self.v_l_v])


@dataclass(frozen=True)
class PlantParams:
    """Turbine, generator, load, protection and numerics. Nominal values from plant-model.md."""

    # rotor and aerodynamics
    j_r_kg_m2: float = 2.0
    r_r_m: float = 0.5
    l_b_m: float = 1.0
    b_fr_nms_rad: float = 0.02
    rho_kg_m3: float = 1.2
    u_floor_m_s: float = 0.1
    hub_height_m: float = 10.0  # the rotor's centre above ground: the IEC winds' z_hub
    # generator, rectifier, load (ASSUMED values of the spec)
    k_t_nm_a: float = 1.0
    pole_pairs: int = 4
    l_s_h: float = 1.0e-3
    r_s_ohm: float = 0.1
    i_max_a: float = 10.0
    tau_i_s: float = 5.0e-3
    # protection
    omega_trip_rad_s: float = 40.0
    omega_reset_rad_s: float = 35.0
    v_trip_v: float = 45.0
    # numerics
    dt_plant_s: float = 1.0e-3
    dt_control_s: float = 1.0e-2
    omega0_rad_s: float = 1.0
    i_l0_a: float = 0.0
    # variation knobs (aging, modelling error, field conditions)
    cp_amp: float = 1.0
    tsr_scale: float = 1.0
    friction: float = 1.0
    inertia: float = 1.0
    noise: SensorNoise = field(default_factory=SensorNoise)
    quant: Quantisation = field(default_factory=Quantisation)

    # ---- derived quantities -------------------------------------------------------------
    @property
    def phi_s_wb(self) -> float:
        """PMSG flux chosen so that E_SDC = K_t omega (energy-consistent)."""
        return self.k_t_nm_a * math.pi / (3.0 * math.sqrt(6.0) * self.pole_pairs)

    @property
    def l_dc_h(self) -> float:
        return 18.0 * self.l_s_h / math.pi**2

    @property
    def r_dc_ohm(self) -> float:
        return 18.0 * self.r_s_ohm / math.pi**2

    @property
    def steps_per_control(self) -> int:
        n = round(self.dt_control_s / self.dt_plant_s)
        if n < 1 or abs(n * self.dt_plant_s - self.dt_control_s) > 1e-12:
            raise SpecError("dt_control_s must be a whole multiple of dt_plant_s")
        return n

    def __post_init__(self) -> None:
        """The one check of the knobs' ranges (KNOB_RANGES), for --plant and code alike."""
        for name, (lo, hi) in KNOB_RANGES.items():
            value = getattr(self, name)
            if not lo <= value <= hi:  # also refuses nan
                raise SpecError(f"plant knob '{name}': {value:g} is outside its valid range "
                                f"{lo:g} .. {hi:.4g} ({KNOB_MEANINGS[name]})")

    # ---- knobs --------------------------------------------------------------------------
    @classmethod
    def from_knobs(cls, knobs: str = "", noise: bool = True) -> "PlantParams":
        """The plant of a run: nominal, with ``--plant`` knobs applied and, with ``noise`` False
        (``--noise off``), every sensor noise set to 0. The one place these two inputs combine."""
        plant = cls().with_knobs(knobs)
        return plant if noise else plant.without_noise()

    def with_knobs(self, text: str) -> "PlantParams":
        """Apply ``--plant K=V,...``: the variation knobs cp_amp, tsr_scale, friction, inertia
        within :data:`KNOB_RANGES` and the start knob omega0_rad_s within :data:`START_RANGES`,
        each at most once; SpecError (one line) otherwise."""
        if not text:
            return self
        changes: dict[str, float] = {}
        for item in text.split(","):
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep or not key:
                raise SpecError(f"plant knob '{item}': expected KEY=VALUE")
            if key not in KNOB_RANGES and key not in START_RANGES:
                raise SpecError(f"unknown plant knob '{key}' "
                                f"(knobs: {', '.join([*KNOB_RANGES, *START_RANGES])})")
            if key in changes:
                raise SpecError(f"plant knob '{key}' given twice")
            try:
                changes[key] = float(value)
            except ValueError:
                raise SpecError(f"plant knob '{key}': '{value.strip()}' is not a number") from None
            if key in START_RANGES and not (START_RANGES[key][0] <= changes[key]
                                            <= START_RANGES[key][1]):
                lo, hi = START_RANGES[key]
                raise SpecError(f"plant knob '{key}': {changes[key]:g} is outside its valid range "
                                f"{lo:g} .. {hi:g} ({KNOB_MEANINGS[key]})")
        return dataclasses.replace(self, **changes)  # __post_init__ checks KNOB_RANGES

    def without_noise(self) -> "PlantParams":
        return dataclasses.replace(self, noise=SensorNoise(0.0, 0.0, 0.0, 0.0))

    # ---- packing for the numba kernels --------------------------------------------------
    def pack(self) -> np.ndarray:
        """Float64 array in the ``P_*`` layout, knobs already folded in."""
        a = np.zeros(P_SIZE)
        a[P_J] = self.j_r_kg_m2 * self.inertia
        a[P_R] = self.r_r_m
        a[P_LB] = self.l_b_m
        a[P_B] = self.b_fr_nms_rad * self.friction
        a[P_RHO] = self.rho_kg_m3
        a[P_UFLOOR] = self.u_floor_m_s
        a[P_KT] = self.k_t_nm_a
        a[P_E_K] = 3.0 * math.sqrt(6.0) / math.pi * self.phi_s_wb * self.pole_pairs
        a[P_X_K] = self.pole_pairs * self.l_dc_h
        a[P_RDC] = self.r_dc_ohm
        a[P_RD_K] = 3.0 * self.l_s_h * self.pole_pairs / math.pi
        a[P_IMAX] = self.i_max_a
        a[P_TAU] = self.tau_i_s
        a[P_WTRIP] = self.omega_trip_rad_s
        a[P_WRESET] = self.omega_reset_rad_s
        a[P_VTRIP] = self.v_trip_v
        a[P_CPAMP] = self.cp_amp
        a[P_TSR] = self.tsr_scale
        a[P_CPSTAR] = CP_STAR
        return a


def _cp_optimum() -> tuple[float, float]:
    """lambda* and C_p* of the nominal polynomial (Newton on dC_p/dlambda)."""
    p = np.array(CP_POLY + (0.0,))
    dp = np.polyder(p)
    ddp = np.polyder(dp)
    lam = 1.25
    for _ in range(50):
        lam -= np.polyval(dp, lam) / np.polyval(ddp, lam)
    return float(lam), float(np.polyval(p, lam))


LAMBDA_STAR, CP_STAR = _cp_optimum()

(P_J, P_R, P_LB, P_B, P_RHO, P_UFLOOR, P_KT, P_E_K, P_X_K, P_RDC, P_RD_K, P_IMAX, P_TAU,
 P_WTRIP, P_WRESET, P_VTRIP, P_CPAMP, P_TSR, P_CPSTAR, P_SIZE) = range(20)


def p_star_w(u_m_s: np.ndarray | float, plant: PlantParams | None = None) -> np.ndarray:
    """Ideal power P* = rho C_p* r_r l_b U^3 [W] of wind speed U [m/s] (nominal plant by default)."""
    p = plant or PlantParams()
    return p.rho_kg_m3 * CP_STAR * p.r_r_m * p.l_b_m * np.asarray(u_m_s, dtype=float) ** 3


def rated_wind_m_s(p: PlantParams | None = None) -> float:
    """Rated wind U_r [m/s] of the NOMINAL model: the lowest wind at which the optimum (lambda*)
    needs the load-current limit, rho r_r^2 l_b U^2 C_p*/lambda* = b_fr lambda* U / r_r + K_t I_max
    (the steady rotor equation at lambda*)."""
    p = p or PlantParams()
    a = p.rho_kg_m3 * p.r_r_m**2 * p.l_b_m * CP_STAR / LAMBDA_STAR
    b = p.b_fr_nms_rad * LAMBDA_STAR / p.r_r_m
    c = p.k_t_nm_a * p.i_max_a
    return (b + math.sqrt(b * b + 4.0 * a * c)) / (2.0 * a)


def kw2_gain(p: PlantParams | None = None) -> float:
    """Optimal-torque gain K = rho r^4 l_b C_p* / lambda*^3 of the NOMINAL model [N m s^2/rad^2]."""
    p = p or PlantParams()
    return p.rho_kg_m3 * p.r_r_m**4 * p.l_b_m * CP_STAR / LAMBDA_STAR**3


# ---- valid ranges (docs/plant-model.md "Valid ranges"): outside them the model is not trusted ----
BETZ_CP = 16.0 / 27.0  # no rotor extracts more than this fraction of the wind's power
# (lo, hi) of every --plant knob, inclusive; nominal 1. Over all of them together the model's
# figures stay finite and close its energy balance for every wind of the range of
# plant_emulator.winds.wind (tests/test_bad_input_physics.py). The ends date from the
# polynomial's lambda^5 torque beyond the fit, which made a rotor in a calm wind too stiff for
# the step below tsr_scale 0.75 or inertia 0.5 (docs/plant-model.md "Valid ranges").
KNOB_RANGES = {
    "cp_amp": (0.5, BETZ_CP / CP_STAR),  # C_p' peak a C_p* <= the Betz limit: a <= 1.486
    "tsr_scale": (0.75, 1.5),            # lambda* from 0.94 to 1.88
    "friction": (0.1, 10.0),             # b_fr from 0.002 to 0.2 N m s/rad
    "inertia": (0.5, 2.0),               # J_r from 1 to 4 kg m^2
}
# The start knob: the rotor speed a run starts from (0 = standstill; nominal omega0_rad_s = 1),
# at most the overspeed trip. Checked by --plant only: code (relearn windows, tests) starts runs
# from logged or chosen states directly.
START_RANGES = {"omega0_rad_s": (0.0, PlantParams().omega_trip_rad_s)}
KNOB_MEANINGS = {
    "omega0_rad_s": "the rotor speed at t = 0 [rad/s], 0 = standstill",
    "cp_amp": "C_p amplitude a, up to the Betz limit 16/27 over C_p*",
    "tsr_scale": "tip-speed-ratio scale s",
    "friction": "factor on b_fr",
    "inertia": "factor on J_r",
}

SEED_MAX = 2**32 - 1  # seeds (sensor noise, winds) are integers 0 .. SEED_MAX, numpy's 32-bit words


def check_seed(seed: object, what: str = "seed") -> int:
    """``seed`` as an int if it is an integer 0 .. SEED_MAX (an int, or a string of digits),
    else SpecError ``<what> must be an integer within 0 .. 4294967295, got <seed>``."""
    value = None
    if isinstance(seed, str):
        text = seed.strip()
        value = int(text) if text.isascii() and text.isdigit() else None
    elif isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
        value = int(seed)
    if value is None or not 0 <= value <= SEED_MAX:
        raise SpecError(f"{what} must be an integer within 0 .. {SEED_MAX}, got {seed!r}")
    return value


# Peak memory of one run's inputs per simulated hour and copy: the wind at 1 ms (28.8 MB/h) and
# its generation's temporaries, the sensor-noise draws (11.5 MB/h), a trace when recorded; one
# scenario raises the peak RSS by about 190 MB per simulated hour (measured by bench soak).
RUN_MB_PER_SIM_HOUR = 200.0
MEMORY_SHARE = 0.8          # a run may use at most this share of MemAvailable
MEMORY_FALLBACK_MB = 4096.0  # assumed available where /proc/meminfo cannot be read


def _meminfo_mb(key: str) -> float:
    """/proc/meminfo's ``key`` (MemAvailable, MemTotal) [MB], MEMORY_FALLBACK_MB if unreadable."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return MEMORY_FALLBACK_MB


def mem_available_mb() -> float:
    """MemAvailable of this machine [MB] (MEMORY_FALLBACK_MB where it cannot be read)."""
    return _meminfo_mb("MemAvailable")


def mem_total_mb() -> float:
    """MemTotal of this machine [MB] (MEMORY_FALLBACK_MB where it cannot be read)."""
    return _meminfo_mb("MemTotal")


def check_memory(need_mb: float, what: str, detail: str) -> None:
    """SpecError (one line) unless ``need_mb`` fits in MEMORY_SHARE of MemAvailable."""
    avail_mb = mem_available_mb()
    if not need_mb <= MEMORY_SHARE * avail_mb:
        need = (f"about {need_mb / 1024:.3g} GiB of memory" if math.isfinite(need_mb) else
                "more memory than a float can count")  # e.g. 1e308 minutes
        raise SpecError(f"{what} needs {need} ({detail}); this machine has "
                        f"{avail_mb / 1024:.1f} GiB available")


UNIT_S = {"s": 1.0, "min": 60.0, "h": 3600.0}   # the units a duration is given in
UNIT_NAMES = {"s": "seconds", "min": "minutes", "h": "hours"}


def check_duration(duration: object, what: str = "duration", copies: int = 1,
                   unit: str = "s") -> float:
    """``duration`` [``unit``: "s", "min" or "h"] as seconds if it is a finite number > 0 whose
    run fits in memory (RUN_MB_PER_SIM_HOUR per simulated hour and per ``copies`` of the
    scenario, within MEMORY_SHARE of MemAvailable), else SpecError naming ``what`` in ``unit``."""
    try:
        value = float(duration)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise SpecError(f"{what} must be a positive number of {UNIT_NAMES[unit]}, "
                        f"got {duration!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise SpecError(f"{what} must be a positive number of {UNIT_NAMES[unit]}, "
                        f"got {duration!r}")
    check_memory(value * UNIT_S[unit] / 3600.0 * RUN_MB_PER_SIM_HOUR * copies,
                 f"{what} {value:g} {unit}",
                 f"{RUN_MB_PER_SIM_HOUR:.0f} MB per simulated hour"
                 + (f" and scenario copy, {copies} copies" if copies != 1 else "")
                 + ": the 1 ms wind and its temporaries, the noise draws")
    return value * UNIT_S[unit]
