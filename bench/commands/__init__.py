"""One module per `bench` verb (cantools style): each defines ``add_subparser(subparsers)``.

A module registers its parser with ``set_defaults(func=...)``; ``func(args) -> int`` is the exit
status. Heavy imports (numba kernels, python-can) happen inside ``func`` so `bench --help` is fast.
A verb only parses its arguments, calls its job and prints: the jobs live beside what they run
(bench/orchestration/ for `bench run`, bench/mainjob.py, bench/soak/soak.py, bench/guest/vcan.py,
learner/mh/train_stages.py, learner/relearn/relearn.py, ...).
"""

# Verbs in the order `bench --help` lists them. A verb whose module is absent is skipped.
VERBS = ["simulate", "train", "reproduce", "gusts", "run", "relearn", "field", "fleet", "sweep", "powercurve", "push", "soak", "perf", "main", "vcan", "vm"]
