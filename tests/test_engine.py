"""learner/engine/engine.py: the same jobs on the local pool and on Ray give bit-identical results;
the embedded Ray listens on loopback only and its workers load the numba kernels from the
on-disk cache (docs/fleet.md)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from functools import partial

import numpy as np
import pytest

from controller.policies import THETA_S0
from learner.engine.engine import LocalPool
from learner.mh.parallel import run_chains
from learner.sim.evaluate import Case, evaluate
from learner.sim.reward import RewardSettings, RolloutTarget
from learner.sim.simulator import Scenario, rollout_kernel

MAKE = partial(RolloutTarget, ["step:8"], 10.0, None, RewardSettings("energy"))
CASES = [Case(f"dryden:seed={s}", 10.0, c, 1) for s in (1, 2) for c in ("kw2", "rlmcmc")]


def test_chains_and_cases_are_bit_identical_on_every_backend(ray_engine):
    engines = [LocalPool(1), LocalPool(2), ray_engine]
    chains = [run_chains(MAKE, THETA_S0, 60, 3, 7, progress=False, engine=e) for e in engines]
    for other in chains[1:]:
        for a, b in zip(chains[0], other):
            assert np.array_equal(a.samples, b.samples) and np.array_equal(a.log_j, b.log_j)
    results = [evaluate(CASES, progress=False, engine=e) for e in engines]
    assert results[1] == results[0] and results[2] == results[0]


def _misses(_shared: None, wind: str) -> int:
    """One rollout in a worker; the kernel's on-disk cache misses so far in that worker."""
    Scenario(wind, 5.0).run("kw2")
    return sum(rollout_kernel.stats.cache_misses.values())


@pytest.fixture
def picklable_here(ray_engine):
    """Ray's workers cannot import this test module: its functions go to them by value."""
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    return ray_engine


def test_ray_workers_load_the_kernels_from_the_disk_cache(picklable_here):
    ray_engine = picklable_here
    _misses(None, "step:8")  # the cache on disk holds the kernel (loaded or compiled here)
    misses = [m for _, m in ray_engine.run(_misses, [f"step:{u}" for u in range(6, 12)])]
    assert misses == [0] * 6


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2)")
def test_embedded_ray_listens_on_loopback_only(picklable_here):
    ray_engine = picklable_here
    list(ray_engine.run(_misses, ["step:8"]))
    lines = subprocess.run(["ss", "-Htlnp"], capture_output=True, text=True).stdout.splitlines()
    ray_lines = [ln for ln in lines if any(n in ln for n in ('"raylet"', '"gcs_server"',
                                                            '"ray::'))]
    assert ray_lines
    for line in ray_lines:
        local = line.split()[3]
        assert local.startswith(("127.0.0.1:", "[::ffff:127.0.0.1]:")), line


def test_the_command_line_loads_no_ray():
    code = ("import sys, bench.cli; bench.cli.build_parser(); "
            "print('ray' in sys.modules, 'learner.engine.engine_ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_reproduce_gives_the_same_results_on_ray(tmp_path, ray_engine):
    from learner.campaigns.report import reproduce
    from learner.engine.engine import using

    kw = dict(theta_dir=None, progress=False, oracle="none", duration_s=20.0, seeds=[1],
              held=["dryden:seed=11"], onset_s=20.0)
    with using(LocalPool(2)):
        reproduce(tmp_path / "local", **kw)
    with using(ray_engine):
        reproduce(tmp_path / "ray", **kw)
    a, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("local", "ray"))
    a.pop("wall_s", None)
    b.pop("wall_s", None)
    assert a == b
