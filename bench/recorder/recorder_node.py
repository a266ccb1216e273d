"""The recorder as a bench node: bench/recorder/recorder.py's McapRecorder behind a :class:`dbc.node.Node`.

Light on purpose (no numba, no plant or controller): the recorder process imports only this
module and bench/orchestration/protocol.py.
"""

from __future__ import annotations

import time

from bench.recorder.recorder import RECEIVE_BUFFER_BYTES, McapRecorder, RecorderListener
from dbc.bus import BusConfig
from dbc.database import database
from dbc.node import Node


class RecorderNode(Node):
    """Every raw frame + decoded channels into an MCAP file (rotated parts in ``result()``)."""

    role = "recorder"
    receive_buffer_bytes = RECEIVE_BUFFER_BYTES
    drain_limit_s = 120.0  # wall time close() may spend on frames queued before it was called

    def __init__(self, bus: BusConfig, path: str, metadata: dict):
        super().__init__(bus)
        self.recorder = McapRecorder(path, database(), metadata, flush_seconds=1.0)
        self.listener = RecorderListener(self.recorder)  # a full disk never stops the bench
        self.max_lag_s = 0.0  # how far behind the bus the recorder fell (wall clock - frame stamp)
        self.frames_drained = 0

    def on_message_received(self, msg):  # records everything; validates nothing
        self.decoder.received += 1
        if msg.timestamp > 0:  # interfaces without host timestamps leave 0
            self.max_lag_s = max(self.max_lag_s, time.time() - msg.timestamp)
        self.listener.on_message_received(msg)

    def close(self):
        """Record every frame still queued on the socket that arrived before close() (a recorder
        that fell behind), within drain_limit_s of wall time; then close the bus and finish the
        MCAP. Frames stamped later are traffic after the run (a live bus never falls silent)."""
        closing_at = time.time()
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        deadline = time.monotonic() + self.drain_limit_s
        while self._bus is not None and time.monotonic() < deadline:
            msg = self._bus.recv(timeout=0.05)
            if msg is None or msg.timestamp > closing_at:
                break
            self.frames_drained += 1
            self.on_message_received(msg)
        super().close()
        self.recorder.close()

    def result(self):
        return {"files": [str(f) for f in self.recorder.files],
                "recorder_stats": self.recorder.stats.as_dict(),
                "write_errors": self.recorder.stats.write_errors,
                "receive_buffer_bytes": self.receive_buffer_granted,
                "max_lag_s": round(self.max_lag_s, 4), "frames_drained": self.frames_drained}


def make_recorder_node(bus: BusConfig, path: str, metadata: dict) -> RecorderNode:
    """A Node around bench/recorder/recorder.py's McapRecorder (every raw frame + decoded channels)."""
    return RecorderNode(bus, path, metadata)
