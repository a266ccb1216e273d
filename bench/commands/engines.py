"""The engine of --engine, --ray-address and --workers (bench/commands/options.py), for the
verbs that run independent jobs (`bench sweep`, `bench fleet`, `bench reproduce`, `bench train`,
`bench relearn`; learner/engine/engine.py, docs/fleet.md)."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager

from bench.commands.extras import needs_extra


@contextmanager
def engine_from_args(args: argparse.Namespace, workers: int | None = None) -> Iterator:
    """The engine the options ask for, started (Ray joined or embedded) and closed after the
    block; SpecError (one line, exit 2) for options that do not go together, a missing Ray, an
    unreachable address. ``workers``: the worker count when the verb has no --workers."""
    import os

    from dbc.errors import SpecError
    from learner.engine.engine import LocalPool

    workers = getattr(args, "workers", None) or workers
    if args.engine == "local":
        if args.ray_address:
            raise SpecError("--ray-address needs --engine ray")
        yield LocalPool(workers)
        return
    address = args.ray_address or os.environ.get("RAY_ADDRESS")
    if address and getattr(args, "workers", None):
        raise SpecError("--workers sets the CPUs of an embedded Ray; a cluster "
                        f"({address}) has its own")
    with needs_extra("fleet", "--engine ray"):
        from learner.engine.engine_ray import RayEngine
    engine = RayEngine(address, workers)
    try:
        engine.start()
        yield engine
    finally:
        engine.close()
