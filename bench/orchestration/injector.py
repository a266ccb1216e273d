"""The bus run's helper nodes in the supervisor's own process: the fault injector and the tick
watcher. Light (dbc only), so the process supervisor loads no plant or controller code."""

from __future__ import annotations

import random
from collections import Counter
from collections.abc import Callable

import can

from bench.orchestration.spec import Fault
from dbc.bus import BusConfig
from dbc.node import Node
from dbc.paramblock import param_block_frames


class Injector(Node):
    """A node that injects faults when the plant reaches a tick.

    ``supervisor`` (a thread or process supervisor) carries out kill_controller and
    restart_controller; every other action is a frame this node sends.
    """

    role = "injector"
    consumes = frozenset({"PlantStatus"})

    def __init__(self, bus: BusConfig, faults: list[Fault], supervisor):
        super().__init__(bus)
        self.supervisor = supervisor
        self.plan: dict[int, list[Fault]] = {}
        for f in faults:
            self.plan.setdefault(f.tick, []).append(f)
        self.last_cmd: can.Message | None = None
        self.last_meas: can.Message | None = None
        self.injected: Counter[str] = Counter()
        self.rng = random.Random(1)
        self.cmd_id = self.encoder.frame_id("CtrlCommand")
        self.meas_id = self.encoder.frame_id("PlantMeasA")

    def kernel_filters(self):
        return None  # on_raw copies commands and measurements: hear every frame

    def on_raw(self, msg):
        if msg.arbitration_id == self.cmd_id and not msg.is_extended_id:
            self.last_cmd = msg
        elif msg.arbitration_id == self.meas_id and not msg.is_extended_id:
            self.last_meas = msg

    def on_frame(self, name, s, msg):
        for f in self.plan.pop(s["Tick"], ()):
            for _ in range(f.count):
                self._inject(f.action, s["Tick"], f.payload)
            self.injected[f.action] += f.count

    def _copy(self, msg, data=None, **kw):
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                           data=bytes(msg.data if data is None else data), **kw)

    def _inject(self, action, tick, payload):
        if action == "param_block":
            version, theta, crc = payload
            for frame in param_block_frames(self.encoder, version, theta, crc=crc):
                self.send_raw(frame)
        elif action == "kill_controller":
            self.supervisor.kill_controller()
        elif action == "restart_controller":
            self.supervisor.restart_controller()
        elif action == "corrupt_crc" and self.last_cmd is not None:
            d = bytearray(self.last_cmd.data)
            d[2] ^= 0x5A
            self.send_raw(self._copy(self.last_cmd, d))
        elif action == "corrupt_meas" and self.last_meas is not None:
            d = bytearray(self.last_meas.data)
            d[3] ^= 0x11
            self.send_raw(self._copy(self.last_meas, d))
        elif action == "bad_dlc" and self.last_cmd is not None:
            self.send_raw(self._copy(self.last_cmd, bytes(self.last_cmd.data)[:7]))
        elif action == "unknown_id":
            self.send_raw(can.Message(arbitration_id=0x7E5, is_extended_id=False,
                                      data=bytes(self.rng.randrange(256) for _ in range(8))))
        elif action == "out_of_range":
            self.send_raw(self.encoder.encode(
                "CtrlCommand", {"I_L_ref": 31.5, "TickEcho": tick}, strict=False))
        elif action == "replay" and self.last_cmd is not None:
            self.send_raw(self._copy(self.last_cmd))
        elif action == "flood":
            self.send(
                "CtrlCommand", {"I_L_ref": self.rng.randrange(0, 10001) * 0.001,
                                "TickEcho": self.rng.randrange(0, max(tick, 1))})

    def result(self):
        return {"injected": dict(self.injected)}


class TickWatcher(Node):
    """Calls ``tick_hook(k)`` for every PlantStatus it hears (from its Notifier thread)."""

    role = "tick_watcher"
    consumes = frozenset({"PlantStatus"})

    def __init__(self, bus: BusConfig, tick_hook: Callable[[int], None]):
        self.tick_hook = tick_hook
        super().__init__(bus)

    def on_frame(self, name, s, msg):
        self.tick_hook(s["Tick"])


def make_tick_watcher(bus: BusConfig, tick_hook: Callable[[int], None]) -> TickWatcher:
    """A node that calls ``tick_hook(k)`` for every PlantStatus it hears: the tick hook of a plant
    that runs in another process (called from this node's Notifier thread)."""
    return TickWatcher(bus, tick_hook)
