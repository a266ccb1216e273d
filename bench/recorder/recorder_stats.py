"""What the MCAP recorder (bench/recorder/recorder.py) saw and wrote: its counters, reported by `bench run
--log`, `bench soak` and the recorder process (docs/bus.md, "MCAP logs")."""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class RecorderStats:
    """What the recorder saw. ``frames`` = raw frames written; ``decoded`` = frames on a decoded
    channel; ``unknown_id`` = frames whose ID is not in the DBC; ``decode_errors`` = frames of a known
    ID that did not decode, by ``reasons``: the frame rule's ``bad_dlc`` and ``out_of_range``
    (a cantools error or a value outside min/max; :mod:`dbc.frames`);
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
