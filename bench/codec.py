"""The DBC model (dbc/vawt.dbc) and everything that turns signals into frames and back.

* :func:`database` loads the DBC once with cantools; nodes never pack bytes themselves.
* :class:`Encoder` (one per sending node): ``encode(name, values) -> can.Message`` with
  ``strict=True`` (an out-of-range value raises), fills the rolling alive counter and the CRC-8
  of E2E-protected frames.
* :class:`Decoder` (one per receiving node): ``decode(msg) -> (name, signals) | None``; a frame
  that fails validation is counted in :attr:`Decoder.rejects` under its reason and never returned:
  ``unknown_id`` (not in the DBC, extended, remote or error frame), ``bad_dlc`` (not 8 bytes or
  CAN FD), ``bad_crc``, ``out_of_range`` (a decoded value outside the DBC signal's [min, max]),
  ``bad_counter`` (repeated, or skipped more than ``MAX_LOST`` frames), checked in that order
  (the counter last, so a frame rejected otherwise never moves the counter state). Nothing
  raises.
* Parameter transfer: :func:`param_block_frames` splits a theta block into ParamHeader +
  ParamData frames; :class:`ParamAssembler` rebuilds it and checks sequence, CRC-32, version and
  bounds before handing out a whole block.

E2E protection (frames with ``<Name>_CRC`` and ``<Name>_Counter`` signals): AUTOSAR E2E profile 2
as implemented by :mod:`cantools.autosar.end_to_end`: byte 0 = CRC-8 (polynomial 0x2F, CRC8H2F)
over bytes 1..7 and the data ID, byte 1 bits 0..3 = counter 0..15. The data ID is the frame ID's
low byte, so a frame copied onto another ID fails its CRC.

Counter rule (receiver): accept when the counter advanced by 1 .. 1 + MAX_LOST; a repeated counter
is rejected; after a jump (a sender restarted) the first frame is rejected and the next one that
continues it resynchronises, so a restarted controller costs one frame.

Rounding: every scaled signal has offset 0 and the scale of :class:`~plant_emulator.params.
Quantisation`; cantools encodes round(v / scale) and decodes raw * scale, so a value already
quantised as round(x / q) * q (what the plant's sensors and the controller's command produce)
arrives bit-identical (``tests/test_codec.py`` checks it).
"""

from __future__ import annotations

import math
import struct
import zlib
from collections import Counter
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import can
import cantools
from cantools.autosar.end_to_end import compute_profile2_crc

DBC_PATH = Path(__file__).resolve().parent.parent / "dbc" / "vawt.dbc"
REJECT_REASONS = ("bad_crc", "bad_counter", "bad_dlc", "out_of_range", "unknown_id")
MAX_LOST = 2  # frames a receiver tolerates losing between two accepted counters

# PlantStatus.PlantMode
MODE_INIT, MODE_CONTROLLER, MODE_SAFE_LAW, MODE_PROTECTION, MODE_DONE, MODE_STOPPED = range(6)
# CtrlStatus.Health bits
H_MEAS_STALE, H_HOLDING, H_PARAM_REJECTED, H_PARAM_LOADING, H_EST_SATURATED = 1, 2, 4, 8, 16
# ParamHeader.BlockPolicy -> number of theta values
BLOCK_POLICIES = {4: ("rbf-paper", 12), 5: ("rbf-rich", 42)}
THETA_ABS_MAX = 1.0e4  # bounds check of a received theta: finite, |value| <= this, sigma > 0
SEG_BYTES = 7


@lru_cache(maxsize=4)
def database(path: str | Path = DBC_PATH) -> cantools.database.can.Database:
    """The cantools model of the DBC (loaded once per process)."""
    return cantools.database.load_file(str(path), strict=True)


def signal_range(message: str, signal: str) -> tuple[float, float]:
    """The DBC's [minimum, maximum] of one signal, in its physical unit."""
    s = database().get_message_by_name(message).get_signal_by_name(signal)
    return float(s.minimum), float(s.maximum)


def cycle_time_s(name: str) -> float | None:
    ms = database().get_message_by_name(name).cycle_time
    return ms / 1000.0 if ms else None


@dataclass
class _MsgInfo:
    msg: cantools.database.can.Message
    name: str
    crc_signal: str | None
    counter_signal: str | None
    data_id: int
    limits: tuple[tuple[str, float, float], ...]  # checked on decode (half a step of slack)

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
        limits = []
        for s in m.signals:
            if s.name in (crc, ctr) or s.minimum is None or s.maximum is None:
                continue
            slack = 0.5 * abs(s.scale)
            limits.append((s.name, s.minimum - slack, s.maximum + slack))
        infos[m.frame_id] = _MsgInfo(m, m.name, crc, ctr if crc else None, m.frame_id & 0xFF,
                                     tuple(limits))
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
        if msg.is_fd or len(data) != 8 or msg.dlc != 8:
            self._reject("bad_dlc")
            return None
        if info.e2e and compute_profile2_crc(bytes(data), info.data_id) != data[0]:
            self._reject("bad_crc")
            return None
        try:
            signals = info.msg.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception:  # noqa: BLE001 - a peer's bytes must never crash a node
            self._reject("out_of_range")
            return None
        for sig, lo, hi in info.limits:
            v = signals[sig]
            if not lo <= v <= hi:
                self._reject("out_of_range")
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


# ---- parameter transfer ------------------------------------------------------------------------

def block_crc32(version: int, policy: int, values: bytes) -> int:
    n = len(values) // 8
    return zlib.crc32(struct.pack("<HBB", version, policy, n) + values) & 0xFFFFFFFF


def param_block_frames(encoder: Encoder, version: int, theta, policy: int | None = None,
                       crc: int | None = None) -> list[can.Message]:
    """ParamHeader + ParamData frames for a theta block (float64 little endian values).

    ``crc`` overrides the CRC-32 (fault injection only).
    """
    values = [float(v) for v in theta]
    if policy is None:
        policy = 4 if len(values) == 12 else 5
    payload = struct.pack(f"<{len(values)}d", *values)
    if crc is None:
        crc = block_crc32(version, policy, payload)
    frames = [encoder.encode("ParamHeader", {"BlockVersion": version, "BlockPolicy": policy,
                                             "BlockNValues": len(values), "BlockCrc32": crc})]
    n_seg = -(-len(payload) // SEG_BYTES)
    padded = payload.ljust(n_seg * SEG_BYTES, b"\0")
    for i in range(n_seg):
        chunk = int.from_bytes(padded[i * SEG_BYTES:(i + 1) * SEG_BYTES], "little")
        frames.append(encoder.encode("ParamData", {"SegIndex": i + 1, "SegData": chunk}))
    return frames


@dataclass
class ParamBlock:
    version: int
    policy: str
    theta: tuple[float, ...]


class ParamAssembler:
    """Rebuilds a theta block from decoded ParamHeader / ParamData signals.

    :meth:`feed` returns a :class:`ParamBlock` once the last segment of a block whose CRC-32,
    version (greater than ``running_version``) and bounds check out has arrived; rejected blocks
    are counted in :attr:`rejects` (``block_sequence``, ``block_crc``, ``block_version``,
    ``block_bounds``) and leave nothing behind.
    """

    def __init__(self):
        self.rejects: Counter[str] = Counter()
        self.accepted = 0
        self._header: dict | None = None
        self._segs: dict[int, int] = {}

    @property
    def loading(self) -> bool:
        return self._header is not None

    def feed(self, name: str, signals: dict, running_version: int) -> ParamBlock | None:
        if name == "ParamHeader":
            if self._header is not None:
                self.rejects["block_sequence"] += 1  # a new header aborts an unfinished block
            self._header = signals
            self._segs = {}
            return None
        if name != "ParamData":
            return None
        if self._header is None:
            self.rejects["block_sequence"] += 1
            return None
        h = self._header
        n_values = int(h["BlockNValues"])
        n_seg = -(-8 * n_values // SEG_BYTES)
        idx = int(signals["SegIndex"])
        if idx != len(self._segs) + 1 or idx > n_seg:
            self.rejects["block_sequence"] += 1
            self._header = None
            return None
        self._segs[idx] = int(signals["SegData"])
        if idx < n_seg:
            return None
        self._header = None
        payload = b"".join(self._segs[i].to_bytes(SEG_BYTES, "little")
                           for i in range(1, n_seg + 1))[:8 * n_values]
        version, policy = int(h["BlockVersion"]), int(h["BlockPolicy"])
        if block_crc32(version, policy, payload) != int(h["BlockCrc32"]):
            self.rejects["block_crc"] += 1
            return None
        if version <= running_version:
            self.rejects["block_version"] += 1
            return None
        kind = BLOCK_POLICIES.get(policy)
        theta = struct.unpack(f"<{n_values}d", payload)
        if (kind is None or kind[1] != n_values
                or not all(math.isfinite(v) and abs(v) <= THETA_ABS_MAX for v in theta)
                or not all(v > 0.0 for v in theta[:6])):
            self.rejects["block_bounds"] += 1
            return None
        self.accepted += 1
        return ParamBlock(version, kind[0], theta)
