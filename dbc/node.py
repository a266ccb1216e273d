"""One base class for every process on the bus: :class:`Node` owns the bus, the Notifier and the cycle.

The plant (plant_emulator/node.py), the controller (controller/node.py), the recorder
(bench/recorder/recorder.py) and the test fault injector supply only what differs: class attributes
``role``, ``consumes`` (DBC message names decoded; ``None`` = all) and
``receive_buffer_bytes``; hooks ``on_raw``, ``on_frame``, ``main`` and ``result``. The base
provides ``send`` (strict encode, counter, CRC), ``send_raw``, ``start`` / ``stop`` / ``run`` /
``kill`` and ``report`` (frame counts by reason, merged with ``result()``); :func:`wait_until`
busy-waits to a wall-clock time [s]. One Bus per node (python-can allows one Notifier per bus).
``send`` raises on an out-of-range value; exceptions in listeners are caught and counted
(``listener_errors``): nothing a peer sends crashes a node. docs/bus.md "Nodes"."""

from __future__ import annotations

import os
import threading
import time
from collections import Counter

import can

from dbc.bus import BusConfig, grow_receive_buffer
from dbc.codec import Decoder, Encoder


class Node(can.Listener):
    role = "node"
    consumes: frozenset[str] | None = frozenset()
    receive_buffer_bytes: int | None = None  # None: the kernel's default receive queue

    def __init__(self, bus: BusConfig):
        self.bus_config = bus
        self.encoder = Encoder()
        self.decoder = Decoder(self.consumes)
        self.stopping = threading.Event()
        self.killed = False
        self.started = threading.Event()
        self.frames_sent = 0
        self.send_errors = 0
        self.listener_errors = 0
        self.extra_rejects: Counter[str] = Counter()
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._send_lock = threading.Lock()
        self.receive_buffer_granted: int | None = None

    # ---- life cycle ---------------------------------------------------------------------------
    def kernel_filters(self) -> list[dict] | None:
        """SocketCAN receive filters for the consumed frame IDs (None: receive everything).

        Only on SocketCAN, where the kernel applies them; elsewhere python-can would filter in
        software and hide foreign frames from the decoder's reject counters.
        """
        if self.consumes is None or self.bus_config.interface != "socketcan":
            return None
        return [{"can_id": fid, "can_mask": 0x7FF, "extended": False}
                for fid in sorted(self.decoder.accepted_ids)]

    def start(self) -> None:
        filters = self.kernel_filters()
        self._bus = self.bus_config.open(**({"can_filters": filters} if filters else {}))
        if self.receive_buffer_bytes is not None:
            self.receive_buffer_granted = grow_receive_buffer(self._bus, self.receive_buffer_bytes)
        self._notifier = can.Notifier(self._bus, [self], timeout=0.05)

    def stop(self) -> None:
        """Stop the node (idempotent, from any thread); the bus closes once main() returns."""
        self.stopping.set()

    def kill(self) -> None:
        self.killed = True
        self.stop()

    def close(self) -> None:
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def run(self) -> dict:
        """start(), main(), close(); returns report()."""
        self.start()
        self.started.set()
        try:
            self.main()
        finally:
            self.stopping.set()
            self.close()
        return self.report()

    def main(self) -> None:
        self.stopping.wait()

    # ---- frames --------------------------------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:  # can.Listener API
        if self.killed:
            return  # killed (fault injection): hears nothing more, like a SIGKILLed process
        try:
            self.on_raw(msg)
            decoded = self.decoder.decode(msg)
            if decoded is not None:
                self.on_frame(decoded[0], decoded[1], msg)
        except Exception:  # noqa: BLE001 - a peer must never crash a node
            self.listener_errors += 1

    def on_error(self, exc: Exception) -> bool:  # can.Listener API: True keeps the Notifier alive
        self.listener_errors += 1
        time.sleep(0.001)  # a failing bus.recv() must not spin the CPU
        return not self.stopping.is_set()

    def on_raw(self, msg: can.Message) -> None:
        pass

    def on_frame(self, name: str, signals: dict, msg: can.Message) -> None:
        pass

    def send(self, name: str, values: dict) -> None:
        self.send_raw(self.encoder.encode(name, values))

    def send_raw(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            return
        try:
            with self._send_lock:
                bus.send(msg)
            self.frames_sent += 1
        except can.CanError:
            self.send_errors += 1

    # ---- reporting -----------------------------------------------------------------------------
    def reject(self, reason: str) -> None:
        """Count a frame that passed the codec but the node refused (e.g. ``stale_tick``)."""
        self.extra_rejects[reason] += 1

    def result(self) -> dict:
        return {}

    def report(self) -> dict:
        by_reason = Counter(self.decoder.rejects)
        by_reason.update(self.extra_rejects)
        return {
            "role": self.role,
            "frames_sent": self.frames_sent,
            "frames_received": self.decoder.received,
            "frames_rejected": sum(by_reason.values()),
            "frames_rejected_by_reason": dict(by_reason),
            "listener_errors": self.listener_errors,
            "send_errors": self.send_errors,
            **self.result(),
        }


def wait_until(t_wall: float) -> None:
    """Busy-wait until perf_counter() >= t_wall, yielding the CPU on every turn.

    ``os.sched_yield`` releases the GIL and lets every runnable thread of the CPU run, so the
    other nodes are not held up. Decision: no sleep at all. On this project's virtual machines a
    sleeping thread wakes late when its idle vCPU has been halted (an 8 ms ``time.sleep``
    overshoots by 0.19 ms median, 10 ms at the 99th percentile, 42 ms max); a realtime plant that
    sleeps between periods missed 2-4x more deadlines than one that yields (60 s runs in
    docs/performance.md). The cost: one busy core for the duration of a realtime run.
    """
    clock, yield_cpu = time.perf_counter, os.sched_yield
    while clock() < t_wall:
        yield_cpu()
