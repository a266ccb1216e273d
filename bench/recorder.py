"""MCAP recorder: every CAN frame raw, plus one JSON channel per DBC message (../shared/spec/bus.md, Logs).

One file holds:

- ``/can/raw``: every frame as received, JSON under the schema ``bench.CanFrame`` (id, is_extended,
  dlc, data as base64 per Foxglove's convention, flags, bus channel, timestamp as {sec, nsec}).
- ``/can/<MessageName>``: one channel per message of the DBC, the signals decoded by cantools as JSON
  under a JSON schema generated from the DBC (types, units and comments as descriptions, min/max).
  Only frames that decode cleanly *and* whose values lie within the DBC's min/max land here, i.e.
  what a node would accept before its CRC and alive-counter checks; every other frame is raw only,
  and counted (``RecorderStats``).
- Metadata records ``bench`` (whatever the caller passes), ``recorder`` (settings, part number,
  DBC digest, library versions) and, in a file finished normally, ``recorder.stats``; the DBC itself
  as an attachment, so a log decodes without the source tree.

log_time and publish_time are the frame's python-can timestamp (seconds, float) in integer ns.
Files are chunked (a chunk ends at 1 MiB uncompressed or 1 s of log time, whichever comes first;
zstd) and indexed. The file is written unbuffered, so whatever chunk the writer has finished is in
the kernel at once: a recorder killed with SIGKILL leaves a file readable (bench.mcap_reader) up to
its last finished chunk, i.e. it loses at most about ``flush_seconds`` (1 s) of frames.

Rotation: ``run.mcap`` -> ``run-001.mcap`` -> ``run-002.mcap`` ..., each a complete MCAP file with its
own schemas, channels and metadata.
"""

from __future__ import annotations

import base64
import hashlib
import json
import logging
import math
import re
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

import can
import cantools
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

from bench import __version__

logger = logging.getLogger(__name__)

TOPIC_RAW = "/can/raw"
TOPIC_PREFIX = "/can/"
RAW_SCHEMA_NAME = "bench.CanFrame"
MIB = 1024 * 1024
_JSON = json.JSONEncoder(separators=(",", ":"), check_circular=False, allow_nan=False).encode

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                None: CompressionType.NONE, "": CompressionType.NONE}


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
    return ([path] if path.exists() else []) + [p for _, p in numbered]


# --------------------------------------------------------------------------------------------------
# JSON schemas generated from the DBC

def _is_integral(x: float) -> bool:
    return float(x).is_integer()


def signal_json_type(signal: cantools.database.can.Signal) -> str | list[str]:
    """JSON type of a decoded signal: string for choices (a raw value without a choice name stays an
    integer), integer when raw, scale and offset are integers, number otherwise (null allowed for
    IEEE floats, whose NaN/inf JSON cannot carry)."""
    if signal.choices:
        return ["string", "integer"]
    if signal.is_float:
        return ["number", "null"]
    if _is_integral(signal.scale) and _is_integral(signal.offset):
        return "integer"
    return "number"


def signal_schema(signal: cantools.database.can.Signal) -> dict[str, Any]:
    """JSON schema of one signal: type, description (comment and unit), minimum/maximum, choices."""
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
    if signal.choices:
        prop["choices"] = {str(int(k)): str(v) for k, v in signal.choices.items()}  # annotation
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
    """Decodes frames through a cantools database into JSON-ready dicts, strictly: the payload must
    be exactly the message's length, and every value must lie within the DBC's min/max."""

    def __init__(self, db: cantools.database.Database):
        self.db = db
        self._by_id = {(m.frame_id, bool(m.is_extended_frame)): m for m in db.messages}
        self._plans = {m.name: self._plan(m) for m in db.messages}

    @staticmethod
    def _plan(message: cantools.database.can.Message):
        """Per signal: name, JSON type, min, max, and the rounding slack of the range check
        (a scaled integer raw value such as 6000 * 0.01 may miss a decimal bound by an ulp)."""
        plan = []
        for s in message.signals:
            slack = 0.0 if s.is_float else abs(s.scale) * 1e-6
            plan.append((s.name, signal_json_type(s), s.minimum, s.maximum, slack))
        return plan

    def message_for(self, msg: can.Message) -> cantools.database.can.Message | None:
        return self._by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))

    def decode(self, message: cantools.database.can.Message, data: bytes) -> dict[str, Any]:
        if len(data) != message.length:
            raise DecodeFailure("dlc", f"{message.name}: {len(data)} bytes, DBC says {message.length}")
        try:
            values = message.decode(data, decode_choices=True, scaling=True,
                                    allow_truncated=False, allow_excess=False)
        except Exception as exc:  # cantools raises DecodeError, ValueError, KeyError, ...
            raise DecodeFailure("decode", f"{message.name}: {exc}") from exc
        out: dict[str, Any] = {}
        for name, kind, lo, hi, slack in self._plans[message.name]:
            if name not in values:
                continue  # a multiplexed signal of another multiplexer value
            v = values[name]
            if isinstance(v, cantools.database.namedsignalvalue.NamedSignalValue):
                number, shown = v.value, str(v.name)
            else:
                number = v
                if kind == ["number", "null"]:
                    shown = float(v) if math.isfinite(v) else None
                elif kind == "integer" or kind == ["string", "integer"]:
                    shown = int(v)
                else:
                    shown = float(v)
            if lo is not None or hi is not None:
                if not math.isfinite(number) or (lo is not None and number < lo - slack) or (
                        hi is not None and number > hi + slack):
                    raise DecodeFailure("out_of_range", f"{message.name}.{name} = {number}")
                if not isinstance(shown, str):  # within the slack: onto the bound, so the
                    if lo is not None and shown < lo:  # schema's minimum/maximum hold exactly
                        shown = type(shown)(lo)
                    elif hi is not None and shown > hi:
                        shown = type(shown)(hi)
            out[name] = shown
        return out


# --------------------------------------------------------------------------------------------------
# the recorder

@dataclass
class RecorderStats:
    """What the recorder saw. ``frames`` = raw frames written; ``decoded`` = frames on a decoded
    channel; ``unknown_id`` = frames whose ID is not in the DBC; ``decode_errors`` = frames of a known
    ID that did not decode (wrong length, cantools error, value outside min/max, by ``reasons``);
    error and remote frames are raw only. ``frames_on_disk`` = raw frames inside finished chunks
    (what survives a SIGKILL); ``write_errors`` = frames lost to I/O errors (RecorderListener)."""

    frames: int = 0
    decoded: int = 0
    unknown_id: int = 0
    decode_errors: int = 0
    reasons: Counter = field(default_factory=Counter)
    error_frames: int = 0
    remote_frames: int = 0
    write_errors: int = 0
    frames_on_disk: int = 0
    bytes_on_disk: int = 0
    chunks: int = 0
    files: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["reasons"] = dict(self.reasons)
        return d


class _UnbufferedFile:
    """The output stream handed to mcap's Writer: every write goes straight to the kernel (no
    user-space buffer a SIGKILL would lose), and the position is counted, not asked of the OS."""

    def __init__(self, path: Path):
        self._f = open(path, "wb", buffering=0)
        self.position = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            view = view[n:]
        self.position += len(data)
        return len(data)

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._f.close()


def _metadata_str(value: Any) -> str:
    if isinstance(value, str):
        return value
    try:
        return json.dumps(value, sort_keys=True, default=str)
    except (TypeError, ValueError):
        return str(value)


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for dist in ("python-can", "cantools", "mcap", "zstandard"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            pass
    return out


class McapRecorder:
    """Records CAN frames to MCAP; a context manager, so finish() runs on every exit.

    ``write(msg)`` takes one python-can Message (thread-safe); ``close()`` finishes the file (also
    idempotent); ``files`` lists the files written so far; ``stats`` is a RecorderStats.

    :param path: the first file; rotation adds ``-001``, ``-002`` ... before the suffix.
    :param db: any cantools database; one decoded channel per message.
    :param metadata: the caller's key/values (scenario, wind spec and seed, controller and theta
        version, project version ...): written as metadata record ``bench`` in every file; non-string
        values as JSON.
    :param chunk_size: uncompressed bytes per chunk (mcap's Writer finishes a chunk past this).
    :param compression: "zstd", "lz4" or "none".
    :param rotate_bytes: start a new file once the current one has this many bytes on disk (checked
        per finished chunk, so a file overshoots by up to one compressed chunk).
    :param rotate_seconds: start a new file for the first frame at least this long (log time) after
        the current file's first frame.
    :param flush_seconds: finish the chunk in progress once it spans this long (log time), so a
        killed recorder loses at most about this much; at bench rates (~400 frames/s) 1 s costs ~1.5 %
        in size against 1 MiB chunks (~7 s each). None: chunks end by size only.
    :param attach_dbc: store the DBC text as an attachment in each file.
    """

    def __init__(
        self,
        path: str | Path,
        db: cantools.database.Database,
        metadata: Mapping[str, Any] | None = None,
        chunk_size: int = MIB,
        compression: str | None = "zstd",
        rotate_bytes: int | None = None,
        rotate_seconds: float | None = None,
        flush_seconds: float | None = 1.0,
        attach_dbc: bool = True,
    ):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        if rotate_bytes is not None and rotate_bytes <= 0:
            raise ValueError("rotate_bytes must be positive")
        if rotate_seconds is not None and rotate_seconds <= 0:
            raise ValueError("rotate_seconds must be positive")
        self.path = Path(path)
        self.db = db
        self.metadata = dict(metadata or {})
        self.chunk_size = int(chunk_size)
        self.compression = compression or "none"
        self.rotate_bytes = rotate_bytes
        self.rotate_seconds = rotate_seconds
        self.flush_seconds = flush_seconds
        self.attach_dbc = attach_dbc
        self.decoder = FrameDecoder(db)
        self.stats = RecorderStats()
        self._lock = threading.Lock()
        self._closed = False
        self._index = 0
        self._dbc_text = self._dbc_string(db) if attach_dbc else None
        self._raw_schema = json.dumps(raw_frame_schema(), indent=None).encode()
        self._message_schemas = {m.name: json.dumps(message_schema(m)).encode() for m in db.messages}
        self._writer: Writer | None = None
        self._file: _UnbufferedFile | None = None
        self._open(self.path)

    # -- files -------------------------------------------------------------------------------------

    @property
    def files(self) -> list[Path]:
        """Every file opened so far, in order (the last one is being written until close())."""
        return [Path(p) for p in self.stats.files]

    @staticmethod
    def _dbc_string(db: cantools.database.Database) -> str | None:
        try:
            return db.as_dbc_string()
        except Exception:  # a database from ARXML/KCD may not serialise to DBC
            logger.warning("recorder: this database does not serialise to DBC; not attached")
            return None

    def _recorder_metadata(self) -> dict[str, str]:
        meta = {
            "part": str(self._index),
            "first_file": self.path.name,
            "previous_file": rotated_path(self.path, self._index - 1).name if self._index else "",
            "started_unix_s": f"{time.time():.6f}",
            "chunk_size": str(self.chunk_size),
            "compression": self.compression,
            "rotate_bytes": str(self.rotate_bytes or ""),
            "rotate_seconds": str(self.rotate_seconds or ""),
            "flush_seconds": str(self.flush_seconds or ""),
            "raw_topic": TOPIC_RAW,
            "decoded_topic_prefix": TOPIC_PREFIX,
            "decoded_filter": "exact DLC, cantools decode, DBC min/max",
            "dbc_messages": str(len(self.db.messages)),
            "bench_version": __version__,
        }
        if self._dbc_text is not None:
            meta["dbc_sha256"] = hashlib.sha256(self._dbc_text.encode()).hexdigest()
        meta.update({f"version.{k}": v for k, v in _versions().items()})
        return meta

    def _open(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _UnbufferedFile(path)
        writer = Writer(self._file, chunk_size=self.chunk_size,
                        compression=_COMPRESSION[self.compression], index_types=IndexType.ALL,
                        use_chunking=True, use_statistics=True, use_summary_offsets=True,
                        enable_crcs=True)
        writer.start(profile="", library=f"vawt-hil-bench {__version__} recorder")
        writer.add_metadata("bench", {str(k): _metadata_str(v) for k, v in self.metadata.items()})
        writer.add_metadata("recorder", self._recorder_metadata())
        if self._dbc_text is not None:
            writer.add_attachment(create_time=time.time_ns(), log_time=0, name="bus.dbc",
                                  media_type="text/plain", data=self._dbc_text.encode())
        raw_schema = writer.register_schema(RAW_SCHEMA_NAME, SchemaEncoding.JSONSchema, self._raw_schema)
        self._raw_channel = writer.register_channel(TOPIC_RAW, MessageEncoding.JSON, raw_schema)
        self._channels: dict[str, int] = {}
        for m in self.db.messages:
            sid = writer.register_schema(m.name, SchemaEncoding.JSONSchema, self._message_schemas[m.name])
            self._channels[m.name] = writer.register_channel(
                topic_for(m.name), MessageEncoding.JSON, sid,
                metadata={"frame_id": f"0x{m.frame_id:X}", "is_extended": str(bool(m.is_extended_frame)).lower(),
                          "length": str(m.length), "cycle_time_ms": str(m.cycle_time or "")},
            )
        self._writer = writer
        self._file_first_ns: int | None = None
        self._chunk_first_ns: int | None = None
        self._file_stats = Counter()
        self._file_chunks = 0
        self._chunk_pending = False
        self._disk_mark = self._file.position  # bytes before any chunk: header, metadata, attachment
        self.stats.files.append(str(path))
        self.stats.bytes_on_disk += self._file.position
        logger.debug("recorder: writing %s", path)

    def _finish(self) -> None:
        writer, f = self._writer, self._file
        self._writer = None
        if writer is None:
            return
        try:
            if hasattr(writer, "flush"):  # (mcap 1.6 has Writer.flush) the last chunk first, so the stats
                writer.flush()            # record follows all the data
                self._check_chunk()
            writer.add_metadata("recorder.stats", {k: str(v) for k, v in self._file_stats.items()})
            writer.finish()
            if self._chunk_pending and f.position != self._disk_mark:
                self.stats.chunks += 1  # the chunk finish() closed (mcap without Writer.flush)
            self.stats.bytes_on_disk += f.position - self._disk_mark
            self._disk_mark = f.position
            self.stats.frames_on_disk = self.stats.frames
        finally:
            f.close()

    def _rotate(self) -> None:
        self._finish()
        self._index += 1
        self._open(rotated_path(self.path, self._index))

    def _check_chunk(self) -> None:
        """After each add: did the writer put a chunk on disk? If so, every message added so far
        is inside it (mcap's Writer finishes a chunk right after adding the message past the size)."""
        if self._file.position != self._disk_mark:
            self.stats.chunks += 1
            self._file_chunks += 1
            self.stats.bytes_on_disk += self._file.position - self._disk_mark
            self._disk_mark = self._file.position
            self.stats.frames_on_disk = self.stats.frames
            self._chunk_pending = False
            self._chunk_first_ns = None

    def _add(self, channel_id: int, ns: int, payload: dict[str, Any]) -> None:
        if self._chunk_first_ns is None:
            self._chunk_first_ns = ns
        self._chunk_pending = True
        self._writer.add_message(channel_id, ns, _JSON(payload).encode(), ns)

    # -- frames ------------------------------------------------------------------------------------

    def write(self, msg: can.Message) -> None:
        """Record one frame (raw, and decoded when its ID is in the DBC and it decodes cleanly).
        Decoding problems are counted, never raised; I/O errors are raised."""
        with self._lock:
            if self._closed:
                raise ValueError("recorder is closed")
            ns = timestamp_ns(msg)
            if self._file_first_ns is not None and (
                (self.rotate_bytes is not None and self._file_chunks
                 and self._file.position >= self.rotate_bytes)
                or (self.rotate_seconds is not None
                    and ns - self._file_first_ns >= self.rotate_seconds * 1e9)
            ):
                self._rotate()
            if self._file_first_ns is None:
                self._file_first_ns = ns
            if (self.flush_seconds is not None and self._chunk_first_ns is not None
                    and ns - self._chunk_first_ns >= self.flush_seconds * 1e9
                    and hasattr(self._writer, "flush")):
                self._writer.flush()  # the chunk in progress would span too long: finish it first
                self._check_chunk()

            self._add(self._raw_channel, ns, raw_record(msg, ns))
            self.stats.frames += 1
            self._file_stats["frames"] += 1
            self._check_chunk()

            decoded = self._decode(msg)
            if decoded is not None:
                name, values = decoded
                self._add(self._channels[name], ns, values)
                self.stats.decoded += 1
                self._file_stats["decoded"] += 1
                self._check_chunk()

    def _decode(self, msg: can.Message) -> tuple[str, dict[str, Any]] | None:
        if msg.is_error_frame:
            self.stats.error_frames += 1
            self._file_stats["error_frames"] += 1
            return None
        if msg.is_remote_frame:
            self.stats.remote_frames += 1
            self._file_stats["remote_frames"] += 1
            return None
        message = self.decoder.message_for(msg)
        if message is None:
            self.stats.unknown_id += 1
            self._file_stats["unknown_id"] += 1
            return None
        try:
            return message.name, self.decoder.decode(message, bytes(msg.data))
        except DecodeFailure as exc:
            self.stats.decode_errors += 1
            self.stats.reasons[exc.reason] += 1
            self._file_stats["decode_errors"] += 1
            return None

    # -- lifetime ----------------------------------------------------------------------------------

    def close(self) -> None:
        """Finish the current file (summary, indexes, footer). Safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._finish()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class RecorderListener(can.Listener):
    """A can.Listener feeding a McapRecorder, for a can.Notifier that may serve other listeners too.

    It never raises into the Notifier's thread: an I/O error is logged once, counted in
    ``recorder.stats.write_errors`` and kept in ``error``. It does not implement on_error, so the
    errors of other listeners on the same Notifier are not swallowed. ``stop()`` (called by
    Notifier.stop) closes the recorder, like python-can's own file writers.
    """

    def __init__(self, recorder: McapRecorder):
        self.recorder = recorder
        self.error: BaseException | None = None

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self.recorder.write(msg)
        except Exception as exc:
            self.recorder.stats.write_errors += 1
            if self.error is None:
                self.error = exc
                logger.error("recorder: frame not recorded (%s); further errors are only counted", exc)

    def stop(self) -> None:
        self.recorder.close()


def _load_db(db: cantools.database.Database | str | Path) -> cantools.database.Database:
    if isinstance(db, (str, Path)):
        return cantools.database.load_file(str(db))
    return db


def record_bus(
    bus_kwargs: Mapping[str, Any],
    path: str | Path,
    db: cantools.database.Database | str | Path,
    metadata: Mapping[str, Any] | None,
    stop_event,
    ready_event=None,
    **recorder_kwargs,
) -> RecorderStats:
    """Open a Bus of its own (``can.Bus(**bus_kwargs)``) and a Notifier, record until
    ``stop_event`` (threading or multiprocessing Event) is set, finish the file(s), return the stats.

    ``db`` may be a path to the DBC (picklable, for a child process). ``ready_event``, if given, is
    set once frames are being received, so a caller can start its traffic without losing frames.
    ``recorder_kwargs`` go to McapRecorder (chunk_size, compression, rotate_bytes, ...).
    """
    if dict(bus_kwargs).get("interface") == "udp_multicast":
        raise ValueError("udp_multicast sends off this machine; use socketcan, virtual or a real adapter")
    db = _load_db(db)
    bus = can.Bus(**dict(bus_kwargs))
    try:
        recorder = McapRecorder(path, db, metadata, **recorder_kwargs)
        listener = RecorderListener(recorder)
        notifier = can.Notifier(bus, [listener], timeout=0.1)
        try:
            if ready_event is not None:
                ready_event.set()
            stop_event.wait()
        finally:
            notifier.stop()  # joins the thread, then listener.stop() -> recorder.close()
            recorder.close()
    finally:
        bus.shutdown()
    if listener.error is not None:
        logger.error("recorder: %d frames lost to errors, first: %s",
                     recorder.stats.write_errors, listener.error)
    return recorder.stats


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.recorder``: record a bus until SIGINT/SIGTERM (the recorder as its own OS
    process on SocketCAN or a real adapter; the ``virtual`` bus is per process and needs threads)."""
    import argparse
    import signal

    p = argparse.ArgumentParser(prog="python -m bench.recorder", description=main.__doc__)
    p.add_argument("--dbc", required=True)
    p.add_argument("--out", required=True, help="first MCAP file, e.g. out/run.mcap")
    p.add_argument("--interface", help="python-can interface (default: python-can's configuration)")
    p.add_argument("--channel")
    p.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--chunk-size", type=int, default=MIB)
    p.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    p.add_argument("--rotate-bytes", type=int)
    p.add_argument("--rotate-seconds", type=float)
    p.add_argument("--flush-seconds", type=float, default=1.0)
    args = p.parse_args(argv)
    if args.interface == "udp_multicast":
        p.error("udp_multicast leaves this machine; use socketcan, virtual or a real adapter")
    meta = dict(kv.split("=", 1) for kv in args.meta if "=" in kv)
    bus_kwargs = {k: v for k, v in (("interface", args.interface), ("channel", args.channel)) if v}
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stats = record_bus(bus_kwargs, args.out, args.dbc, meta, stop, chunk_size=args.chunk_size,
                       compression=args.compression, rotate_bytes=args.rotate_bytes,
                       rotate_seconds=args.rotate_seconds, flush_seconds=args.flush_seconds)
    print(json.dumps(stats.as_dict()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
