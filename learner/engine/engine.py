"""Independent jobs on one of two backends: the local process pool (here) or Ray (engine_ray.py).

A job is ``fn(shared, item)`` for each item of a list (MH chains, rollouts of a grid, turbines
of a fleet); ``shared`` reaches the workers once, ``fn`` must be a module-level function. An
:class:`Engine` yields ``(index, result)`` as jobs finish; a job's exception is raised as
itself. :class:`LocalPool` (the default: ``processes`` forked workers, 1 = this process) has no
start-up cost; :func:`using` sets the engine for a block (the verbs' ``--engine``) and
:func:`current` is what callers use when none is passed. Results do not depend on the backend
or the number of workers: jobs draw from seeds fixed per job, never from a worker's state.
docs/fleet.md "One way to run independent jobs" and "Decisions"."""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Protocol

POLL_S = 0.5   # wall seconds between two calls of a run's ``poll`` while it waits for results


class Engine(Protocol):
    """What the job runners need of a backend."""

    name: str

    def slots(self) -> int:
        """How many jobs run at once (worker processes, or the cluster's CPUs)."""

    def run(self, fn: Callable[[Any, Any], Any], items: Sequence, shared: Any = None,
            poll: Callable[[], None] | None = None) -> Iterator[tuple[int, Any]]:
        """``(index, fn(shared, items[index]))`` for every item, in the order they finish;
        ``poll()`` every POLL_S while waiting (progress bars). An exception of a job is raised
        here, as itself."""


_SHARED: Any = None   # a LocalPool run's ``shared``, inherited by its forked workers


def _call(job: tuple[Callable[[Any, Any], Any], int, Any]) -> tuple[int, Any]:
    fn, index, item = job
    return index, fn(_SHARED, item)


class LocalPool:
    """Jobs in ``processes`` forked worker processes of this machine (default: one per CPU),
    or in this process when one is enough: no start-up cost beyond the fork."""

    name = "local"

    def __init__(self, processes: int | None = None):
        self.processes = max(1, processes or (os.cpu_count() or 1))

    def slots(self) -> int:
        return self.processes

    def run(self, fn: Callable[[Any, Any], Any], items: Sequence, shared: Any = None,
            poll: Callable[[], None] | None = None) -> Iterator[tuple[int, Any]]:
        global _SHARED
        processes = min(self.processes, len(items))
        if processes <= 1:
            for index, item in enumerate(items):
                yield index, fn(shared, item)
                if poll is not None:
                    poll()
            return
        _SHARED = shared
        try:
            with mp.get_context("fork").Pool(processes) as pool:
                results = pool.imap_unordered(_call, [(fn, i, x) for i, x in enumerate(items)])
                for _ in range(len(items)):
                    while True:
                        try:
                            pair = results.next(timeout=POLL_S)
                            break
                        except mp.TimeoutError:
                            if poll is not None:
                                poll()
                    yield pair
                pool.close()   # done: the workers end on their own, no signal needed
                pool.join()
        finally:
            _SHARED = None


_CURRENT: list[Engine] = []


def current(processes: int | None = None) -> Engine:
    """The engine set by the innermost :func:`using`, else a :class:`LocalPool` of
    ``processes`` workers."""
    return _CURRENT[-1] if _CURRENT else LocalPool(processes)


@contextmanager
def using(engine: Engine | None) -> Iterator[None]:
    """Inside the block, :func:`current` is ``engine`` (None: leave it as it is)."""
    if engine is None:
        yield
        return
    _CURRENT.append(engine)
    try:
        yield
    finally:
        _CURRENT.pop()
