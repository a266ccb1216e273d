"""The decoded channels of a complete MCAP log read as columns, through its chunk and message
indexes (learner.logs.logwindows.read_run's fast path; docs/learning.md "Relearning on the twin").

:func:`read_columns` gives, per wanted topic, the log times [ns, int64] and the decoded JSON
payloads, in log-time order (ties in file order, as dbc.mcap_reader's). A file without a usable
summary (cut short by a killed recorder), with a compression other than zstd, lz4 or none, or
without message indexes gives None: the caller reads it with dbc.mcap_reader. A chunk whose CRC
or compression is damaged raises one of dbc.mcap_reader.LOG_DAMAGE. How the indexes
are read, and why: docs/learning.md "Decisions", "Reading MCAP logs as columns"."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader

from dbc.mcap_format import MAGIC

OP_MESSAGE_INDEX = 0x07
RECORD_HEAD = 1 + 8                 # opcode (uint8) + record length (uint64)
MESSAGE_HEAD = 2 + 4 + 8 + 8        # channel id, sequence, log time, publish time
_U64 = struct.Struct("<Q")


def _decompressor(compression: str):
    """bytes -> bytes for a chunk's compression, None if unavailable here."""
    if compression == "":
        return lambda data, size: bytes(data)
    if compression == "zstd":
        import zstandard

        return lambda data, size: zstandard.ZstdDecompressor().decompress(
            data, max_output_size=size)
    if compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            return None
        return lambda data, size: lz4.frame.decompress(data)
    return None


def _index_pairs(raw: bytes) -> np.ndarray | None:
    """(n, 2) uint64 array of (log_time, offset) of one MessageIndex record's bytes."""
    if len(raw) < RECORD_HEAD + 2 + 4 or raw[0] != OP_MESSAGE_INDEX:
        return None
    n_bytes = struct.unpack_from("<I", raw, RECORD_HEAD + 2)[0]
    start = RECORD_HEAD + 2 + 4
    return np.frombuffer(raw, dtype="<u8", count=n_bytes // 8, offset=start).reshape(-1, 2)


def read_columns(path: str | Path, topics: list[str]) -> dict[str, tuple[np.ndarray, list]] | None:
    """topic -> (log times [ns] as int64, the decoded JSON payloads) of every message on
    ``topics`` in the complete file ``path``, in log-time order; None when the file cannot be
    read this way (module docstring), so the caller falls back to dbc.mcap_reader."""
    with open(path, "rb") as f:
        f.seek(-len(MAGIC), 2)
        if f.read(len(MAGIC)) != MAGIC:
            return None
        f.seek(0)
        try:
            summary = make_reader(f).get_summary()
        except (McapError, ValueError, struct.error):
            return None
        if summary is None or not summary.chunk_indexes:
            return None
        ids = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in topics}
        parts: dict[str, list[tuple[np.ndarray, np.ndarray, list[bytes]]]] = {t: [] for t in topics}
        for order, ci in enumerate(sorted(summary.chunk_indexes,
                                          key=lambda c: c.chunk_start_offset)):
            wanted = {cid: off for cid, off in ci.message_index_offsets.items() if cid in ids}
            if not wanted:
                continue
            decompress = _decompressor(ci.compression)
            if decompress is None:
                return None
            f.seek(ci.chunk_start_offset + ci.chunk_length)
            index_bytes = f.read(ci.message_index_length)
            f.seek(ci.chunk_start_offset)
            record = f.read(ci.chunk_length)
            # Chunk: start, end time, uncompressed size (u64 x3), crc (u32), compression string
            # (u32 length + bytes), records (u64 length + bytes)
            crc = struct.unpack_from("<I", record, RECORD_HEAD + 3 * 8)[0]
            at = RECORD_HEAD + 3 * 8 + 4
            at += 4 + struct.unpack_from("<I", record, at)[0]
            n = _U64.unpack_from(record, at)[0]
            data = decompress(memoryview(record)[at + 8:at + 8 + n], ci.uncompressed_size)
            if crc and zlib.crc32(data) != crc:  # 0: the writer computed none
                raise McapError(f"chunk at offset {ci.chunk_start_offset}: CRC mismatch")
            base = ci.chunk_start_offset + ci.chunk_length
            for cid, off in wanted.items():
                pairs = _index_pairs(index_bytes[off - base:])
                if pairs is None:
                    return None
                payloads = []
                for o in pairs[:, 1].tolist():
                    length = _U64.unpack_from(data, o + 1)[0]
                    payloads.append(data[o + RECORD_HEAD + MESSAGE_HEAD:o + RECORD_HEAD + length])
                parts[ids[cid]].append((pairs[:, 0].astype(np.int64),
                                        np.full(len(pairs), order, dtype=np.int64), payloads))
    out = {}
    for topic, chunks in parts.items():
        if not chunks:
            out[topic] = (np.zeros(0, dtype=np.int64), [])
            continue
        times = np.concatenate([c[0] for c in chunks])
        chunk_of = np.concatenate([c[1] for c in chunks])
        payloads = [p for c in chunks for p in c[2]]
        keep = np.lexsort((np.arange(times.size), chunk_of, times))  # log time, then file order
        decoded = json.loads(b"[" + b",".join(payloads) + b"]")
        out[topic] = (times[keep], [decoded[k] for k in keep.tolist()])
    return out
