"""Training windows from recorder logs (bench/recorder/recorder.py): ticks, plant modes, the wind seen.

:func:`group_logs` finds each run's rotated files, :func:`read_run` reads a run into per-tick
arrays (:class:`LoggedRun`), :func:`cut_windows` cuts it into windows of ``window_s`` [s] of
SIMULATED time (:class:`Window`: a training scenario for :class:`learner.sim.reward.RolloutTarget`,
the denoised wind [m/s] as a 1 ms FileWind and the logged start omega_r [rad/s] and I_L [A]),
counting the skipped ones by reason; :func:`denoise_wind` removes the anemometer noise. A log
without decoded PlantMeasA or PlantStatus frames, or a file that is no MCAP log, raises
SpecError. The time axis, windows, wind and start state: docs/learning.md "Decisions", "Log
windows"."""

from __future__ import annotations

import json
import math
import os
from array import array
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbc.database import MODE_PROTECTION, MODE_SAFE_LAW, PLANT_MODES
from dbc.errors import SpecError
from dbc.mcap_format import MAGIC, rotated_files, topic_for
from dbc.mcap_reader import LOG_DAMAGE, FileStatus, damaged_log, iter_messages, read_metadata
from dbc.ticks import at_or_after, at_or_before
from learner.logs.mcap_columns import read_columns
from plant_emulator.kernels import F_OVERSPEED, F_OVERVOLTAGE
from plant_emulator.params import PlantParams
from plant_emulator.winds.wind import FileWind

DT_TICK_S = PlantParams().dt_control_s  # one control tick of simulated time [s]
WELCH_SEGMENT = 512              # samples per Welch segment (5.12 s at 10 ms)
SMOOTHING = ("spectral", "wiener", "none")
LATCHING_FAULTS = F_OVERSPEED | F_OVERVOLTAGE  # latched (F_CMD_TIMEOUT is not)


def denoise_wind(u_meas: np.ndarray, dt_s: float, noise_sd: float, quantum: float,
                 method: str = "spectral") -> np.ndarray:
    """The wind behind contiguous anemometer readings u_meas [m/s] every dt_s [s].

    With P(f) the Welch PSD of the readings (Hann segments of up to 4096 samples, mean removed)
    and N0 = 2 (noise_sd^2 + quantum^2 / 12) dt_s the one-sided PSD of the white sensor noise
    [m^2/s^2/Hz], a zero-phase gain H(f) is applied by FFT to the even extension of the readings
    (no wrap-around jump at the ends):

    - ``spectral``: H = sqrt(max(0, 1 - N0/P)); the output's spectrum is P - N0, the wind's own:
      the noise is removed and the gusts keep their power (what a rollout must be exposed to);
    - ``wiener``: H = max(0, 1 - N0/P), the minimum-RMS-error linear smoother (it also shrinks
      gusts that are weak against the noise);
    - ``none``: the readings as they are (the rollout then adds its noise a second time).

    The mean (f = 0) is kept. Returns an array like u_meas, clipped at 0.
    """
    return apply_gain(u_meas, wind_gain(u_meas, dt_s, noise_sd, quantum, method), dt_s)


def wind_gain(u_meas: np.ndarray, dt_s: float, noise_sd: float, quantum: float,
              method: str = "spectral") -> tuple[np.ndarray, np.ndarray] | None:
    """(frequencies [Hz], zero-phase gain H(f)) that :func:`denoise_wind` applies to the
    readings u_meas [m/s] every dt_s [s]; None where it applies none (``none``, no noise, or
    fewer than 16 readings)."""
    from scipy.signal import welch

    if method not in SMOOTHING:
        raise SpecError(f"smoothing must be one of {', '.join(SMOOTHING)}, got {method!r}")
    u = np.asarray(u_meas, dtype=float)
    if method == "none" or noise_sd <= 0.0 or u.size < 16:
        return None
    freq, psd = welch(u, fs=1.0 / dt_s, nperseg=min(u.size, WELCH_SEGMENT), detrend="constant")
    n0 = 2.0 * (noise_sd**2 + quantum**2 / 12.0) * dt_s
    gain = np.clip(1.0 - n0 / np.maximum(psd, 1e-300), 0.0, 1.0)
    if method == "spectral":
        gain = np.sqrt(gain)
    gain[0] = 1.0
    return freq, gain


def apply_gain(u: np.ndarray, gain: tuple[np.ndarray, np.ndarray] | None, dt_s: float
               ) -> np.ndarray:
    """``u`` [m/s] every dt_s [s] filtered with ``gain`` (from :func:`wind_gain`; None: no
    filter) by FFT of its even extension, mean kept, clipped at 0."""
    u = np.asarray(u, dtype=float)
    if gain is None:
        return np.maximum(u, 0.0)
    freq, g = gain
    mean = float(u.mean())
    ext = np.concatenate((u, u[::-1])) - mean
    spectrum = np.fft.rfft(ext) * np.interp(np.fft.rfftfreq(ext.size, dt_s), freq, g)
    return np.maximum(np.fft.irfft(spectrum, ext.size)[: u.size] + mean, 0.0)


# ---- reading logs ---------------------------------------------------------------------------


def _check_mcap(path: Path) -> None:
    try:
        os.stat(path)
    except OSError as exc:  # missing, or a name the system refuses (a component over 255 bytes)
        raise SpecError(f"log {path}: {(exc.strerror or str(exc)).lower()}") from None
    if path.is_dir():
        raise SpecError(f"log {path}: is a directory, expected an MCAP file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as exc:
        raise SpecError(f"log {path}: cannot read it ({exc.strerror})") from None
    if head != MAGIC:
        raise SpecError(f"log {path}: not an MCAP file")


def _recorder_meta(path: Path) -> dict[str, str]:
    return read_metadata(path).get("recorder", {})


def group_logs(paths: list[str | Path]) -> list[list[Path]]:
    """The runs the given logs belong to, in order of first mention: each a list of files in part
    order (the given file plus the rotated parts next to it that name it as their first file).
    SpecError for a missing, unreadable or non-MCAP file."""

    groups: dict[tuple[Path, str], dict[int, Path]] = {}
    for given in paths:
        path = Path(given)
        _check_mcap(path)
        meta = _recorder_meta(path)
        first = meta.get("first_file", path.name)
        key = (path.resolve().parent, first)
        parts = groups.setdefault(key, {})
        parts[int(meta.get("part", 0) or 0)] = path
        for sibling in rotated_files(path.parent / first):
            if sibling.resolve() == path.resolve():
                continue
            _check_mcap(sibling)
            smeta = _recorder_meta(sibling)
            if smeta.get("first_file") == first:
                parts.setdefault(int(smeta.get("part", 0) or 0), sibling)
    return [[parts[k] for k in sorted(parts)] for parts in groups.values()]


@dataclass
class LoggedRun:
    """One run's per-tick signals, ticks first_tick .. first_tick + n - 1 (NaN / -1 where absent).

    u_w_m_s, omega_rad_s, i_l_a (and v_l_v, None where not read): the measurements; mode:
    PlantMode number; faults: Faults bits.
    """

    files: list[Path]
    metadata: dict[str, str]
    complete: bool
    first_tick: int
    u_w_m_s: np.ndarray
    omega_rad_s: np.ndarray
    i_l_a: np.ndarray
    mode: np.ndarray
    faults: np.ndarray
    param_versions: list[int] = field(default_factory=list)
    policy_ids: list[int] = field(default_factory=list)
    duplicate_ticks: int = 0
    v_l_v: np.ndarray | None = None

    @property
    def name(self) -> str:
        return str(self.files[0])

    @property
    def n_ticks(self) -> int:
        return int(self.u_w_m_s.size)

    @property
    def noise_sd_m_s(self) -> float:
        """The anemometer noise of the logged run [m/s] (docs/plant-model.md; 0 if logged noise off)."""

        return 0.0 if self.metadata.get("noise") == "off" else PlantParams().noise.u_w_m_s


def _full_ticks(meas_ns: np.ndarray, tick16: np.ndarray, status_ns: np.ndarray,
                status_tick: np.ndarray) -> np.ndarray:
    """Full ticks of measurement frames from their 16-bit ticks and the PlantStatus stream."""
    idx = np.searchsorted(status_ns, meas_ns, side="left")
    after = idx < status_ns.size
    ref = status_tick[np.minimum(idx, status_ns.size - 1)]
    # the latest tick <= ref with these bits; with no status after it, the next such tick
    return np.where(after, at_or_before(ref, tick16), at_or_after(ref, tick16))


def _first_per_tick(ticks: np.ndarray, first: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(indices into the frames, their tick offsets) of the first frame of each tick in range."""
    offset = ticks - first
    ok = np.flatnonzero((offset >= 0) & (offset < n))
    _, keep = np.unique(offset[ok], return_index=True)
    return ok[keep], offset[ok[keep]]


def read_run(files: list[Path]) -> LoggedRun:
    """Read one run's files (see :func:`group_logs`) into per-tick arrays; SpecError if the log
    has no decoded PlantMeasA or PlantStatus frames. A complete file is read in bulk through its
    indexes (learner.logs.mcap_columns: ~30x faster than message by message), a file cut short
    message by message (dbc.mcap_reader); the values go into typed arrays (about 100 bytes per
    tick, so hour-long logs fit); the first frame of a repeated tick wins."""

    fields = {"PlantMeasA": ("MeasA_Tick16", "U_w", "Omega_r"), "PlantMeasB": ("MeasB_Tick16", "I_L", "V_L"),
              "PlantStatus": ("Tick", "PlantMode", "Faults"),
              "CtrlStatus": ("ParamVersion", "PolicyId")}
    names = {topic_for(m): m for m in fields}
    cols = {m: [array("q")] + [array("d") for _ in keys] for m, keys in fields.items()}
    modes = PLANT_MODES

    def add(name: str, t_ns: list[int], docs: list[dict]) -> None:
        col = cols[name]
        col[0].extend(t_ns)
        for c, key in zip(col[1:], fields[name]):
            c.extend([modes[v] if isinstance(v, str) else v for v in (d[key] for d in docs)])

    complete = []
    path = files[0]
    try:
        for path in files:
            columns = read_columns(path, list(names))
            if columns is not None:  # a complete file, read through its indexes in bulk
                complete.append(True)
                for topic, (t_ns, docs) in columns.items():
                    add(names[topic], t_ns.tolist(), docs)
                continue
            statuses: list[FileStatus] = []
            for t_ns, topic, data in iter_messages([path], list(names), statuses=statuses):
                add(names[topic], [t_ns], [json.loads(data)])
            complete.append(statuses[0].complete)
    except OSError as exc:
        raise SpecError(f"log {path}: cannot read it ({exc.strerror})") from None
    except SpecError:
        raise
    except LOG_DAMAGE as exc:  # a complete file damaged in the middle: one line naming it
        raise damaged_log(path, exc) from None
    arrays = {}
    for name, col in cols.items():
        ns = np.frombuffer(col[0], dtype=np.int64)
        order = np.argsort(ns, kind="stable")
        arrays[name] = [ns[order]] + [np.frombuffer(c, dtype=float)[order] for c in col[1:]]
    for name in ("PlantMeasA", "PlantStatus"):
        if not arrays[name][0].size:
            raise SpecError(f"log {files[0]}: no decoded {name} frames (not a bench log?)")
    st_ns, st_tick, st_mode, st_faults = arrays["PlantStatus"]
    st_tick = st_tick.astype(np.int64)
    a_ns, a_t16, a_u, a_w = arrays["PlantMeasA"]
    b_ns, b_t16, b_i, b_v = arrays["PlantMeasB"]
    a_tick = _full_ticks(a_ns, a_t16.astype(np.int64), st_ns, st_tick)
    b_tick = _full_ticks(b_ns, b_t16.astype(np.int64), st_ns, st_tick)
    first = int(a_tick.min())
    n = int(a_tick.max()) - first + 1
    u, omega, i_l, v_l = (np.full(n, np.nan) for _ in range(4))
    mode, faults = np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64)
    idx, k = _first_per_tick(a_tick, first, n)
    u[k], omega[k] = a_u[idx], a_w[idx]
    dup = a_tick.size - idx.size
    idx, k = _first_per_tick(b_tick, first, n)
    i_l[k], v_l[k] = b_i[idx], b_v[idx]
    idx, k = _first_per_tick(st_tick, first, n)
    mode[k], faults[k] = st_mode[idx].astype(np.int64), st_faults[idx].astype(np.int64)
    ctrl = arrays["CtrlStatus"]
    return LoggedRun(
        files=list(files), metadata=read_metadata(files[0]).get("bench", {}),
        complete=all(complete), first_tick=first, u_w_m_s=u,
        omega_rad_s=omega, i_l_a=i_l, mode=mode, faults=faults,
        param_versions=sorted({int(v) for v in ctrl[1]}),
        policy_ids=sorted({int(v) for v in ctrl[2]}), duplicate_ticks=int(dup), v_l_v=v_l)


# ---- windows --------------------------------------------------------------------------------


@dataclass
class Window:
    """One training scenario cut from a run: ticks start_tick .. start_tick + n_ticks - 1."""

    run: int
    start_tick: int
    n_ticks: int
    wind: FileWind
    omega0_rad_s: float
    i_l0_a: float

    @property
    def start_s(self) -> float:
        """Simulated time of the window's first tick in its run [s]."""
        return self.start_tick * DT_TICK_S

    @property
    def duration_s(self) -> float:
        """Window length [s] of simulated time."""
        return self.n_ticks * DT_TICK_S

    def as_json(self) -> dict:
        """The window's entry in report.json (times in s, speeds in m/s and rad/s, current A)."""
        return {"run": self.run, "start_s": round(self.start_s, 2),
                "duration_s": round(self.duration_s, 2), "wind": self.wind.spec,
                "mean_u_w_m_s": float(np.mean(self.wind.u_m_s)),
                "omega0_rad_s": self.omega0_rad_s, "i_l0_a": self.i_l0_a}


@dataclass
class RunWindows:
    """What :func:`cut_windows` made of one run: the windows, the skipped ones with reasons, the
    reconstructed wind per tick (NaN where not reconstructed) and the unused tail [s]."""

    windows: list[Window]
    skipped: list[dict]
    wind_m_s: np.ndarray
    tail_s: float

    def residual_sd_m_s(self, run: LoggedRun) -> float | None:
        """SD of (reading - reconstruction): about the sensor noise when denoising works."""
        ok = np.isfinite(self.wind_m_s) & np.isfinite(run.u_w_m_s)
        return float(np.std(run.u_w_m_s[ok] - self.wind_m_s[ok])) if ok.any() else None


def _stretches(present: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges where ``present`` is True."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], present.astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def cut_windows(run: LoggedRun, run_index: int, window_s: float,
                smoothing: str = "spectral") -> RunWindows:
    """Cut a run into windows of window_s [s] of simulated time (docs/learning.md "Log windows")."""

    n_win = round(window_s / DT_TICK_S)
    quantum = PlantParams().quant.u_w_m_s
    wind = np.full(run.n_ticks, np.nan)
    for a, b in _stretches(np.isfinite(run.u_w_m_s)):
        if b - a >= n_win:
            wind[a:b] = denoise_wind(run.u_w_m_s[a:b], DT_TICK_S, run.noise_sd_m_s, quantum,
                                     smoothing)
    latched = run.faults & LATCHING_FAULTS
    seen = np.bitwise_or.accumulate(np.where(run.faults >= 0, latched, 0))
    prev = np.concatenate(([0], seen[:-1]))
    new_latch = (run.faults >= 0) & ((latched & ~prev) != 0)
    windows, skipped = [], []
    n_full = run.n_ticks // n_win
    for j in range(n_full):
        a, b = j * n_win, (j + 1) * n_win
        reasons = Counter()
        missing = int(np.sum(~np.isfinite(run.u_w_m_s[a:b]) | (run.mode[a:b] < 0)))
        if missing:
            reasons["missing_ticks"] = missing
        for name, code in (("safe_law_ticks", MODE_SAFE_LAW), ("protection_ticks", MODE_PROTECTION)):
            count = int(np.sum(run.mode[a:b] == code))
            if count:
                reasons[name] = count
        if new_latch[a:b].any():
            reasons["fault_latched"] = int(np.sum(new_latch[a:b]))
        start_tick = run.first_tick + a
        if reasons:
            skipped.append({"run": run_index, "start_s": round(start_tick * DT_TICK_S, 2),
                            "reasons": dict(reasons)})
            continue
        u = wind[a:b].copy()
        t = np.arange(n_win) * DT_TICK_S
        u.setflags(write=False)
        t.setflags(write=False)
        start_s = start_tick * DT_TICK_S
        spec = f"log:{run.files[0].name}@{start_s:g}+{window_s:g}s"
        i0 = run.i_l_a[a]
        windows.append(Window(run_index, start_tick, n_win, FileWind(spec, run.files[0], t, u),
                              max(float(run.omega_rad_s[a]), 0.0),
                              max(float(i0), 0.0) if math.isfinite(i0) else 0.0))
    return RunWindows(windows, skipped, wind, (run.n_ticks - n_full * n_win) * DT_TICK_S)
