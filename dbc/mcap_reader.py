"""Read the bench's MCAP logs (dbc.mcap_format, written by bench/recorder/recorder.py) back: windows of one DBC message, raw frames, metadata.

Complete files are read through mcap's indexed reader (``make_reader(...).iter_messages(topics=...,
time range)``, which seeks only the chunks that hold the topic and the window). A file cut short by a
killed writer has no summary, footer or closing magic; mcap's reader then reads garbage as a footer,
so such a file is detected by its missing closing magic and read linearly with mcap's StreamReader
(chunk CRCs checked) up to the last complete chunk: what is there is returned, nothing raised.
A complete file damaged in the middle raises SpecError naming it (:func:`damaged_log`).

Every function takes one path or a list of paths (a rotated set, in order: see
``dbc.mcap_format.rotated_files``) and returns records in log-time order. Time windows are half-open,
``start_ns <= log_time < end_ns``, in integer ns like the recorder's log_time.
"""

from __future__ import annotations

import base64
import inspect
import io
import json
import logging
import os
import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Union

import can
import cantools
from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap.records import Attachment, Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from zstandard import ZstdError

from dbc.errors import SpecError
from dbc.mcap_format import MAGIC, TOPIC_RAW, topic_for

logger = logging.getLogger(__name__)

PathLike = Union[str, Path]
Paths = Union[PathLike, Iterable[PathLike]]

# mcap >= 1.6 names the bounds starting_at / ending_before (start_time / end_time are deprecated).
_NEW_BOUNDS = "starting_at" in inspect.signature(McapReader.iter_messages).parameters


def _bounds(start_ns: int | None, end_ns: int | None) -> dict[str, int]:
    keys = ("starting_at", "ending_before") if _NEW_BOUNDS else ("start_time", "end_time")
    return {k: v for k, v in zip(keys, (start_ns, end_ns)) if v is not None}


# what reading a damaged file raises: mcap's errors, a bad CRC, zstd's "Data corruption
# detected" (zstandard.ZstdError), lz4's RuntimeError, torn records (struct, index, key errors),
# garbage where JSON was (UnicodeDecodeError and JSONDecodeError are ValueErrors)
LOG_DAMAGE: tuple[type[BaseException], ...] = (McapError, ValueError, struct.error, EOFError,
                                               IndexError, KeyError, RuntimeError, ZstdError)


def damaged_log(path: PathLike, exc: BaseException) -> SpecError:
    """The one-line error of a log damaged in the middle: the file and what the reader hit."""
    text = str(exc).splitlines()[0][:120] if str(exc) else ""
    what = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return SpecError(f"log {path}: damaged, cannot be read ({what}); a recorder's log is "
                     "complete or cut short, never changed in the middle")


def _as_paths(paths: Paths) -> list[Path]:
    if isinstance(paths, (str, Path)):
        return [Path(paths)]
    return [Path(p) for p in paths]


@dataclass
class FileStatus:
    """What reading one file found: ``complete`` (closing magic and summary present), the number of
    messages read per topic, and the error that ended a linear read of a cut file (None if none)."""

    path: Path
    complete: bool
    messages: int = 0
    topics: Counter = field(default_factory=Counter)
    error: str | None = None


def _has_closing_magic(f: io.BufferedReader) -> bool:
    size = os.fstat(f.fileno()).st_size
    if size < 2 * len(MAGIC):
        return False
    f.seek(-len(MAGIC), io.SEEK_END)
    found = f.read(len(MAGIC)) == MAGIC
    f.seek(0)
    return found


def _linear_records(f: io.BufferedReader, status: FileStatus) -> Iterator[Any]:
    """Every record of a file from the start, stopping quietly where the file is cut or damaged."""
    f.seek(0)
    size = os.fstat(f.fileno()).st_size
    reader = StreamReader(f, validate_crcs=True, record_size_limit=max(size, 1))
    try:
        yield from reader.records
    except Exception as exc:  # EndOfFile, CRC mismatch, zstd/lz4 errors, a torn record's garbage
        status.error = f"{type(exc).__name__}: {exc}"
        logger.info("%s: read up to a cut or damaged record (%s)", status.path, status.error)


def _iter_file(path: Path, topics: list[str] | None, start_ns: int | None, end_ns: int | None,
               status: FileStatus) -> Iterator[tuple[int, str, bytes]]:
    with open(path, "rb") as f:
        if _has_closing_magic(f):
            try:
                reader = make_reader(f, validate_crcs=True)  # a damaged chunk: damaged_log
                summary = reader.get_summary()
            except (McapError, ValueError) as exc:
                logger.warning("%s: unreadable summary (%r); reading linearly", path, exc)
                summary = None
            if summary is not None:
                status.complete = True
                messages = reader.iter_messages(topics=topics, log_time_order=True,
                                                **_bounds(start_ns, end_ns))
                while True:
                    try:
                        _, channel, message = next(messages)
                    except StopIteration:
                        return
                    except LOG_DAMAGE as exc:  # a complete file damaged in the middle
                        raise damaged_log(path, exc) from None
                    status.messages += 1
                    status.topics[channel.topic] += 1
                    yield message.log_time, channel.topic, message.data
        # cut short (killed writer), or no usable summary: linear read, then log-time order
        channels: dict[int, Channel] = {}
        found = []
        for record in _linear_records(f, status):
            if isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None or (topics is not None and channel.topic not in topics):
                    continue
                if (start_ns is not None and record.log_time < start_ns) or (
                        end_ns is not None and record.log_time >= end_ns):
                    continue
                found.append((record.log_time, channel.topic, record.data))
        found.sort(key=lambda r: r[0])  # stable: ties keep file order, as mcap's reader does
        for item in found:
            status.messages += 1
            status.topics[item[1]] += 1
            yield item


def iter_messages(paths: Paths, topics: Iterable[str] | None = None, start_ns: int | None = None,
                  end_ns: int | None = None, statuses: list[FileStatus] | None = None
                  ) -> Iterator[tuple[int, str, bytes]]:
    """(log_time_ns, topic, payload bytes) of the given topics (None: all), file after file, each
    file in log-time order. A FileStatus per file is appended to ``statuses`` if given."""
    topic_list = None if topics is None else list(topics)
    for path in _as_paths(paths):
        status = FileStatus(path=path, complete=False)
        if statuses is not None:
            statuses.append(status)
        yield from _iter_file(path, topic_list, start_ns, end_ns, status)


def _sorted(items: list[tuple[int, Any]]) -> list[tuple[int, Any]]:
    items.sort(key=lambda r: r[0])  # stable across files: rotated parts stay in order on ties
    return items


def read_decoded(paths: Paths, message_name: str, start_ns: int | None = None,
                 end_ns: int | None = None, statuses: list[FileStatus] | None = None
                 ) -> list[tuple[int, dict[str, Any]]]:
    """[(log_time_ns, {signal: value})] of one DBC message within [start_ns, end_ns), in log-time
    order. Values are as cantools decodes them (scaled numbers; choice names as strings)."""
    return _sorted([(t, json.loads(data)) for t, _, data in
                    iter_messages(paths, [topic_for(message_name)], start_ns, end_ns, statuses)])


def read_raw(paths: Paths, start_ns: int | None = None, end_ns: int | None = None,
             ids: Iterable[int] | None = None, statuses: list[FileStatus] | None = None
             ) -> list[tuple[int, dict[str, Any]]]:
    """[(log_time_ns, frame)] of the raw channel within [start_ns, end_ns), in log-time order;
    ``frame`` is the recorded JSON object with ``data`` decoded back to bytes. ``ids``: keep only
    these arbitration ids."""
    keep = None if ids is None else set(ids)
    out = []
    for t, _, data in iter_messages(paths, [TOPIC_RAW], start_ns, end_ns, statuses):
        frame = json.loads(data)
        if keep is not None and frame["id"] not in keep:
            continue
        frame["data"] = base64.b64decode(frame["data"])
        out.append((t, frame))
    return _sorted(out)


def to_can_message(frame: dict[str, Any]) -> can.Message:
    """A raw frame from read_raw as a python-can Message (for cantools, a player, a log writer)."""
    ts = frame["timestamp"]
    return can.Message(
        timestamp=ts["sec"] + ts["nsec"] * 1e-9, arbitration_id=frame["id"],
        is_extended_id=frame["is_extended"], is_remote_frame=frame["is_remote"],
        is_error_frame=frame["is_error_frame"], is_fd=frame["is_fd"], is_rx=frame["is_rx"],
        channel=frame["channel"], dlc=frame["dlc"], data=frame["data"],
    )


def _iter_other(path: Path, kind: type) -> Iterator[Any]:
    status = FileStatus(path=path, complete=False)
    with open(path, "rb") as f:
        if _has_closing_magic(f):
            try:
                reader = make_reader(f)
                if reader.get_summary() is not None:
                    status.complete = True
                    yield from (reader.iter_metadata() if kind is Metadata else reader.iter_attachments())
                    return
            except (McapError, ValueError):
                pass
        yield from (r for r in _linear_records(f, status) if isinstance(r, kind))


def read_metadata(path: PathLike) -> dict[str, dict[str, str]]:
    """The metadata records of one file, by name (``bench``, ``recorder``, ``recorder.stats``;
    the last only in a file finished normally)."""
    return {m.name: dict(m.metadata) for m in _iter_other(Path(path), Metadata)}


def read_dbc(path: PathLike):
    """The DBC the recorder attached to the file, as a cantools database (None if absent)."""
    for att in _iter_other(Path(path), Attachment):
        if att.name == "bus.dbc":
            return cantools.database.load_string(att.data.decode(), database_format="dbc")
    return None


def file_status(path: PathLike) -> FileStatus:
    """Read one whole file and tell whether it is complete and how many messages it gives."""
    statuses: list[FileStatus] = []
    for _ in iter_messages(path, statuses=statuses):
        pass
    return statuses[0]
