"""``python -m bench.orchestration.child --node plant|controller``: the plant or the controller
as its own OS process (protocol: bench/orchestration/protocol.py)."""

from __future__ import annotations

import sys

from bench.orchestration.nodes import make_controller_node, make_plant_node
from bench.orchestration.protocol import node_role, serve
from bench.orchestration.spec import BenchSpec

ROLES = ("plant", "controller")


def main(argv: list[str]) -> int:
    role = node_role(argv, ROLES, "bench.orchestration.child")
    make = make_plant_node if role == "plant" else make_controller_node
    return serve(lambda conf, bus: make(BenchSpec(**conf["spec"]), bus))


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
