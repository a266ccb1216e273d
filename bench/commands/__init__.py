"""One module per `bench` verb (cantools style): each defines ``add_subparser(subparsers)``.

A module registers its parser with ``set_defaults(func=...)``; ``func(args) -> int`` is the exit
status. Heavy imports (numba kernels, python-can) happen inside ``func`` so `bench --help` is fast.
"""

# Verbs in the order `bench --help` lists them. A verb whose module is absent is skipped.
VERBS = ["simulate", "train", "reproduce", "run", "relearn", "soak", "perf", "main", "vcan", "vm"]
