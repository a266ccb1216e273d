"""Signals into frames and back, with the E2E protection of docs/bus.md.

:class:`Encoder` (one per sending node): ``encode(name, values) -> can.Message`` with
``strict=True`` (an out-of-range value raises), filling the rolling alive counter and the CRC-8
of E2E-protected frames (AUTOSAR E2E profile 2, :mod:`cantools.autosar.end_to_end`).
:class:`Decoder` (one per receiving node): ``decode(msg) -> (name, signals) | None``; a frame that
fails validation (:mod:`dbc.frames`, then CRC, then the alive counter last) is counted in
:attr:`Decoder.rejects` under its reason and never returned; nothing raises. Values are in the
DBC's units and scales, bit-identical for values already on the quantum. The CRC, the counter
rule and the reject reasons: docs/bus.md "E2E protection", "Reject reasons"; the parameter block
is :mod:`dbc.paramblock`."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import can
import cantools
from cantools.autosar.end_to_end import compute_profile2_crc

from dbc.database import DBC_PATH, database
from dbc.frames import BAD_DLC, OUT_OF_RANGE, Limit, length_ok, limits

REJECT_REASONS = ("bad_crc", "bad_counter", BAD_DLC, OUT_OF_RANGE, "unknown_id")
MAX_LOST = 2  # frames a receiver tolerates losing between two accepted counters


@dataclass
class _MsgInfo:
    msg: cantools.database.can.Message
    name: str
    crc_signal: str | None
    counter_signal: str | None
    data_id: int
    limits: tuple[Limit, ...]  # the range rule of dbc.frames

    @property
    def e2e(self) -> bool:
        return self.crc_signal is not None


@lru_cache(maxsize=4)
def _infos(path: str | Path = DBC_PATH) -> dict[int, _MsgInfo]:
    infos = {}
    for m in database(path).messages:
        names = {s.name for s in m.signals}
        crc = f"{m.name}_CRC" if f"{m.name}_CRC" in names else None
        ctr = f"{m.name}_Counter" if f"{m.name}_Counter" in names else None
        infos[m.frame_id] = _MsgInfo(m, m.name, crc, ctr if crc else None, m.frame_id & 0xFF,
                                     limits(m, skip={crc, ctr}))
    return infos


class Encoder:
    """Signals -> can.Message for one sending node; keeps one alive counter per E2E message."""

    def __init__(self, path: str | Path = DBC_PATH):
        self._by_name = {i.name: i for i in _infos(path).values()}
        self._counters: dict[str, int] = {}

    def frame_id(self, name: str) -> int:
        return self._by_name[name].msg.frame_id

    def encode(self, name: str, values: dict, counter: int | None = None,
               strict: bool = True) -> can.Message:
        """Encode (strict) and protect; ``values`` holds every signal but CRC and counter.

        ``counter`` overrides the rolling counter, ``strict=False`` lets an out-of-range value
        through (both for fault injection only).
        """
        info = self._by_name[name]
        if info.e2e:
            if counter is None:
                counter = self._counters.get(name, -1) + 1 & 0xF
                self._counters[name] = counter
            values = dict(values)
            values[info.crc_signal] = 0
            values[info.counter_signal] = counter
        data = bytearray(info.msg.encode(values, scaling=True, strict=strict))
        if info.e2e:
            data[0] = compute_profile2_crc(bytes(data), info.data_id)
        return can.Message(arbitration_id=info.msg.frame_id, data=data, is_extended_id=False,
                           dlc=len(data))


class Decoder:
    """can.Message -> (name, signals) after validation; counts rejects by reason.

    ``accept`` limits decoding to some message names (others are ignored, not rejected): a node
    decodes only what it consumes.
    """

    def __init__(self, accept: set[str] | frozenset[str] | None = None,
                 path: str | Path = DBC_PATH):
        self._infos = _infos(path)
        self._accept_ids = {fid for fid, i in self._infos.items()
                            if accept is None or i.name in accept}
        self._last: dict[int, int] = {}
        self._candidate: dict[int, int] = {}
        self.rejects: Counter[str] = Counter({r: 0 for r in REJECT_REASONS})
        self.received = 0
        self.accepted = 0
        self.ignored = 0

    @property
    def accepted_ids(self) -> frozenset[int]:
        """Frame IDs of the messages this decoder decodes."""
        return frozenset(self._accept_ids)

    @property
    def rejected(self) -> int:
        return sum(self.rejects.values())

    def _reject(self, reason: str) -> None:
        self.rejects[reason] += 1

    def decode(self, msg: can.Message) -> tuple[str, dict] | None:
        self.received += 1
        fid = msg.arbitration_id
        info = self._infos.get(fid)
        if (info is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame):
            self._reject("unknown_id")
            return None
        if fid not in self._accept_ids:
            self.ignored += 1
            return None
        data = msg.data
        if not length_ok(info.msg, msg):
            self._reject(BAD_DLC)
            return None
        if info.e2e and compute_profile2_crc(bytes(data), info.data_id) != data[0]:
            self._reject("bad_crc")
            return None
        try:
            signals = info.msg.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception:  # noqa: BLE001 - a peer's bytes must never crash a node
            self._reject(OUT_OF_RANGE)
            return None
        for sig, lo, hi, _, _ in info.limits:  # dbc.frames.in_range, inlined (hot path)
            if not lo <= signals[sig] <= hi:
                self._reject(OUT_OF_RANGE)
                return None
        # the counter is checked last, so a frame rejected for another reason never moves it
        if info.e2e and not self._counter_ok(fid, data[1] & 0xF):
            self._reject("bad_counter")
            return None
        self.accepted += 1
        return info.name, signals

    def _counter_ok(self, fid: int, c: int) -> bool:
        last = self._last.get(fid)
        if last is None:
            self._last[fid] = c
            return True
        delta = (c - last) & 0xF
        if 1 <= delta <= 1 + MAX_LOST:
            self._last[fid] = c
            self._candidate.pop(fid, None)
            return True
        cand = self._candidate.get(fid)
        if delta != 0 and cand is not None and ((c - cand) & 0xF) == 1:
            self._last[fid] = c  # two consecutive frames agree: the sender restarted; resync
            self._candidate.pop(fid, None)
            return True
        if delta != 0:
            self._candidate[fid] = c
        return False
