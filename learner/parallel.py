"""Several MH chains in parallel processes (fork), one seed per chain, with a tqdm progress bar.

Chain c of a run with seed s uses ``numpy.random.default_rng([s, tag, c])``: the same (seed, tag,
chain) always gives the same chain, bit for bit, whatever the number of worker processes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from typing import Callable

import numpy as np

from learner.mh import Chain, run_chain

_COUNTS = None  # shared iteration counters (inherited by the forked workers)
_JOB = None     # (make_target, kwargs) inherited by the workers


def chain_rng(seed: int, tag: int, chain: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(tag), int(chain)])


def _work(c: int) -> Chain:
    make_target, theta0, n_iter, seed, tag, kwargs = _JOB
    target = make_target()

    def progress(k: int) -> None:
        if _COUNTS is not None:
            _COUNTS[c] = k

    t0 = time.perf_counter()
    chain = run_chain(target, theta0, n_iter, chain_rng(seed, tag, c), progress=progress, **kwargs)
    chain.seed = seed
    chain.meta = {"chain": c, "wall_s": time.perf_counter() - t0, "pid": os.getpid()}
    return chain


def run_chains(make_target: Callable[[], Callable], theta0: np.ndarray, n_iter: int,
               n_chains: int, seed: int, tag: int = 0, processes: int | None = None,
               progress: bool = True, desc: str = "MH", **kwargs) -> list[Chain]:
    """Run n_chains chains of n_iter iterations from theta0; returns them in chain order.

    ``make_target()`` builds the rollout target inside each worker (scenarios are built once per
    chain). ``kwargs`` go to :func:`learner.mh.run_chain` (step, adaptive, ...).
    """
    global _COUNTS, _JOB
    processes = max(1, min(processes or (os.cpu_count() or 1), n_chains))
    _JOB = (make_target, np.asarray(theta0, dtype=float), n_iter, seed, tag, kwargs)
    _COUNTS = mp.get_context("fork").Array("l", n_chains, lock=False)
    if processes > 1:
        # compile / load the numba kernels once here so the forked workers inherit them: one
        # rollout does it (it ran one per training wind, e.g. every window of a relearn)
        target = make_target()
        target.scenarios[0].run(target.policy_factory(np.asarray(theta0, dtype=float)))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_iter * n_chains, desc=desc, unit="it", file=sys.stderr,
                   dynamic_ncols=True, mininterval=0.5 if sys.stderr.isatty() else 15.0)
    try:
        if processes == 1:
            chains = []
            for c in range(n_chains):
                chains.append(_work(c))
                if bar is not None:
                    bar.n = sum(_COUNTS)
                    bar.refresh()
            return chains
        with mp.get_context("fork").Pool(processes) as pool:
            pending = pool.map_async(_work, range(n_chains))
            while not pending.ready():
                pending.wait(0.5)
                if bar is not None:
                    bar.n = sum(_COUNTS)
                    bar.refresh()
            return pending.get()
    finally:
        if bar is not None:
            bar.n = sum(_COUNTS)
            bar.close()
        _JOB = None
