"""IEC 61400-12-1's method of bins and AEP on per-tick wind [m/s] and power [W] (docs/power-curve.md).

:class:`BinSettings` holds the rules (averaging period, bin width, completeness, cut-out, AEP
hours); :func:`period_means` cuts each run's ticks into averages of ``average_s`` after the
first ``skip_s`` (a period counts only if MIN_COVERAGE of its ticks hold both readings);
:func:`bin_curve` bins the averages by mean wind (bins centred on multiples of the width) into
:class:`Bin` rows (mean U, mean P, its SD and standard error, count, C_p, complete);
:func:`aep` gives the measured and extrapolated AEP [Wh] for a Rayleigh wind of mean V_ave:
AEP = N_h sum_i (F(V_i) - F(V_i-1)) (P_i-1 + P_i) / 2, F(V) = 1 - exp(-pi/4 (V / V_ave)^2).
Bad settings raise SpecError (one line, naming the setting's field in backquotes)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dbc.errors import SpecError

HOURS_PER_YEAR = 8760.0
MIN_COVERAGE = 0.95        # share of an averaging period's ticks that must hold both readings
MEASURED_SHARE = 0.95      # AEP-measured below this share of AEP-extrapolated: "incomplete"


def _finite(value: object, field: str, unit: str, low: float = 0.0, strict: bool = True) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise SpecError(f"`{field}` must be a number ({unit}), got {value!r}") from None
    if not math.isfinite(x) or (x <= low if strict else x < low):
        raise SpecError(f"`{field}` must be a finite number {'>' if strict else '>='} {low:g} "
                        f"{unit}, got {value!r}")
    return x


@dataclass(frozen=True)
class BinSettings:
    """The method's rules: averaging period [s], skipped start of each run [s], bin width
    [m/s], the averages a complete bin needs, the upper speed the database must reach
    complete [m/s], the cut-out the extrapolated AEP holds the last power to [m/s]."""

    average_s: float = 60.0
    skip_s: float = 60.0
    bin_width_m_s: float = 0.5
    min_count: int = 10
    upper_m_s: float = 14.0
    cut_out_m_s: float = 25.0

    def __post_init__(self) -> None:
        _finite(self.average_s, "average_s", "s")
        _finite(self.skip_s, "skip_s", "s", strict=False)
        _finite(self.bin_width_m_s, "bin_width_m_s", "m/s")
        _finite(self.upper_m_s, "upper_m_s", "m/s")
        _finite(self.cut_out_m_s, "cut_out_m_s", "m/s")
        if isinstance(self.min_count, bool) or not isinstance(self.min_count, int) \
                or self.min_count < 1:
            raise SpecError(f"`min_count` must be an integer >= 1, got {self.min_count!r}")


def period_means(u: np.ndarray, p: np.ndarray, dt_s: float, settings: BinSettings
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(mean wind [m/s], mean power [W]) of each whole averaging period of one run's ticks
    (every dt_s [s]; NaN where a reading is missing), the first ``skip_s`` left out."""
    u, p = np.asarray(u, dtype=float), np.asarray(p, dtype=float)
    n = max(1, round(settings.average_s / dt_s))
    start = round(settings.skip_s / dt_s)
    k = max(0, (u.size - start) // n)
    if k == 0:
        return np.zeros(0), np.zeros(0)
    uu = u[start:start + k * n].reshape(k, n)
    pp = p[start:start + k * n].reshape(k, n)
    ok = np.isfinite(uu) & np.isfinite(pp)
    count = ok.sum(axis=1)
    keep = count >= MIN_COVERAGE * n
    safe = np.maximum(count, 1)
    mu = np.where(ok, uu, 0.0).sum(axis=1) / safe
    mp = np.where(ok, pp, 0.0).sum(axis=1) / safe
    return mu[keep], mp[keep]


@dataclass
class Bin:
    """One wind-speed bin: [lo, hi) [m/s], its averages' count, mean wind [m/s], mean power,
    its sample SD and standard error [W] (None for fewer than 2), C_p (None at U = 0)."""

    centre_m_s: float
    lo_m_s: float
    hi_m_s: float
    count: int
    mean_u_m_s: float
    mean_p_w: float
    sd_p_w: float | None
    se_p_w: float | None
    cp: float | None
    complete: bool


def bin_curve(u_avg: np.ndarray, p_avg: np.ndarray, settings: BinSettings, rho_kg_m3: float,
              area_m2: float) -> list[Bin]:
    """The non-empty bins of the averages, in order of wind speed; C_p = P / (0.5 rho A U^3)."""
    u_avg, p_avg = np.asarray(u_avg, dtype=float), np.asarray(p_avg, dtype=float)
    w = settings.bin_width_m_s
    index = np.floor(u_avg / w + 0.5).astype(np.int64)
    bins = []
    for i in np.unique(index).tolist():
        sel = index == i
        n = int(sel.sum())
        mu, mp = float(u_avg[sel].mean()), float(p_avg[sel].mean())
        sd = float(np.std(p_avg[sel], ddof=1)) if n > 1 else None
        cp = mp / (0.5 * rho_kg_m3 * area_m2 * mu**3) if mu > 0 else None
        bins.append(Bin(i * w, (i - 0.5) * w, (i + 0.5) * w, n, mu, mp, sd,
                        sd / math.sqrt(n) if sd is not None else None, cp,
                        n >= settings.min_count))
    return bins


def curve_bins(bins: list[Bin]) -> list[Bin]:
    """The measured power curve: every bin holding data up to the last complete one."""
    last = max((k for k, b in enumerate(bins) if b.complete), default=-1)
    return bins[:last + 1]


def database_complete(bins: list[Bin], settings: BinSettings) -> tuple[bool, str]:
    """Whether every bin from the lowest complete one up to the bin of ``upper_m_s`` is
    complete, and why not."""
    first = next((b for b in bins if b.complete), None)
    if first is None:
        return False, f"no bin holds {settings.min_count} averages"
    w = settings.bin_width_m_s
    top = math.floor(settings.upper_m_s / w + 0.5)
    have = {round(b.centre_m_s / w): b for b in bins}
    for i in range(round(first.centre_m_s / w), top + 1):
        b = have.get(i)
        if b is None or not b.complete:
            n = 0 if b is None else b.count
            return False, (f"bin {i * w:g} m/s holds {n} of {settings.min_count} averages "
                           f"(complete from {first.centre_m_s:g} to {settings.upper_m_s:g} m/s "
                           "needed)")
    return True, ""


def rayleigh_cdf(v: np.ndarray | float, v_ave: float) -> np.ndarray:
    """F(V) = 1 - exp(-pi/4 (V / V_ave)^2), the Rayleigh distribution of mean V_ave [m/s]."""
    return 1.0 - np.exp(-np.pi / 4.0 * (np.asarray(v, dtype=float) / v_ave) ** 2)


def aep(u_m_s: np.ndarray, p_w: np.ndarray, v_ave_m_s: float, settings: BinSettings,
        hours: float = HOURS_PER_YEAR) -> dict:
    """AEP [Wh] of a power curve (bin mean winds u_m_s ascending, mean powers p_w) for a
    Rayleigh wind of mean v_ave_m_s: ``measured`` (zero above the last bin), ``extrapolated``
    (the last bin's power held to ``cut_out_m_s``) and ``measured_incomplete`` (measured <
    MEASURED_SHARE of extrapolated). The first bin's trapezoid starts at V_1 - width, P = 0."""
    _finite(v_ave_m_s, "vave", "m/s")
    u, p = np.asarray(u_m_s, dtype=float), np.asarray(p_w, dtype=float)
    if u.size == 0:
        return {"v_ave_m_s": v_ave_m_s, "measured_Wh": 0.0, "extrapolated_Wh": 0.0,
                "measured_incomplete": True}
    v = np.concatenate(([u[0] - settings.bin_width_m_s], u))
    pw = np.concatenate(([0.0], p))
    f = rayleigh_cdf(v, v_ave_m_s)
    measured = hours * float(np.sum(np.diff(f) * 0.5 * (pw[1:] + pw[:-1])))
    tail = max(0.0, float(rayleigh_cdf(settings.cut_out_m_s, v_ave_m_s) - f[-1]))
    extrapolated = measured + hours * tail * float(p[-1])
    return {"v_ave_m_s": v_ave_m_s, "measured_Wh": measured, "extrapolated_Wh": extrapolated,
            "measured_incomplete": bool(measured < MEASURED_SHARE * extrapolated)}
