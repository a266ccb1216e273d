"""--engine, --ray-address and --workers, shared by the verbs that run independent jobs
(`bench sweep`, `bench fleet`, `bench reproduce`, `bench train`, `bench relearn`;
learner/engine/engine.py, docs/fleet.md)."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager

from bench.commands.common import positive_int
from bench.commands.extras import needs_extra


def add_engine_args(parser: argparse.ArgumentParser, workers: bool = True) -> None:
    """--engine local|ray, --ray-address HOST:PORT and (``workers``) --workers N."""
    parser.add_argument("--engine", choices=("local", "ray"), default="local",
                        help="where the jobs run: local forked processes (default) or Ray")
    parser.add_argument("--ray-address", metavar="HOST:PORT", default=None,
                        help="--engine ray: a running Ray cluster's head (default $RAY_ADDRESS, "
                             "else an embedded Ray on this machine, loopback only)")
    if workers:
        parser.add_argument("--workers", type=positive_int, default=None, metavar="N",
                            help="local: worker processes; ray: the embedded Ray's CPUs "
                                 "(default: this machine's CPUs)")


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
