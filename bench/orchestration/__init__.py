"""`bench run` as a library: one bus run of the plant, the controller and the recorder as nodes.

spec.py           :class:`~bench.orchestration.spec.BenchSpec` (one run's inputs) and
                  :class:`~bench.orchestration.spec.Fault` (fault injection at a plant tick).
nodes.py          the plant and controller node factories and the run's scenario (the wind).
injector.py       the fault injector and the tick watcher (a plant tick hook heard on the bus).
recorder_node.py  the recorder as a node (bench/recorder.py's McapRecorder).
probe.py          the bus opened and closed once before any node starts (one line if it cannot).
threads.py        every node as a thread of this process on one CPU (python-can's `virtual` bus).
processes.py      every node as its own OS process (SocketCAN or a real adapter).
protocol.py       the pipe protocol between the process supervisor and its node processes.
child.py          ``python -m bench.orchestration.child --node plant|controller``.
recorder_child.py ``python -m bench.orchestration.recorder_child --node recorder``.
result.py         :func:`~bench.orchestration.result.supervise`: one run under a given
                  supervisor, and its --json object (docs/cli.md).
runner.py         :func:`~bench.orchestration.runner.run_bench`: one run, threads or processes.

This package's __init__ imports none of its modules, and the recorder process has an entry module
of its own: it loads only protocol.py and recorder_node.py (no numba, plant or controller). With
node processes, `bench run` itself loads only result.py, processes.py, injector.py and dbc (no
numba, scipy, plant or controller): 1.5 s of imports here instead of 4 to 6.
Measured here, the imports of a node process: 0.5 s for the recorder, 3 to 4 s for the plant or
the controller (importing numba alone takes about a minute under qemu TCG, bench/vcan.py).
"""
