"""Several MH chains as independent jobs (learner/engine/engine.py: forked processes by default, or
Ray), one seed per chain, with a tqdm progress bar.

Chain c of a run with seed s uses ``numpy.random.default_rng([s, tag, c])``: the same (seed, tag,
chain) always gives the same chain, bit for bit, whatever the backend and the number of workers.
The bar counts iterations as the chains run in forked workers (shared counters) and whole chains
as they finish on Ray.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from typing import Callable

import numpy as np

from learner.engine.engine import Engine, LocalPool, current
from learner.mh.mh import Chain, run_chain
from learner.progress import progress_bar

_COUNTS = None  # shared iteration counters (inherited by forked workers; None on Ray's)


def chain_rng(seed: int, tag: int, chain: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(tag), int(chain)])


def _work(job: tuple, c: int) -> Chain:
    """Chain c of ``job`` = (make_target, theta0, n_iter, seed, tag, counted, kwargs); a
    counted chain (this process or a forked worker) sets its count in _COUNTS as it runs."""
    make_target, theta0, n_iter, seed, tag, counted, kwargs = job
    target = make_target()

    def progress(k: int) -> None:
        if counted:
            _COUNTS[c] = k

    t0 = time.perf_counter()
    chain = run_chain(target, theta0, n_iter, chain_rng(seed, tag, c), progress=progress, **kwargs)
    chain.seed = seed
    chain.meta = {"chain": c, "wall_s": time.perf_counter() - t0, "pid": os.getpid()}
    return chain


def run_chains(make_target: Callable[[], Callable], theta0: np.ndarray, n_iter: int,
               n_chains: int, seed: int, tag: int = 0, processes: int | None = None,
               progress: bool = True, desc: str = "MH", engine: Engine | None = None,
               **kwargs) -> list[Chain]:
    """Run n_chains chains of n_iter iterations from theta0; returns them in chain order.

    ``make_target()`` builds the rollout target inside each worker (scenarios are built once per
    chain). ``engine``: where the chains run (default :func:`learner.engine.engine.current`, a local
    pool of ``processes`` workers). ``kwargs`` go to :func:`learner.mh.mh.run_chain` (step,
    adaptive, ...).
    """
    global _COUNTS
    engine = engine or current(processes)
    if isinstance(engine, LocalPool):
        engine = LocalPool(min(engine.processes, n_chains))
    job = (make_target, np.asarray(theta0, dtype=float), n_iter, seed, tag,
           isinstance(engine, LocalPool), kwargs)
    _COUNTS = mp.get_context("fork").Array("l", n_chains, lock=False)
    if isinstance(engine, LocalPool) and engine.processes > 1:
        # compile / load the numba kernels once here so the forked workers inherit them: one
        # rollout does it (it ran one per training wind, e.g. every window of a relearn)
        target = make_target()
        target.scenarios[0].run(target.policy_factory(np.asarray(theta0, dtype=float)))
    bar = None
    if progress:
        bar = progress_bar(total=n_iter * n_chains, desc=desc, unit="it", mininterval=0.5)

    def refresh() -> None:
        if bar is not None:
            bar.n = sum(_COUNTS)
            bar.refresh()

    chains: list = [None] * n_chains
    try:
        for c, chain in engine.run(_work, range(n_chains), shared=job, poll=refresh):
            chains[c] = chain
            _COUNTS[c] = n_iter
            refresh()
        return chains
    finally:
        if bar is not None:
            bar.n = sum(_COUNTS)
            bar.close()
