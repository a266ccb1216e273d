"""bench sweep (learner/campaigns/sweep.py): one row per rollout with `bench simulate --json`'s metrics, the
same table on the local pool and on Ray, resumable without a row lost or doubled, a killed Ray
worker retried; bad input is one line and exit status 2 (an unreachable Ray address at once)."""

from __future__ import annotations

import csv
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from bench.soak.soak_resources import parent_pid
from learner.campaigns.sweep import METRICS

GRID = """controllers = ["kw2", "rlmcmc"]
winds = ["dryden:seed=1", "kaimal:mean=8,ti=0.25,seed=2"]
seeds = [1, 2]
duration_s = 20
[plant]
tsr_scale = [1.0, 1.15]
"""
VARYING = ("task_s", "worker")  # wall time and worker of each rollout


def rows(out: Path) -> list[dict]:
    with open(out / "table.csv") as f:
        return [{k: v for k, v in r.items() if k not in VARYING} for r in csv.DictReader(f)]


@pytest.fixture
def grid(tmp_path) -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(GRID)
    return path


def test_sweep_same_table_on_both_engines_and_resumes(grid, tmp_path, cli, ray_engine):
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    status, out, err = cli("sweep", "--grid", str(grid), "--out", str(local), "--workers", "1",
                           "--no-progress")
    assert status == 0, err
    table = rows(local)
    assert len(table) == 16 and [int(r["row"]) for r in table] == list(range(16))
    assert set(METRICS) <= set(table[0])
    simulate = cli("simulate", "--wind", "dryden:seed=1", "--controller", "rlmcmc",
                   "--duration", "20", "--seed", "2", "--plant", "tsr_scale=1.15", "--json")
    metrics = json.loads(simulate[1])
    row = next(r for r in table if (r["controller_spec"], r["seed"], r["plant"], r["wind"])
               == ("rlmcmc", "2", "tsr_scale=1.15", "dryden:seed=1"))
    assert float(row["energy_elec_J"]) == metrics["energy_elec_J"]  # bit for bit
    assert cli("sweep", "--grid", str(grid), "--out", str(on_ray), "--engine", "ray",
               "--no-progress")[0] == 0
    assert rows(on_ray) == table
    # a sweep killed mid-write: 5 whole rows and half a line; the rerun adds exactly the rest
    lines = (local / "table.csv").read_text().splitlines(keepends=True)
    (local / "table.csv").write_text("".join(lines[:6]) + lines[6][:25])
    status, out, err = cli("sweep", "--grid", str(grid), "--out", str(local), "--no-progress")
    assert status == 0 and "11 run now" in out and "5 already there" in out, out + err
    assert rows(local) == table
    assert {p.name for p in local.iterdir()} >= {"summary.md", "summary.json", "sweep.png"}
    other = tmp_path / "other.toml"
    other.write_text(GRID.replace("seeds = [1, 2]", "seeds = [3]"))
    status, out, err = cli("sweep", "--grid", str(other), "--out", str(local))
    assert status == 2 and "holds a sweep of another grid" in err and len(err.splitlines()) == 1


def _descends_from(pid: int, root: int) -> bool:
    while pid is not None and pid > 1:
        pid = parent_pid(pid)
        if pid == root:
            return True
    return False


def _kill_one_busy_worker(stop: threading.Event, killed: list[int]) -> None:
    """SIGKILL the first Ray worker seen running a job (its process title is ray::_job) among
    this process's descendants (the embedded Ray's workers), never another user's Ray."""
    me = os.getpid()
    while not stop.is_set() and not killed:
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                title = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if title.startswith(b"ray::_job") and _descends_from(int(pid), me):
                os.kill(int(pid), signal.SIGKILL)
                killed.append(int(pid))
                return
        time.sleep(0.005)


def test_a_killed_ray_worker_loses_no_row_and_doubles_none(grid, tmp_path, cli, ray_engine):
    long_grid = tmp_path / "long.toml"
    long_grid.write_text(GRID.replace("seeds = [1, 2]", "seeds = [1, 2, 3, 4, 5, 6]")
                         .replace("duration_s = 20", "duration_s = 60"))
    reference = tmp_path / "reference"
    assert cli("sweep", "--grid", str(long_grid), "--out", str(reference), "--no-progress")[0] == 0
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_one_busy_worker, args=(stop, killed))
    killer.start()
    try:
        status, out, err = cli("sweep", "--grid", str(long_grid), "--out", str(tmp_path / "k"),
                               "--engine", "ray", "--no-progress")
    finally:
        stop.set()
        killer.join()
    assert killed, "no busy worker was seen"
    assert err == "" and "(raylet)" not in out  # nothing of Ray, not even the retry notice
    assert status == 0, err
    table = rows(tmp_path / "k")
    keys = [(r["controller_spec"], r["wind"], r["seed"], r["plant"]) for r in table]
    assert len(keys) == len(set(keys)) == 48
    assert table == rows(reference)


@pytest.mark.parametrize("grid_text, needle", [
    ('controllers = ["kw2"]\nwinds = ["step:8"]\nseeds = [1]\ncolour = "red"\n',
     "unknown key 'colour'"),
    ('controllers = ["kw2"]\nwinds = ["step:8"]\nseeds = [1]\n[plant]\nage = [2]\n',
     "unknown plant knob 'age'"),
    ('controllers = ["kw3"]\nwinds = ["step:8"]\nseeds = [1]\n', "unknown controller 'kw3'"),
    ('controllers = ["kw2"]\nwinds = ["step:8"]\n', "'seeds' must be a non-empty list"),
    ("controllers = [", "not TOML"),
])
def test_bad_grid_is_one_line(tmp_path, cli, grid_text, needle):
    path = tmp_path / "g.toml"
    path.write_text(grid_text)
    status, out, err = cli("sweep", "--grid", str(path), "--out", str(tmp_path / "out"))
    assert status == 2 and len(err.splitlines()) == 1 and needle in err, err
    assert err.startswith("bench sweep: error:") and not (tmp_path / "out").exists()


@pytest.mark.extra("fleet")
def test_unreachable_ray_address_fails_at_once(grid, tmp_path, cli):
    from learner.engine.engine_ray import PROBE_S

    t0 = time.monotonic()
    status, out, err = cli("sweep", "--grid", str(grid), "--out", str(tmp_path / "out"),
                           "--engine", "ray", "--ray-address", "127.0.0.1:9")
    assert status == 2 and len(err.splitlines()) == 1, err
    assert "--ray-address 127.0.0.1:9: cannot reach a Ray cluster there" in err
    # the probe's own timeout, not Ray's connect retries (a minute and more): a bound that holds
    # on a loaded host too
    assert time.monotonic() - t0 < PROBE_S + 30 and not (tmp_path / "out").exists()
    status, out, err = cli("sweep", "--grid", str(grid), "--out", str(tmp_path / "out"),
                           "--ray-address", "127.0.0.1:9")
    assert status == 2 and "--ray-address needs --engine ray" in err


def test_a_kw2_of_0_j_gives_ratios_without_dividing_by_0(tmp_path, capsys):
    """A wind below cut-in: every controller delivers 0 J; the ratios are 1 (0 J against 0 J),
    summary.json is strict JSON, no ZeroDivisionError (main: a traceback in the figure)."""
    from tests.conftest import run_cli

    grid = tmp_path / "g.toml"
    grid.write_text('controllers = ["kw2", "mppt1"]\nwinds = ["step:0"]\nseeds = [1]\n'
                    'duration_s = 2\n')
    status, out, err = run_cli(["sweep", "--grid", str(grid), "--out", str(tmp_path / "D"),
                                "--no-progress", "--workers", "1"], capsys)
    assert status == 0, err
    doc = json.loads((tmp_path / "D" / "summary.json").read_text(),
                     parse_constant=lambda c: pytest.fail(f"{c} in summary.json"))
    assert [g["vs_kw2_mean"] for g in doc["groups"]] == [1.0, 1.0]


def test_a_ratio_against_kw2s_0_j_is_null_with_a_note(tmp_path, monkeypatch):
    import learner.campaigns.sweep_report as report

    def row(controller, energy):
        return {"controller_spec": controller, "plant": "", "wind": "step:3", "seed": 1,
                "energy_elec_J": energy, "efficiency_elec": 0.1, "faults": [], "task_s": 0.1}

    monkeypatch.setattr(report, "table_rows", lambda out: iter([row("kw2", 0.0),
                                                                row("mpc", 5.0)]))
    groups = report.summarise(tmp_path, {"wall_s": 1.0, "ran": 2})["groups"]
    assert groups[0]["vs_kw2_mean"] == 1.0 and groups[0]["vs_kw2_note"] is None
    assert groups[1]["vs_kw2_mean"] is None and groups[1]["vs_kw2_min"] is None
    assert groups[1]["vs_kw2_note"] == "kw2 delivered 0 J on 1 of 1 scenarios: no ratio against 0 J"


def test_a_grid_too_large_for_memory_is_refused_before_its_rows_are_built(tmp_path, capsys):
    """4e9 rollouts grew to 24 GB and were OOM-killed; now one line, exit 2, in a second."""
    from tests.conftest import run_cli

    knob = ", ".join(f"{0.6 + i * 0.0008:.4f}" for i in range(1000))
    grid = tmp_path / "g.toml"
    grid.write_text(f'controllers = ["kw2", "mppt1"]\nwinds = ["step:8", "step:9"]\n'
                    f'seeds = {list(range(1000, 3000))}\n[plant]\ncp_amp = [{knob}]\n'
                    f'friction = [{knob[:len(knob) // 2].rsplit(",", 1)[0]}]\n')
    status, out, err = run_cli(["sweep", "--grid", str(grid), "--out", str(tmp_path / "D")],
                               capsys)
    assert status == 2 and len(err.splitlines()) == 1, err
    assert "rollouts needs about" in err and "of memory" in err
    assert not (tmp_path / "D").exists()
