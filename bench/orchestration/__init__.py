"""`bench run` as a library: one bus run of the plant, the controller and the recorder as nodes.

Modules: spec.py (BenchSpec, one run's inputs; Fault, an injection at a plant tick); nodes.py
(node factories and the run's scenario); injector.py (fault injector, tick watcher); probe.py
(the bus opened once before any node, one line if it cannot); threads.py (every node a thread of
this process, python-can's `virtual` bus); processes.py (every node its own OS process);
protocol.py (the pipe protocol of the node processes); child.py (their entry module; the
recorder's is bench/recorder/recorder_child.py); result.py (``supervise`` and the --json object,
docs/cli.md); runner.py (``run_bench``: threads or processes). This __init__ imports none of
them, so a node process loads only what it needs (docs/performance.md "Decisions")."""
