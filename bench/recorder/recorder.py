"""The MCAP recorder: writes the log format of :mod:`dbc.mcap_format` (docs/bus.md, Logs).

:class:`McapRecorder` writes every frame raw and, when it passes the validation rule of
:mod:`dbc.frames`, on its message's decoded channel; :class:`RecorderListener` feeds it from a
python-can Notifier. bench/recorder/recorder_process.py records a bus as a thread or process of its own.

Files are chunked (a chunk ends at 1 MiB uncompressed or 1 s of log time, whichever comes first;
zstd) and indexed. The file is written unbuffered, so whatever chunk the writer has finished is in
the kernel at once: a recorder killed with SIGKILL leaves a file readable (dbc.mcap_reader) up to
its last finished chunk, i.e. it loses at most about ``flush_seconds`` (1 s) of frames.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from collections import Counter
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Mapping

import can
import cantools
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

from bench import __version__
from bench.recorder.fault_channel import FaultChannel
from bench.recorder.recorder_stats import RecorderStats
from dbc.mcap_format import (
    RAW_SCHEMA_NAME,
    TOPIC_PREFIX,
    TOPIC_RAW,
    DecodeFailure,
    FrameDecoder,
    message_schema,
    raw_frame_schema,
    raw_record,
    rotated_path,
    timestamp_ns,
    topic_for,
)

logger = logging.getLogger(__name__)

MIB = 1024 * 1024
# a recorder's SocketCAN receive queue: ~10^4 frames, so a slow recorder is late, not lossy
RECEIVE_BUFFER_BYTES = 8 * MIB
_JSON = json.JSONEncoder(separators=(",", ":"), check_circular=False, allow_nan=False).encode
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                None: CompressionType.NONE, "": CompressionType.NONE}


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
        self.faults = FaultChannel(self.metadata.get("plant_faults"))  # the /faults channel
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
        self._fault_channel = (self.faults.register(writer, MessageEncoding.JSON)
                               if self.faults.plan else None)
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
                if name == "PlantStatus" and self.faults.plan:
                    for event in self.faults.events(values["Tick"]):
                        self._add(self._fault_channel, ns, event)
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
            return message.name, self.decoder.decode(message, msg)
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
