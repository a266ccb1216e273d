"""`bench powercurve`'s job: runs -> averages -> bins -> AEP, and the four files it writes.

:func:`measure` bins the runs of learner.powercurve.sources with learner.powercurve.bins and
returns the result as a strict-JSON dict (units in the keys; None where a figure does not
exist, with the reason beside it): the rules, per bin the statistics and the model's steady
kw2 and optimum power at the bin's mean wind (learner.powercurve.steady), the database's
completeness, the AEP [kWh] per IEC 61400-2 class (CLASSES' V_ave) and per extra V_ave, and
two ceilings: the steady optimum at the bins' winds, and (``ceiling``) the optimum's quasi-steady
power: its steady power at every tick's wind, averaged and binned like the measurement. :func:`write` writes DIR/powercurve.csv,
powercurve.json, powercurve.md and powercurve.png. SpecError if no averaging period is whole."""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from dbc.errors import SpecError
from learner.powercurve.bins import (
    HOURS_PER_YEAR, MIN_COVERAGE, Bin, BinSettings, aep, bin_curve, curve_bins, database_complete,
    period_means,
)
from learner.powercurve.figure import plot_curve
from learner.powercurve.sources import Run
from learner.powercurve.steady import ideal_power, kw2_steady, optimum_steady
from plant_emulator.params import PlantParams, rated_wind_m_s
from plant_emulator.winds.iec_wind import CLASSES

FILES = ("powercurve.csv", "powercurve.json", "powercurve.md", "powercurve.png")
CSV_COLUMNS = ("bin_m_s", "lo_m_s", "hi_m_s", "count", "mean_u_m_s", "mean_p_w", "sd_p_w",
               "se_p_w", "cp", "complete", "in_curve", "kw2_steady_w", "optimum_steady_w",
               "kw2_quasi_steady_w", "optimum_quasi_steady_w")


QS_STEP_M_S = 0.1  # wind step of the steady tables the quasi-steady powers interpolate [m/s]


def quasi_steady_tables(runs: list[Run], plant: PlantParams) -> tuple[np.ndarray, ...]:
    """(winds [m/s], kw2's steady power, the steady optimum [W]) up to the runs' strongest wind."""
    top = max((float(np.nanmax(r.wind_m_s)) for r in runs if np.isfinite(r.wind_m_s).any()),
              default=1.0)
    u = np.arange(0.0, top + 2 * QS_STEP_M_S, QS_STEP_M_S)
    return u, kw2_steady(u, plant)[1], optimum_steady(u, plant)[1]


def averages(runs: list[Run], settings: BinSettings, tables: tuple[np.ndarray, ...] = ()
             ) -> tuple[np.ndarray, ...]:
    """Every run's whole averaging periods, concatenated: (mean wind [m/s], mean power [W]),
    then per table curve of ``tables`` (winds, curves...) that curve's power at every tick's
    wind (the true wind where known, else the anemometer's) averaged over the same periods."""
    parts = []
    for r in runs:
        u, p = period_means(r.u_m_s, r.p_w, r.dt_s, settings)
        extra = [period_means(r.u_m_s, np.where(np.isfinite(r.p_w),
                                                np.interp(r.wind_m_s, tables[0], curve), np.nan),
                              r.dt_s, settings)[1] for curve in tables[1:]]
        parts.append([u, p, *extra])
    cols = [np.concatenate([part[k] for part in parts]) for k in range(len(tables[1:]) + 2)] \
        if parts else [np.zeros(0)] * (len(tables[1:]) + 2)
    u = cols[0]
    if u.size == 0:
        raise SpecError(f"no whole averaging period of {settings.average_s:g} s after the first "
                        f"{settings.skip_s:g} s of any run (runs too short, or readings missing "
                        f"on more than {100 * (1 - MIN_COVERAGE):g} % of the ticks)")
    return tuple(cols)


def _row(b: Bin, in_curve: bool, kw2_w: float, opt_w: float, kw2_qs: Bin, opt_qs: Bin) -> dict:
    row = asdict(b)
    row.update(in_curve=in_curve, kw2_steady_w=kw2_w, optimum_steady_w=opt_w,
               kw2_quasi_steady_w=kw2_qs.mean_p_w, optimum_quasi_steady_w=opt_qs.mean_p_w)
    if b.sd_p_w is None:
        row["sd_reason"] = "fewer than 2 averages"
    if b.cp is None:
        row["cp_reason"] = "mean wind 0 m/s"
    return row


def _aep_table(u: np.ndarray, p: np.ndarray, steady: np.ndarray, quasi: np.ndarray,
               v_aves: dict[str, float], settings: BinSettings) -> dict:
    out = {}
    for name, v in v_aves.items():
        a, c, q = (aep(u, x, v, settings) for x in (p, steady, quasi))
        out[name] = {"v_ave_m_s": v, "measured_kWh": a["measured_Wh"] / 1e3,
                     "extrapolated_kWh": a["extrapolated_Wh"] / 1e3,
                     "measured_incomplete": a["measured_incomplete"],
                     "ceiling_measured_kWh": q["measured_Wh"] / 1e3,
                     "ceiling_extrapolated_kWh": q["extrapolated_Wh"] / 1e3,
                     "steady_optimum_measured_kWh": c["measured_Wh"] / 1e3,
                     "steady_optimum_extrapolated_kWh": c["extrapolated_Wh"] / 1e3}
    return out


def measure(runs: list[Run], settings: BinSettings, source: dict, v_aves: tuple[float, ...] = (),
            plant: PlantParams | None = None) -> dict:
    """The power curve and AEP of ``runs`` (module docstring); ``source`` goes into the result."""
    plant = plant or PlantParams()
    area = 2.0 * plant.r_r_m * plant.l_b_m  # a VAWT's swept area: diameter x blade length
    u_avg, p_avg, kq_avg, oq_avg = averages(runs, settings, quasi_steady_tables(runs, plant))
    bins = bin_curve(u_avg, p_avg, settings, plant.rho_kg_m3, area)
    kw2_qs = bin_curve(u_avg, kq_avg, settings, plant.rho_kg_m3, area)
    opt_qs = bin_curve(u_avg, oq_avg, settings, plant.rho_kg_m3, area)
    curve = curve_bins(bins)
    winds = np.array([b.mean_u_m_s for b in bins])
    _, kw2_w = kw2_steady(winds, plant)
    _, opt_w = optimum_steady(winds, plant)
    complete, why = database_complete(bins, settings)
    cu = np.array([b.mean_u_m_s for b in curve])
    cp_ = np.array([b.mean_p_w for b in curve])
    classes = {f"class {k}": v_ave for k, (_, v_ave) in CLASSES.items()}
    classes.update({f"V_ave {v:g}": float(v) for v in v_aves})
    return {
        "source": source,
        "rules": {"average_s": settings.average_s, "skip_s": settings.skip_s,
                  "bin_width_m_s": settings.bin_width_m_s, "min_count": settings.min_count,
                  "min_coverage": MIN_COVERAGE, "upper_m_s": settings.upper_m_s,
                  "cut_out_m_s": settings.cut_out_m_s, "hours_per_year": HOURS_PER_YEAR,
                  "rho_kg_m3": plant.rho_kg_m3, "swept_area_m2": area,
                  "rated_wind_m_s": rated_wind_m_s(plant)},
        "averages": int(u_avg.size),
        "database_complete": complete,
        "database_reason": why or None,
        "bins": [_row(b, i < len(curve), float(k), float(o), kq, oq)
                 for i, (b, k, o, kq, oq) in enumerate(zip(bins, kw2_w, opt_w, kw2_qs, opt_qs))],
        "aep": _aep_table(cu, cp_, opt_w[:len(curve)],
                          np.array([b.mean_p_w for b in opt_qs[:len(curve)]]), classes, settings),
    }


def _csv(result: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    keys = ("centre_m_s",) + CSV_COLUMNS[1:]
    for row in result["bins"]:
        w.writerow(["" if row[k] is None else repr(row[k]) if isinstance(row[k], float)
                    else row[k] for k in keys])
    return buf.getvalue()


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def markdown(result: dict) -> str:
    """powercurve.md: the rules, the bins and the AEP table."""
    r, src = result["rules"], result["source"]
    lines = [f"# Power curve: {src.get('what', '')}", "",
             f"Method of bins (IEC 61400-12-1): {r['average_s']:g} s averages (the first "
             f"{r['skip_s']:g} s of each run left out), {r['bin_width_m_s']:g} m/s bins, a bin "
             f"complete with at least {r['min_count']} averages; {result['averages']} averages. "
             f"Database complete up to {r['upper_m_s']:g} m/s: "
             f"{'yes' if result['database_complete'] else 'no (' + result['database_reason'] + ')'}."
             f" C_p with rho {r['rho_kg_m3']:g} kg/m^3, A {r['swept_area_m2']:g} m^2.", "",
             "| bin [m/s] | n | U [m/s] | P [W] | sd [W] | se [W] | C_p | complete | "
             "kw2 steady [W] | optimum [W] | kw2 quasi-steady [W] | optimum quasi-steady [W] |",
             "|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|"]
    for b in result["bins"]:
        flag = "yes" if b["complete"] else "no" + ("" if b["in_curve"] else " (beyond curve)")
        lines.append(f"| {b['centre_m_s']:g} | {b['count']} | {b['mean_u_m_s']:.3f} | "
                     f"{b['mean_p_w']:.2f} | {_fmt(b['sd_p_w'], '.2f')} | "
                     f"{_fmt(b['se_p_w'], '.2f')} | {_fmt(b['cp'], '.4f')} | {flag} | "
                     f"{b['kw2_steady_w']:.2f} | {b['optimum_steady_w']:.2f} | "
                     f"{b['kw2_quasi_steady_w']:.2f} | {b['optimum_quasi_steady_w']:.2f} |")
    lines += ["", f"AEP for a Rayleigh wind, {r['hours_per_year']:g} h a year [kWh]: measured "
              f"(zero above the last complete bin), extrapolated (its power held to "
              f"{r['cut_out_m_s']:g} m/s); the ceiling is the model's steady optimum through the "
              "same winds and averages (quasi-steady), the steady optimum the curve at the bins' "
              "winds.", "",
              "| wind | V_ave [m/s] | measured | extrapolated | ceiling measured | "
              "ceiling extrapolated | steady optimum measured | measured / ceiling |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, a in result["aep"].items():
        ratio = (a["measured_kWh"] / a["ceiling_measured_kWh"]
                 if a["ceiling_measured_kWh"] > 0 else None)
        mark = " (incomplete)" if a["measured_incomplete"] else ""
        lines.append(f"| {name} | {a['v_ave_m_s']:g} | {a['measured_kWh']:.1f}{mark} | "
                     f"{a['extrapolated_kWh']:.1f} | {a['ceiling_measured_kWh']:.1f} | "
                     f"{a['ceiling_extrapolated_kWh']:.1f} | "
                     f"{a['steady_optimum_measured_kWh']:.1f} | {_fmt(ratio, '.4f')} |")
    return "\n".join(lines) + "\n"


def _strict(value):
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"non-finite figure {value!r} in the result")
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_strict(v) for v in value]
    return value


def write(out: Path, result: dict, plant: PlantParams | None = None) -> None:
    """The four files of FILES into ``out`` (created)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "powercurve.csv").write_text(_csv(result))
    (out / "powercurve.json").write_text(json.dumps(_strict(result), indent=1,
                                                    allow_nan=False) + "\n")
    (out / "powercurve.md").write_text(markdown(result))
    top = max(16.0, max(b["mean_u_m_s"] for b in result["bins"]) + 1.0)
    u = np.linspace(0.0, top, 161)
    plot_curve(out / "powercurve.png", result, u, kw2_steady(u, plant)[1],
               optimum_steady(u, plant)[1], ideal_power(u, plant))
