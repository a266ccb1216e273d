"""`bench sweep`: the cross product of controllers x winds x seeds x plant knobs as jobs, one table.

:func:`load_grid` reads the TOML grid (docs/fleet.md "bench sweep") into a :class:`Grid`;
:func:`sweep` runs one job per scenario (wind, seed, plant) on an engine (learner/engine/engine.py),
each rollout as `bench simulate` (durations in simulated s), and appends each job's rows to
DIR/table.csv (every metric of `bench simulate --json` in its units, plus ``task_s`` [s] and
``worker``), fsynced, so a rerun runs only the rows it lacks; at the end the table is rewritten
in grid order. Floats are Python's repr. A bad grid, a table or DIR/grid.json of another grid
raise SpecError, one line. The decisions: docs/fleet.md "bench sweep" and "Decisions"."""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import socket
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from controller.specs import parse_controller
from dbc.errors import SpecError
from learner.engine.engine import Engine
from learner.sim.simulator import Scenario
from plant_emulator.params import (
    KNOB_RANGES,
    PlantParams,
    check_duration,
    check_memory,
    check_seed,
)
from plant_emulator.winds.wind import parse_wind

GRID_KEYS = {"controllers": "a list of controller specs", "winds": "a list of wind specs",
             "seeds": "a list of sensor-noise seeds", "duration_s": "simulated seconds",
             "noise": "true or false", "plant": "a table of knob = [values]"}
KEY_COLUMNS = ("controller_spec", "wind", "seed", "plant")
METRICS = ("duration_s", "energy_star_J", "energy_aero_J", "energy_elec_J", "efficiency_aero",
           "efficiency_elec", "energy_error_J", "ke_end_J", "energy_friction_J",
           "energy_copper_J", "max_current_A", "max_voltage_V", "max_omega_rad_s", "faults",
           "power_deficit_sq_W2s", "controller")
COLUMNS = ("row", *KEY_COLUMNS, "noise", *METRICS, "task_s", "worker")
TABLE = "table.csv"
# memory per rollout row while a sweep holds them: its grid row, its key in the table read back,
# its parsed row (22 columns) in the summary; an upper estimate
ROW_BYTES = 4096
GRID_FILE = "grid.json"


@dataclass(frozen=True)
class Grid:
    """A sweep's grid (docs/fleet.md "bench sweep"); ``plants`` are the crossed knob texts ("":
    nominal)."""

    controllers: list[str]
    winds: list[str]
    seeds: list[int]
    plants: list[str]
    duration_s: float = 150.0
    noise: bool = True

    def rows(self) -> list[dict]:
        """Every rollout in grid order: scenario by scenario (plant, wind, seed), then the
        controllers."""
        out = []
        for plant, wind, seed in itertools.product(self.plants, self.winds, self.seeds):
            for controller in self.controllers:
                out.append({"row": len(out), "controller_spec": controller, "wind": wind,
                            "seed": seed, "plant": plant})
        return out


def _list(doc: dict, key: str, where: str, kind: type) -> list:
    value = doc.get(key)
    if not isinstance(value, list) or not value or not all(isinstance(v, kind) for v in value):
        raise SpecError(f"{where}: '{key}' must be a non-empty list ({GRID_KEYS[key]})")
    if len(set(value)) != len(value):
        raise SpecError(f"{where}: '{key}' lists a value twice")
    return value


def check_rows(rows: int, where: str) -> None:
    """SpecError unless a grid of ``rows`` rollouts fits in memory (ROW_BYTES each, within
    MEMORY_SHARE of MemAvailable): checked before any list of them is built."""
    check_memory(rows * ROW_BYTES / 2**20, f"{where}: a grid of {rows:,} rollouts",
                 f"about {ROW_BYTES} bytes per row while the grid and its table are held")


def _plants(table: object, where: str, others: int) -> list[str]:
    """The knob texts of the cross product of a [plant] table, knobs in KNOB_RANGES order;
    ``others``: rollouts per plant (controllers x winds x seeds), for :func:`check_rows`."""
    if table is None:
        check_rows(others, where)
        return [""]
    if not isinstance(table, dict):
        raise SpecError(f"{where}: 'plant' must be a table of knob = [values]")
    for knob, values in table.items():
        if knob not in KNOB_RANGES:
            raise SpecError(f"{where}: unknown plant knob '{knob}' (knobs: "
                            f"{', '.join(KNOB_RANGES)})")
        if (not isinstance(values, list) or not values
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           for v in values)):
            raise SpecError(f"{where}: plant knob '{knob}' must be a non-empty list of numbers")
    knobs = [k for k in KNOB_RANGES if k in table]
    check_rows(others * math.prod(len(table[k]) for k in knobs), where)
    texts = [",".join(f"{k}={float(v):g}" for k, v in zip(knobs, combo))
             for combo in itertools.product(*(table[k] for k in knobs))]
    for text in texts:
        PlantParams.from_knobs(text)  # every value within its range
    return texts


def load_grid(path: str | Path) -> Grid:
    """Read and check a grid file: SpecError (one line) for an unreadable file, bad TOML, an
    unknown or missing key, a bad controller, wind, seed, knob or duration."""
    where = f"grid {path}"
    try:
        doc = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise SpecError(f"{where}: cannot read it ({(exc.strerror or str(exc)).lower()})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(f"{where}: not TOML ({exc})") from None
    unknown = sorted(set(doc) - set(GRID_KEYS))
    if unknown:
        raise SpecError(f"{where}: unknown key '{unknown[0]}' (keys: {', '.join(GRID_KEYS)})")
    controllers = _list(doc, "controllers", where, str)
    winds = _list(doc, "winds", where, str)
    seeds = [check_seed(s, f"{where}: seed") for s in _list(doc, "seeds", where, int)]
    duration = doc.get("duration_s", 150.0)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)):
        raise SpecError(f"{where}: 'duration_s' must be a number of simulated seconds")
    noise = doc.get("noise", True)
    if not isinstance(noise, bool):
        raise SpecError(f"{where}: 'noise' must be true or false")
    for spec in controllers:
        parse_controller(spec)
    for spec in winds:
        parse_wind(spec)
    plants = _plants(doc.get("plant"), where, len(controllers) * len(winds) * len(seeds))
    return Grid(controllers, winds, seeds, plants,
                check_duration(float(duration)), noise)


def run_scenario(grid: Grid, rows: list[dict]) -> list[dict]:
    """One job: the rows of one scenario (same wind, seed and plant), each with its metrics."""
    t0 = time.perf_counter()
    first = rows[0]
    scenario = Scenario(first["wind"], grid.duration_s,
                        PlantParams.from_knobs(first["plant"], noise=grid.noise),
                        seed=first["seed"])
    worker = f"{socket.gethostname()}:{os.getpid()}"
    out = []
    for row in rows:
        metrics = scenario.run(row["controller_spec"]).metrics
        out.append(dict(row, noise=grid.noise, **{k: metrics[k] for k in METRICS},
                        task_s=time.perf_counter() - t0, worker=worker))
        t0 = time.perf_counter()
    return out


def _cell(value: object) -> str:
    if isinstance(value, list):
        return ";".join(value)
    return repr(float(value)) if isinstance(value, (float, np.floating)) else str(value)


def _line(row: dict) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(row[c]) for c in COLUMNS])
    return buf.getvalue()


def read_table(path: Path) -> list[dict]:
    """The rows of a table.csv, values as text; a last line cut short (no newline) is dropped
    from the file first (a kill mid-write), so appending goes on after a whole row."""
    if not path.exists():
        return []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)
        data = data[:data.rfind(b"\n") + 1]
    try:
        reader = csv.DictReader(io.StringIO(data.decode()))
        if reader.fieldnames is not None and list(reader.fieldnames) != list(COLUMNS):
            raise SpecError(f"{path}: not a table of bench sweep (its columns differ)")
        rows = []
        for row in reader:  # e.g. a second header, written by a second sweep of an old version
            if None in row or None in row.values() or not row["row"].isdigit():
                raise SpecError(f"{path}: line {reader.line_num} is not a row of bench sweep; "
                                "move the table away or give another output folder")
            rows.append(row)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise SpecError(f"{path}: not a table of bench sweep ({exc})") from None
    return rows


def row_key(row: dict) -> tuple[str, str, str, str]:
    return tuple(str(row[c]) for c in KEY_COLUMNS)


def check_out(out: Path, grid: Grid) -> None:
    """SpecError if ``out`` holds a sweep of another grid."""
    saved = out / GRID_FILE
    if not saved.exists():
        return
    try:
        held = json.loads(saved.read_text())
    except (OSError, ValueError) as exc:
        raise SpecError(f"`out` {out}: {saved} is not readable as a grid ({exc}); give another "
                        "`out`") from None
    if held != asdict(grid):
        raise SpecError(f"`out` {out}: holds a sweep of another grid ({saved}); give another "
                        "`out` or the same grid")


def sweep(grid: Grid, out: Path, engine: Engine,
          on_progress: Callable[[int, int], None] | None = None) -> dict:
    """Run the rows of ``grid`` that ``out``/table.csv lacks on ``engine``; returns the counts and
    timings (``rows``, ``skipped``, ``ran``, ``wall_s``, ``task_s``, ``slots``).
    ``on_progress(rows_done_now, rows_to_run)`` after each job."""
    check_out(out, grid)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".{GRID_FILE}.tmp"  # then renamed: never half-written
    tmp.write_text(json.dumps(asdict(grid), indent=1) + "\n")
    os.replace(tmp, out / GRID_FILE)
    table = out / TABLE
    done = {row_key(r) for r in read_table(table)}
    todo = [r for r in grid.rows() if row_key({k: str(v) for k, v in r.items()}) not in done]
    jobs = [list(g) for _, g in itertools.groupby(
        todo, key=lambda r: (r["plant"], r["wind"], r["seed"]))]
    t0 = time.perf_counter()
    task_s = 0.0
    ran = 0
    fresh = not table.exists() or table.stat().st_size == 0
    with open(table, "a") as f:
        if fresh:
            f.write(_line({c: c for c in COLUMNS}))
        for _, rows in engine.run(run_scenario, jobs, shared=grid):
            f.write("".join(_line(r) for r in rows))
            f.flush()
            os.fsync(f.fileno())
            ran += len(rows)
            task_s += sum(r["task_s"] for r in rows)
            if on_progress is not None:
                on_progress(ran, len(todo))
    wall = time.perf_counter() - t0
    _rewrite_in_order(table)
    return {"rows": len(grid.rows()), "skipped": len(grid.rows()) - len(todo), "ran": ran,
            "jobs": len(jobs), "wall_s": wall, "task_s": task_s, "slots": engine.slots()}


def _rewrite_in_order(table: Path) -> None:
    """table.csv in grid order (by ``row``), written to a temporary name and renamed."""
    rows = sorted(read_table(table), key=lambda r: int(r["row"]))
    tmp = table.with_name(f".{table.name}.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, table)


def table_rows(out: Path) -> Iterator[dict]:
    """The rows of ``out``/table.csv with numbers as floats and faults as lists."""
    for row in read_table(out / TABLE):
        parsed = dict(row)
        for c in METRICS:
            if c not in ("faults", "controller"):
                parsed[c] = float(row[c])
        parsed["faults"] = [x for x in row["faults"].split(";") if x]
        parsed["seed"] = int(row["seed"])
        parsed["task_s"] = float(row["task_s"])
        yield parsed
