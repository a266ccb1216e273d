"""``python -m bench.recorder.recorder_child --node recorder``: the recorder as its own OS
process (protocol: bench/orchestration/protocol.py). Imports no numba, plant or controller."""

from __future__ import annotations

import sys

from bench.orchestration.protocol import node_role, serve
from bench.recorder.recorder_node import make_recorder_node


def main(argv: list[str]) -> int:
    node_role(argv, ("recorder",), "bench.recorder.recorder_child")
    return serve(lambda conf, bus: make_recorder_node(bus, conf["log"], conf["metadata"]))


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
