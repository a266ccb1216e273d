"""Shared fixtures: nominal plant parameters and cheap scenarios."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main as bench_main
from bench.commands.extras import extra_message, missing_modules
from controller.kernels import KIND_TABLE
from dbc.mcap_reader import read_decoded
from controller.policies import Policy
from plant_emulator.params import PlantParams


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "extra(name): needs the optional dependency group NAME of "
                            "pyproject.toml (rl, fleet): skipped in one line without it")


def pytest_runtest_setup(item: pytest.Item) -> None:
    for mark in item.iter_markers("extra"):
        if missing_modules(mark.args[0]):
            pytest.skip(extra_message(mark.args[0], item.nodeid.split("::")[0]))


@pytest.fixture
def plant() -> PlantParams:
    return PlantParams()


@pytest.fixture
def quiet_plant() -> PlantParams:
    return PlantParams().without_noise()


def constant_current_policy(i_ref_a: float, i_max_a: float = 10.0) -> Policy:
    """A policy that always asks for the same load current (a one-row feedback table)."""
    prm = np.array([i_max_a, 1.0, 0.0, 100.0, 2.0, i_ref_a, i_ref_a])
    return Policy(f"constant:{i_ref_a}", KIND_TABLE, prm)


@pytest.fixture
def constant_current():
    return constant_current_policy


def wait_for_plant_frames(log: Path, proc: subprocess.Popen, timeout_s: float = 300.0) -> None:
    """Wait until the (growing) MCAP ``log`` of the bench run ``proc`` holds a PlantMeasA frame,
    i.e. the plant ticks. The log's size alone does not say so: the recorder finishes a chunk each
    second of frames, and the controller's status frames fill chunks while the plant still
    compiles (seconds on a clean clone's cold numba cache)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and read_decoded(log, "PlantMeasA"):
            return
        time.sleep(0.2)
    raise AssertionError(f"no plant frame in {log} after {timeout_s:.0f} s "
                         f"(run exited: {proc.poll()})")


@pytest.fixture
def plant_ticking():
    """:func:`wait_for_plant_frames`, as a fixture."""
    return wait_for_plant_frames


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``bench ARGV`` in this process: (exit status, stdout, stderr). Bad-input tests use it
    instead of a ``python -m bench`` process, which costs seconds of imports each; the exit
    status is main()'s, or argparse's SystemExit code."""
    capsys.readouterr()
    try:
        status = bench_main(argv)
    except SystemExit as exc:  # argparse
        status = exc.code
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]):
    """:func:`run_cli` bound to this test's capsys: ``cli("simulate", "--wind", ...)``."""
    return lambda *argv: run_cli(list(argv), capsys)


@pytest.fixture(scope="session")
def ray_engine():
    """One local Ray of 2 CPUs for the whole session (it takes seconds to start), shut down at
    the end; the verbs' --engine ray joins it (learner/engine/engine_ray.py). Skipped without Ray."""
    if missing_modules("fleet"):
        pytest.skip(extra_message("fleet", "the ray_engine fixture"))
    import learner.engine.engine_ray as engine_ray
    engine = engine_ray.RayEngine(num_cpus=2)
    engine.start()
    try:
        yield engine
    finally:
        engine.close()
