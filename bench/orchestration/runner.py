"""One bus run (:func:`run_bench`), its nodes as threads or processes (docs/cli.md).

The bus is opened and closed once first (probe.py). The supervisor starts the controller and the
recorder, then the plant; the run ends when the wind ends (the plant reports DONE) or on Ctrl-C
(or SIGTERM, which bench/cli.py turns into the same KeyboardInterrupt). Nodes are threads of this
process on `virtual` (threads.py), separate OS processes on any other interface (processes.py).
The run itself and its --json object: result.py.
"""

from __future__ import annotations

from collections.abc import Callable

from bench.orchestration.processes import ProcessSupervisor
from bench.orchestration.result import supervise
from bench.orchestration.spec import BenchSpec, Fault
from bench.orchestration.threads import ThreadSupervisor
from dbc.bus import BusConfig


def run_bench(spec: BenchSpec, bus: BusConfig, faults: list[Fault] | None = None,
              log: str | None = None, nodes: str = "auto",
              tick_hook: Callable[[int], None] | None = None, scenario=None) -> dict:
    """One bus run; returns the --json object (metrics of `bench simulate` + bus figures).

    ``nodes``: auto | threads | processes (dbc.bus.BusConfig.node_threads). ``scenario``:
    nodes.run_scenario(spec) when the caller has built it already (thread nodes use it instead
    of sampling the wind again).

    ``tick_hook(k)`` is called at the start of every plant tick k (10 ms simulated): inside the
    plant node with threads, from a PlantStatus listener in this process with processes.
    """
    supervisor = ThreadSupervisor if bus.node_threads(nodes) else ProcessSupervisor
    return supervise(supervisor, spec, bus, faults, log, tick_hook, scenario)
