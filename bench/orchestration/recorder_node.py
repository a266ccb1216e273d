"""The recorder as a bench node: bench/recorder.py's McapRecorder behind a :class:`dbc.node.Node`.

Light on purpose (no numba, no plant or controller): the recorder process imports only this
module and bench/orchestration/protocol.py.
"""

from __future__ import annotations

import time

from bench.recorder import McapRecorder, RecorderListener
from dbc.bus import BusConfig
from dbc.database import database
from dbc.node import Node


class RecorderNode(Node):
    """Every raw frame + decoded channels into an MCAP file (rotated parts in ``result()``)."""

    role = "recorder"

    def __init__(self, bus: BusConfig, path: str, metadata: dict):
        super().__init__(bus)
        self.recorder = McapRecorder(path, database(), metadata, flush_seconds=1.0)
        self.listener = RecorderListener(self.recorder)  # a full disk never stops the bench

    def on_message_received(self, msg):  # records everything; validates nothing
        self.decoder.received += 1
        self.listener.on_message_received(msg)

    def close(self, drain_s: float = 1.0):
        """Record what is still queued on the socket (a recorder that fell behind), for at
        most drain_s of wall time, then close the bus and finish the MCAP."""
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        deadline = time.monotonic() + drain_s
        while self._bus is not None and time.monotonic() < deadline:
            msg = self._bus.recv(timeout=0.05)
            if msg is None:
                break
            self.on_message_received(msg)
        super().close()
        self.recorder.close()

    def result(self):
        return {"files": [str(f) for f in self.recorder.files],
                "recorder_stats": self.recorder.stats.as_dict(),
                "write_errors": self.recorder.stats.write_errors}


def make_recorder_node(bus: BusConfig, path: str, metadata: dict) -> RecorderNode:
    """A Node around bench/recorder.py's McapRecorder (every raw frame + decoded channels)."""
    return RecorderNode(bus, path, metadata)
