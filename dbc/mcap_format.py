"""The MCAP log format of the bench (docs/bus.md "MCAP logs"): topics, JSON schemas from the DBC,
the raw-frame record, the decoded channels' validation, and the names of rotated files.

``/can/raw`` holds every frame received (:func:`raw_record`, schema ``bench.CanFrame``);
``/can/<MessageName>`` (:func:`topic_for`) the frames that pass :mod:`dbc.frames`'s rule,
decoded under a schema generated from the DBC (:func:`message_schema`, units as descriptions)
by :class:`FrameDecoder`, which raises :class:`DecodeFailure` for any other frame. Times are the
frame's python-can timestamp in integer ns (:func:`timestamp_ns`). Rotated files:
``run.mcap``, ``run-001.mcap``, ... (:func:`rotated_path`, :func:`rotated_files`). The writer is
bench/recorder/recorder.py, the reader :mod:`dbc.mcap_reader`."""

from __future__ import annotations

import base64
import math
import os
import re
from pathlib import Path
from typing import Any

import can
import cantools

from dbc.database import value_table_kind
from dbc.frames import BAD_DLC, OUT_OF_RANGE, in_range, length_ok, limits

TOPIC_RAW = "/can/raw"
TOPIC_PREFIX = "/can/"
RAW_SCHEMA_NAME = "bench.CanFrame"
MAGIC = b"\x89MCAP0\r\n"  # the first and last bytes of an MCAP file


def topic_for(message_name: str) -> str:
    """The MCAP topic of one DBC message's decoded channel."""
    return TOPIC_PREFIX + message_name


def rotated_path(path: str | Path, index: int) -> Path:
    """File ``index`` of a rotated set: 0 -> run.mcap, 1 -> run-001.mcap, 2 -> run-002.mcap ..."""
    path = Path(path)
    if index == 0:
        return path
    return path.with_name(f"{path.stem}-{index:03d}{path.suffix}")


def rotated_files(path: str | Path) -> list[Path]:
    """The files of a rotated set that exist, in order (run.mcap, run-001.mcap, ...)."""
    path = Path(path)
    pattern = re.compile(re.escape(path.stem) + r"-(\d{3,})" + re.escape(path.suffix) + "$")
    numbered = sorted(
        (int(m.group(1)), p) for p in path.parent.glob(f"{path.stem}-*{path.suffix}")
        if (m := pattern.match(p.name))
    )
    # os.path.exists: False for a name the system refuses (too long), which its reader then names
    return ([path] if os.path.exists(path) else []) + [p for _, p in numbered]


# --------------------------------------------------------------------------------------------------
# JSON schemas generated from the DBC

def _is_integral(x: float) -> bool:
    return float(x).is_integer()


def signal_json_type(signal: cantools.database.can.Signal) -> str | list[str]:
    """JSON type of a decoded signal: string for choices of a ``Names`` table (a raw value without
    a choice name stays an integer; ``Numbers`` and ``Bits`` tables stay numbers,
    :func:`dbc.database.value_table_kind`), integer when raw, scale and offset are integers,
    number otherwise (null allowed for IEEE floats, whose NaN/inf JSON cannot carry)."""
    if value_table_kind(signal) == "Names":
        return ["string", "integer"]
    if signal.is_float:
        return ["number", "null"]
    if _is_integral(signal.scale) and _is_integral(signal.offset):
        return "integer"
    return "number"


def signal_schema(signal: cantools.database.can.Signal) -> dict[str, Any]:
    """JSON schema of one signal: type, description (comment and unit), minimum/maximum, choices
    (``bits`` for a table of bit masks)."""
    prop: dict[str, Any] = {"type": signal_json_type(signal)}
    description = (signal.comment or "").strip()
    if signal.unit:
        description = f"{description} [{signal.unit}]".strip()
    if description:
        prop["description"] = description
    if signal.unit:
        prop["unit"] = signal.unit  # annotation, ignored by validators; handy for plot axes
    if signal.minimum is not None:
        prop["minimum"] = signal.minimum
    if signal.maximum is not None:
        prop["maximum"] = signal.maximum
    if signal.choices:  # annotation
        key = "bits" if value_table_kind(signal) == "Bits" else "choices"
        prop[key] = {str(int(k)): str(v) for k, v in signal.choices.items()}
    return prop


def message_schema(message: cantools.database.can.Message) -> dict[str, Any]:
    """JSON schema of one DBC message's decoded signals. Multiplexed signals are optional (cantools
    decodes only those of the active multiplexer value); every other signal is required."""
    kind = "extended" if message.is_extended_frame else "standard"
    description = f"CAN {kind} frame 0x{message.frame_id:X}, {message.length} bytes"
    if message.cycle_time:
        description += f", every {message.cycle_time} ms"
    if message.comment:
        description = f"{message.comment.strip()} ({description})"
    return {
        "title": message.name,
        "description": description,
        "type": "object",
        "properties": {s.name: signal_schema(s) for s in message.signals},
        "required": [s.name for s in message.signals if not s.multiplexer_ids],
        "additionalProperties": False,
    }


def raw_frame_schema() -> dict[str, Any]:
    """JSON schema of the raw-frame channel."""
    boolean = {"type": "boolean"}
    return {
        "title": RAW_SCHEMA_NAME,
        "description": "One CAN frame as received by python-can",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "description": "receive time (python-can Message.timestamp)",
                "properties": {"sec": {"type": "integer", "minimum": 0},
                               "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
                "required": ["sec", "nsec"],
            },
            "id": {"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF,
                   "description": "arbitration id"},
            "is_extended": boolean,
            "dlc": {"type": "integer", "minimum": 0, "maximum": 64},
            "data": {"type": "string", "contentEncoding": "base64", "description": "payload bytes"},
            "is_error_frame": boolean,
            "is_remote": boolean,
            "is_fd": boolean,
            "is_rx": boolean,
            "channel": {"type": ["string", "null"], "description": "python-can bus channel"},
        },
        "required": ["timestamp", "id", "is_extended", "dlc", "data", "is_error_frame", "is_remote",
                     "is_fd", "is_rx", "channel"],
        "additionalProperties": False,
    }


# --------------------------------------------------------------------------------------------------
# frames -> JSON records

def timestamp_ns(msg: can.Message) -> int:
    """python-can's float seconds as integer ns (MCAP times are uint64, so never below 0)."""
    return max(0, round(msg.timestamp * 1e9))


def raw_record(msg: can.Message, log_time_ns: int | None = None) -> dict[str, Any]:
    """The raw-channel JSON object of one frame."""
    ns = timestamp_ns(msg) if log_time_ns is None else log_time_ns
    return {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "id": msg.arbitration_id,
        "is_extended": bool(msg.is_extended_id),
        "dlc": msg.dlc,
        "data": base64.b64encode(bytes(msg.data)).decode("ascii"),
        "is_error_frame": bool(msg.is_error_frame),
        "is_remote": bool(msg.is_remote_frame),
        "is_fd": bool(msg.is_fd),
        "is_rx": bool(msg.is_rx),
        "channel": None if msg.channel is None else str(msg.channel),
    }


class DecodeFailure(Exception):
    """A frame of a known ID that does not give a decoded record; ``reason`` is a short key."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class FrameDecoder:
    """Decodes frames through a cantools database into JSON-ready dicts under the one validation
    rule of :mod:`dbc.frames` (exact length, cantools decode, DBC min/max with half a step of
    slack; a value within the slack is written onto its bound, so the schema's minimum/maximum
    hold exactly). Failures raise :class:`DecodeFailure` with the rule's reason, ``bad_dlc`` or
    ``out_of_range`` (a cantools decode error included)."""

    def __init__(self, db: cantools.database.Database):
        self.db = db
        self._by_id = {(m.frame_id, bool(m.is_extended_frame)): m for m in db.messages}
        self._plans = {m.name: self._plan(m) for m in db.messages}

    @staticmethod
    def _plan(message: cantools.database.can.Message):
        """Per signal: name, JSON type and its range rule (None: no DBC min/max)."""
        rule = {limit.signal: limit for limit in limits(message)}
        return [(s.name, signal_json_type(s), rule.get(s.name)) for s in message.signals]

    def message_for(self, msg: can.Message) -> cantools.database.can.Message | None:
        return self._by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))

    def decode(self, message: cantools.database.can.Message, msg: can.Message) -> dict[str, Any]:
        data = bytes(msg.data)
        if not length_ok(message, msg):
            raise DecodeFailure(BAD_DLC,
                                f"{message.name}: {len(data)} bytes, DBC says {message.length}")
        try:
            values = message.decode(data, decode_choices=True, scaling=True,
                                    allow_truncated=False, allow_excess=False)
        except Exception as exc:  # cantools raises DecodeError, ValueError, KeyError, ...
            raise DecodeFailure(OUT_OF_RANGE, f"{message.name}: {exc}") from exc
        out: dict[str, Any] = {}
        for name, kind, limit in self._plans[message.name]:
            if name not in values:
                continue  # a multiplexed signal of another multiplexer value
            v = values[name]
            if isinstance(v, cantools.database.namedsignalvalue.NamedSignalValue) and \
                    kind == ["string", "integer"]:
                number, shown = v.value, str(v.name)
            else:
                number = getattr(v, "value", v)  # a Numbers or Bits table's name: its number
                if kind == ["number", "null"]:
                    shown = float(number) if math.isfinite(number) else None
                elif kind == "integer" or kind == ["string", "integer"]:
                    shown = int(number)
                else:
                    shown = float(number)
            if limit is not None:
                if not in_range(number, limit):
                    raise DecodeFailure(OUT_OF_RANGE, f"{message.name}.{name} = {number}")
                if not isinstance(shown, str):  # within the slack: onto the bound
                    if shown < limit.minimum:
                        shown = type(shown)(limit.minimum)
                    elif shown > limit.maximum:
                        shown = type(shown)(limit.maximum)
            out[name] = shown
        return out
