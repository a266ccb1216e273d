"""The data of a twin fit (learner.twin.identify): the logged windows' ticks concatenated and cut
into multiple-shooting segments (:func:`fit_data`, :class:`FitData`), and the plant's rotor
model simulated on them with the residual and its Jacobian in the knobs (:func:`simulate`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.twin import twin_plant
from dbc.errors import SpecError
from learner.logs.logsignals import window_signals
from learner.logs.logwindows import DT_TICK_S, LoggedRun, Window
from learner.twin.twin import KNOBS
from plant_emulator.params import PlantParams
from plant_emulator.rotor import D_B, D_CPAMP, D_J, D_OMEGA0, D_SIZE, D_TSR, rotor_segments

SEGMENT_S = 5.0        # multiple-shooting segment [s of simulated time]
MIN_SEGMENT_TICKS = 50
U_MIN = 2.0            # [m/s] ticks with less wind are not fitted (fit_ticks)
X_MAX = 1.8            # ticks beyond this scaled tip-speed ratio are not fitted


@dataclass
class FitData:
    """Every window's ticks, concatenated: logged omega_r and I_L per tick, the wind at the plant
    step and at the ticks, and the multiple-shooting segments (tick offset, length, wind offset,
    window). Ticks outside every segment (tick_segment -1) are not fitted."""

    omega: np.ndarray
    current: np.ndarray
    wind: np.ndarray
    wind_ticks: np.ndarray
    seg_tick: np.ndarray
    seg_len: np.ndarray
    seg_wind: np.ndarray
    seg_window: np.ndarray
    omega_start: np.ndarray
    valid: np.ndarray
    tick_segment: np.ndarray
    window_ticks: list[tuple[int, int]]
    spc: int
    dt: float

    @property
    def n_segments(self) -> int:
        return int(self.seg_tick.size)


def fit_ticks(omega: np.ndarray, wind: np.ndarray, tsr_scale: float,
              base: PlantParams | None = None) -> np.ndarray:
    """Ticks fit for the fit: omega_r logged, wind >= U_MIN and the scaled tip-speed ratio
    x = omega_r r_r / (U tsr_scale) (logged speed, reconstructed wind) at most X_MAX.

    Beyond, C_q falls steeply to its root (x = 2.18) and below: the torque's sensitivity to the
    wind, d ln T / d ln U = 2 - x C_q'/C_q, is 3 at the optimum, 5.3 at x = 1.8 and 10 at x = 2,
    and in a lull of a gusty wind (omega high, U near 0) T_w is hundreds of N m negative; there
    the wind's reconstruction error, not the knobs, decides omega_r (measured: on Kaimal ti 0.3
    winds, leaving the lulls in biased inertia by up to +10 % and tsr_scale by -6 %)."""
    base = base or PlantParams()
    ok = np.isfinite(omega)
    x = np.where(ok, omega, 0.0) * base.r_r_m / (np.maximum(wind, base.u_floor_m_s) * tsr_scale)
    return ok & (wind >= U_MIN) & (x <= X_MAX)


def stretches(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def fit_data(runs: list[LoggedRun], windows: list[Window], segment_s: float = SEGMENT_S,
             plant: PlantParams | None = None, tsr_scale: float = 1.0) -> FitData:
    """Concatenate the windows' logged signals and winds and cut them into segments.

    The segments cover the stretches of :func:`fit_ticks` (with ``tsr_scale``) in each window:
    each stretch of at least MIN_SEGMENT_TICKS is cut into round(length / segment_s) equal
    segments (at least one), so a segment restarts after every tick left out."""
    plant = plant or PlantParams()
    spc, dt = plant.steps_per_control, plant.dt_plant_s
    seg_ticks = round(segment_s / DT_TICK_S)
    if not seg_ticks >= MIN_SEGMENT_TICKS:
        raise SpecError(f"segment must be >= {MIN_SEGMENT_TICKS * DT_TICK_S:g} s, "
                        f"got {segment_s!r}")
    if not windows:
        raise SpecError("no window to identify the plant from")
    omegas, currents, winds, wind_ticks = [], [], [], []
    seg_tick, seg_len, seg_wind, seg_window, window_ticks = [], [], [], [], []
    tick0 = wind0 = 0
    for j, w in enumerate(windows):
        if not 0 <= w.run < len(runs):
            raise SpecError(f"window {j} belongs to run {w.run}, but {len(runs)} run(s) given")
        omega, current = window_signals(runs[w.run], w)
        n = w.n_ticks
        u = np.ascontiguousarray(w.wind.sample((n - 1) * DT_TICK_S, dt), dtype=float)
        if u.size != (n - 1) * spc + 1:
            raise SpecError(f"window {j}: its wind has {u.size} plant steps, expected "
                            f"{(n - 1) * spc + 1}")
        u_ticks = np.asarray(w.wind.u_m_s, dtype=float)
        for a, b in stretches(fit_ticks(omega, u_ticks, tsr_scale, plant)):
            if b - a < MIN_SEGMENT_TICKS:
                continue
            edges = np.linspace(a, b, max(1, round((b - a) / seg_ticks)) + 1)
            for c, e in zip(edges[:-1].round().astype(int), edges[1:].round().astype(int)):
                seg_tick.append(tick0 + c)
                seg_len.append(e - c)
                seg_wind.append(wind0 + c * spc)
                seg_window.append(j)
        window_ticks.append((tick0, n))
        omegas.append(omega)
        currents.append(current)
        winds.append(u)
        wind_ticks.append(u_ticks)
        tick0 += n
        wind0 += u.size
    omega = np.concatenate(omegas)
    seg_tick_a = np.asarray(seg_tick, dtype=np.int64)
    seg_len_a = np.asarray(seg_len, dtype=np.int64)
    tick_segment = np.full(omega.size, -1, dtype=np.int64)
    for g, (a, n) in enumerate(zip(seg_tick_a, seg_len_a)):
        tick_segment[a:a + n] = g
    valid = tick_segment >= 0
    return FitData(np.where(np.isfinite(omega), omega, 0.0), np.concatenate(currents),
                   np.concatenate(winds), np.concatenate(wind_ticks), seg_tick_a, seg_len_a,
                   np.asarray(seg_wind, dtype=np.int64), np.asarray(seg_window, dtype=np.int64),
                   np.maximum(omega[seg_tick_a], 0.0), valid, tick_segment, window_ticks, spc, dt)


def knob_plant(values: np.ndarray, base: PlantParams | None = None) -> PlantParams:
    """``base`` (nominal by default) with the knobs KNOBS set to ``values`` (in KNOBS order)."""
    return twin_plant(dict(zip(KNOBS, (float(v) for v in values))), base)


def simulate(data: FitData, plant: PlantParams, jacobian: bool = False
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(omega_r per tick [rad/s], residual simulated - logged per tick (0 where not logged),
    Jacobian of the residual with respect to KNOBS (ticks x 4) or None) of ``plant`` on every
    segment.

    Each segment's start speed is the value that minimises its squared residual: the logged
    start plus one Gauss-Newton step along the start-speed sensitivity (exact for the small
    offsets of sensor noise: the rotor is linear in them). The Jacobian is projected the same
    way (variable projection, Kaufman's form), so it is that of the knobs alone.
    """
    n = data.omega.size
    out = np.full(n, np.nan)
    sens = np.zeros((n, D_SIZE))
    if not data.n_segments:
        return out, np.zeros(n), (np.zeros((n, len(KNOBS))) if jacobian else None)
    rotor_segments(plant.pack(), data.wind, data.spc, data.dt, data.current, data.seg_tick,
                   data.seg_len, data.seg_wind, data.omega_start, out, sens)
    valid = data.valid
    s = np.where(valid, sens[:, D_OMEGA0], 0.0)
    den = np.add.reduceat(s * s, data.seg_tick)
    den = np.where(den > 0, den, np.inf)

    seg = np.maximum(data.tick_segment, 0)

    def along_start(col: np.ndarray) -> np.ndarray:
        """Per tick, the segment's least-squares coefficient of col on the sensitivity s (ticks
        outside the segments: s = col = 0 there, so they add nothing to the sums)."""
        return (np.add.reduceat(s * col, data.seg_tick) / den)[seg]

    r = np.where(valid, out - data.omega, 0.0)
    shift = along_start(r)
    omega = out - shift * sens[:, D_OMEGA0]
    r = r - shift * s
    if not jacobian:
        return omega, r, None
    jac = np.empty((n, len(KNOBS)))
    scale = (plant.j_r_kg_m2, plant.b_fr_nms_rad, 1.0, 1.0)
    for j, (c, f) in enumerate(zip((D_J, D_B, D_CPAMP, D_TSR), scale)):
        col = np.where(valid, sens[:, c] * f, 0.0)
        jac[:, j] = col - along_start(col) * s
    return omega, r, jac
