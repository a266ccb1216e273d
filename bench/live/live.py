"""Watch a running bench live: a Foxglove WebSocket server fed by a listener node (docs/live.md).

:func:`live_view` starts foxglove-sdk's WebSocket server (:class:`LiveServer`) and a
:class:`LiveNode` on the bus for as long as a bus run lasts (`bench run --live`, `bench soak
--live`) or all of `bench field --live`'s rounds. The node only listens: it sends nothing and
installs no kernel filter. Channels: ``/can/<MessageName>`` (the recorder's topics, schemas and
decoding, ``log_time`` the receive time [ns]), at most ``rate_hz`` messages per second per
channel (wall clock), the latest of each round; ``/live/derived`` (P* vs P_elec [W], lambda,
omega vs omega* [rad/s], efficiency so far), one sample every :func:`derived_every_ticks` ticks
of simulated time. A slow or stalled client never slows the bench; an address the server cannot
listen on raises SpecError. Rates, clients, the protocol name and measured cost: docs/live.md."""

from __future__ import annotations

import json
import logging
import math
import re
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import can
import foxglove
from foxglove import Channel, Context, Schema

from bench.live.live_address import url
from dbc.bus import BusConfig, drain, grow_receive_buffer, received
from dbc.database import database
from dbc.errors import SpecError
from dbc.mcap_format import DecodeFailure, FrameDecoder, message_schema, timestamp_ns, topic_for
from dbc.node import Node
from dbc.ticks import at_or_before
from plant_emulator.params import LAMBDA_STAR, PlantParams, p_star_w

RATE_HZ = 20.0  # messages per second per channel, wall clock (docs/live.md)
BACKLOG = 1024  # messages queued per client before the SDK drops the oldest (its default)
STOP_WAIT_S = 2.0  # how long close() waits for the SDK's server to stop [s]
TOPIC_DERIVED = "/live/derived"
DERIVED_SCHEMA_NAME = "bench.LiveDerived"
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode


# ---- the channels -------------------------------------------------------------------------------

def derived_schema() -> dict[str, Any]:
    """JSON schema of ``/live/derived``: one sample of the derived figures."""
    def number(description: str) -> dict[str, str]:
        return {"type": "number", "description": description}

    props = {
        "run": {"type": "integer", "minimum": 1,
                "description": "bus run of the sample, from 1 (bench field: one per round)"},
        "tick": {"type": "integer", "minimum": 0, "description": "control tick of the sample"},
        "t_s": number("simulated time, tick * 10 ms [s]"),
        "U_w": number("measured wind speed [m/s]"),
        "omega_r": number("measured rotor speed [rad/s]"),
        "omega_star": number("optimal rotor speed lambda* U_w / r_r, nominal model [rad/s]"),
        "lambda": number("tip-speed ratio omega_r r_r / max(U_w, 0.1 m/s) [-]"),
        "lambda_star": number("optimal tip-speed ratio of the nominal model [-]"),
        "P_star_W": number("ideal power rho C_p* r_r l_b U_w^3 [W]"),
        "P_elec_W": number("measured load power V_L I_L [W]"),
        "E_star_J": number("integral of P_star_W over this run's samples so far [J]"),
        "E_elec_J": number("integral of P_elec_W over this run's samples so far [J]"),
        "efficiency_elec": number("E_elec_J / E_star_J of this run so far (0 before any wind) "
                                  "[-]"),
    }
    return {"title": DERIVED_SCHEMA_NAME, "type": "object", "properties": props,
            "required": list(props), "additionalProperties": False,
            "description": "Derived from sampled PlantMeasA/B pairs of one tick (bench/live/live.py); "
                           "trapezoids over the ticks between samples; sensor readings, so "
                           "efficiency_elec estimates the run's figure"}


def _schema(name: str, schema: dict[str, Any]) -> Schema:
    return Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())


class LiveServer:
    """foxglove-sdk's WebSocket server with a context of its own and one channel per DBC message
    (topics and schemas of :mod:`dbc.mcap_format`) plus ``/live/derived``."""

    def __init__(self, host: str, port: int, backlog: int = BACKLOG):
        # the SDK logs through Python logging (a client's failed handshake, a dropped client):
        # nothing a bench user acts on, so it stays off the terminal
        logging.getLogger("foxglove").setLevel(logging.CRITICAL)
        self.context = Context()
        try:
            self.server = foxglove.start_server(name="vawt-hil-bench", host=host, port=port,
                                                context=self.context,
                                                message_backlog_size=backlog)
        except RuntimeError as exc:  # FoxgloveError: Failed to bind port: <reason> (os error N)
            why = re.sub(r"\s*\(os error \d+\)$", "", str(exc).split("Failed to bind port:")[-1])
            raise SpecError(f"--live {host}:{port}: cannot listen there: "
                            f"{why.strip().lower()}") from None
        self.port: int = self.server.port
        self.channels: dict[str, Channel] = {
            m.name: Channel(topic_for(m.name), schema=_schema(m.name, message_schema(m)),
                            message_encoding="json", context=self.context)
            for m in database().messages}
        self.derived = Channel(TOPIC_DERIVED, schema=_schema(DERIVED_SCHEMA_NAME, derived_schema()),
                               message_encoding="json", context=self.context)

    def close(self) -> None:
        """Close the channels and stop the server. foxglove-sdk's stop() waits for every client
        connection to shut down, and a stalled client's never does (it blocked for good here,
        with a client that had stopped reading): stop() runs in a daemon thread, waited for
        ``STOP_WAIT_S``; past that the bench goes on and the stalled connection goes with the
        process."""
        for ch in (*self.channels.values(), self.derived):
            ch.close()
        stopper = threading.Thread(target=self.server.stop, name="bench-live-stop", daemon=True)
        stopper.start()
        stopper.join(STOP_WAIT_S)


# ---- the node -----------------------------------------------------------------------------------

def derived_every_ticks(rate_hz: float, dt_s: float) -> int:
    """Ticks between two ``/live/derived`` samples: the smallest power of two whose span is at
    least 1 / ``rate_hz`` of simulated time (a power of two divides the 16-bit tick's wrap)."""
    ticks = 1
    while ticks * dt_s * rate_hz < 1.0 - 1e-9:
        ticks *= 2
    return ticks


def _tick16_reader(signal) -> tuple[int, int]:
    """(shift, mask) that read a little-endian unsigned DBC signal from a frame's bytes as an
    integer, from the signal's own definition (cantools)."""
    if signal.byte_order != "little_endian" or signal.is_signed or signal.scale != 1:
        raise ValueError(f"{signal.name}: expected a little-endian unsigned raw counter")
    return signal.start, (1 << signal.length) - 1


class LiveNode(Node):
    """Listens to every frame and publishes, ``rate_hz`` times a second (wall clock), the latest
    frame of each DBC message heard since the last round, plus the derived samples of the
    sampled ticks (every ``every_ticks``-th) heard since then."""

    role = "live"
    consumes = None  # every frame: no kernel filter
    receive_buffer_bytes = 2 * 1024 * 1024  # SocketCAN: ~2500 frames queued between two rounds

    def __init__(self, bus: BusConfig, server: LiveServer, rate_hz: float = RATE_HZ):
        super().__init__(bus)
        self.server = server
        self.period_s = 1.0 / rate_hz
        self.frames = FrameDecoder(database())
        self._id_a = database().get_message_by_name("PlantMeasA").frame_id
        self._id_b = database().get_message_by_name("PlantMeasB").frame_id
        self._id_status = database().get_message_by_name("PlantStatus").frame_id
        # (receive timestamp [s], Message) as drain() gives them: the latest of each frame id,
        # and the PlantMeasA/B pairs of the sampled ticks since the last round
        self._latest: dict[tuple[int, bool], tuple[float, can.Message]] = {}
        self._pairs: list[tuple[tuple[float, can.Message] | None, tuple[float, can.Message]]] = []
        plant = PlantParams()
        self.r_r_m, self.u_floor_m_s = plant.r_r_m, plant.u_floor_m_s
        self.dt_s = plant.dt_control_s
        self.every_ticks = derived_every_ticks(rate_hz, self.dt_s)
        self._tick_shift, self._tick_mask = _tick16_reader(
            database().get_message_by_name("PlantMeasB").get_signal_by_name("MeasB_Tick16"))
        self.p_star_coeff = float(p_star_w(1.0))  # P* = coeff * U^3 [W / (m/s)^3]
        self.status_tick: int | None = None
        self._last: tuple[int, float, float] | None = None  # tick, P*, P_elec of the last sample
        self.e_star_j = self.e_elec_j = 0.0
        self.run_index = 1  # bus runs seen: the tick going back means the next run began
        self.published = 0
        self.derived_published = 0
        self.rounds = 0
        self.max_round_ms = 0.0
        self.decode_failures = 0
        self.cpu_s = 0.0  # CPU time of this node's thread [s] (not the SDK's own threads)

    def start(self) -> None:
        """Open the bus without a Notifier, as a tap (no copy of every frame on the virtual bus):
        main() drains it in rounds."""
        self._bus = self.bus_config.open(tap=True)
        self.receive_buffer_granted = grow_receive_buffer(self._bus, self.receive_buffer_bytes)

    def main(self) -> None:
        cpu0 = time.thread_time()
        next_round = time.monotonic()
        while not self.stopping.is_set():
            next_round += self.period_s
            self.stopping.wait(max(0.0, next_round - time.monotonic()))
            next_round = max(next_round, time.monotonic())  # behind: no burst of rounds
            self._round()
        self._round()  # the last frames of the run
        self.cpu_s = time.thread_time() - cpu0

    def _round(self) -> None:
        t0 = time.perf_counter()
        self._drain()
        self._publish()
        self.rounds += 1
        self.max_round_ms = max(self.max_round_ms, (time.perf_counter() - t0) * 1e3)

    def _drain(self) -> None:
        """Every queued frame: keep the latest per ID, and the PlantMeasA/B pair of every
        ``every_ticks``-th tick (the plant sends A then B each tick)."""
        latest, id_a, id_b = self._latest, self._id_a, self._id_b
        shift, mask, every = self._tick_shift, self._tick_mask, self.every_ticks
        frames = drain(self._bus)
        for entry in frames:
            msg = entry[1]
            key = (msg.arbitration_id, msg.is_extended_id)
            if (key[0] == id_b and not key[1] and len(msg.data) == 8
                    and (int.from_bytes(msg.data, "little") >> shift & mask) % every == 0):
                self._pairs.append((latest.get((id_a, False)), entry))
            latest[key] = entry
        self.decoder.received += len(frames)

    def _decode(self, msg: can.Message,
                only_if_watched: bool = False) -> tuple[str, dict[str, Any]] | None:
        """(message name, record) of a DBC frame that passes the recorder's rule; None for an
        unknown ID (raw only, as in the log), a failure, or, with ``only_if_watched``, a
        channel no client subscribes to."""
        message = self.frames.message_for(msg)
        if message is None or (only_if_watched
                               and not self.server.channels[message.name].has_sinks()):
            return None
        try:
            return message.name, self.frames.decode(message, msg)
        except DecodeFailure:
            self.decode_failures += 1
            return None

    def _publish(self) -> None:
        latest, self._latest = self._latest, {}
        channel = self.bus_config.channel
        run_done = False
        for timestamp, sent in latest.values():
            msg = received(timestamp, sent, channel)  # a copy of the few frames published
            # PlantStatus always: the derived samples need its tick
            decoded = self._decode(msg, only_if_watched=msg.arbitration_id != self._id_status)
            if decoded is None:
                continue
            name, record = decoded
            if name == "PlantStatus":
                self.status_tick = record["Tick"]
                run_done = record["PlantMode"] in ("DONE", "STOPPED")
            self.server.channels[name].log(_JSON(record).encode(), log_time=timestamp_ns(msg))
            self.published += 1
        pairs, self._pairs = self._pairs, []
        for pair in pairs:
            if pair[0] is not None:
                self._publish_derived(*(received(ts, m, channel) for ts, m in pair))
        if run_done:  # after a run's end, the next run's ticks start at 0
            self.status_tick = None

    def _publish_derived(self, msg_a: can.Message, msg_b: can.Message) -> None:
        a, b = self._decode(msg_a), self._decode(msg_b)
        if a is None or b is None or a[1]["MeasA_Tick16"] != b[1]["MeasB_Tick16"]:
            return
        a, b = a[1], b[1]
        tick16 = a["MeasA_Tick16"]
        # the latest PlantStatus is of this round's last tick, of the tick before it (its status
        # not heard yet) or of the tick after it (the DONE after the last tick): the pair's full
        # tick is the last at or before status + 1 with these low 16 bits
        tick = (tick16 if self.status_tick is None
                else int(at_or_before(self.status_tick + 1, tick16)))
        u, w = a["U_w"], a["Omega_r"]
        p_star, p_elec = self.p_star_coeff * u**3, b["V_L"] * b["I_L"]
        if self._last is not None and tick < self._last[0]:
            # the tick went back: the next run on this bus began (bench field's next round)
            self._last, self.e_star_j, self.e_elec_j = None, 0.0, 0.0
            self.run_index += 1
        if self._last is not None and tick > self._last[0]:
            dt = (tick - self._last[0]) * self.dt_s
            self.e_star_j += 0.5 * (p_star + self._last[1]) * dt
            self.e_elec_j += 0.5 * (p_elec + self._last[2]) * dt
        if self._last is None or tick > self._last[0]:
            self._last = (tick, p_star, p_elec)
        sample = {
            "run": self.run_index, "tick": tick, "t_s": tick * self.dt_s, "U_w": u, "omega_r": w,
            "omega_star": LAMBDA_STAR * u / self.r_r_m,
            "lambda": w * self.r_r_m / max(u, self.u_floor_m_s), "lambda_star": LAMBDA_STAR,
            "P_star_W": p_star, "P_elec_W": p_elec, "E_star_J": self.e_star_j,
            "E_elec_J": self.e_elec_j,
            "efficiency_elec": self.e_elec_j / self.e_star_j if self.e_star_j > 0 else 0.0,
        }
        if all(math.isfinite(v) for v in sample.values()):
            self.server.derived.log(_JSON(sample).encode(), log_time=timestamp_ns(msg_b))
            self.published += 1
            self.derived_published += 1

    def result(self) -> dict:
        return {"port": self.server.port, "rate_hz": 1.0 / self.period_s,
                "derived_every_ticks": self.every_ticks, "runs": self.run_index,
                "messages_published": self.published,
                "derived_published": self.derived_published, "rounds": self.rounds,
                "max_round_ms": round(self.max_round_ms, 3), "cpu_s": round(self.cpu_s, 3),
                "decode_failures": self.decode_failures,
                "receive_buffer_bytes": self.receive_buffer_granted}


@contextmanager
def live_view(bus: BusConfig, host: str, port: int, rate_hz: float = RATE_HZ,
              backlog: int = BACKLOG) -> Iterator[LiveNode]:
    """The WebSocket server on ``host:port`` and a :class:`LiveNode` on ``bus`` (a thread of this
    process), for the duration of the ``with`` block (a bus run started inside it). SpecError
    (one line) when the server cannot listen there (port in use, address not on this machine).
    ``rate_hz``: messages per second per channel; ``backlog``: messages queued per client."""
    server = LiveServer(host, port, backlog)
    node = LiveNode(bus, server, rate_hz)

    def target() -> None:
        try:
            node.run()
        finally:
            node.started.set()  # a node that failed to open its bus: the with block goes on

    thread = threading.Thread(target=target, name="bench-live", daemon=True)
    try:
        thread.start()
        node.started.wait(10.0)
        yield node
    finally:
        node.stop()
        thread.join(10.0)
        server.close()


@contextmanager
def announced_live_view(bus: BusConfig, address: tuple[str, int], verb: str) -> Iterator[LiveNode]:
    """:func:`live_view` on ``address`` (host, port), with a notice line on stderr."""
    with live_view(bus, *address) as node:
        sys.stderr.write(f"bench {verb}: live view on {url(*address)} (Foxglove: open "
                         f"connection, Foxglove WebSocket; layout docs/foxglove-layout.json)\n")
        yield node
