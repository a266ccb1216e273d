"""The parameter block of docs/bus.md: a theta vector as ParamHeader + ParamData frames.

:func:`param_block_frames` splits a block into frames; :class:`ParamAssembler` rebuilds it from
decoded frames and checks sequence, CRC-32, version and bounds before handing out a whole block.
A block is BlockNValues float64 values (little endian) in 7-byte segments; BlockCrc32 is zlib's
CRC-32 over BlockVersion (u16 LE), BlockPolicy (u8), BlockNValues (u8) and the payload.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections import Counter
from dataclasses import dataclass

import can

from dbc.codec import Encoder
from dbc.database import BLOCK_POLICIES, POLICY_IDS, THETA_SIZES

THETA_ABS_MAX = 1.0e4  # bounds check of a received theta: finite, |value| <= this, sigma > 0
SEG_BYTES = 7


def block_crc32(version: int, policy: int, values: bytes) -> int:
    """The block's CRC-32 over its header fields and payload ``values`` (module docstring)."""
    n = len(values) // 8
    return zlib.crc32(struct.pack("<HBB", version, policy, n) + values) & 0xFFFFFFFF


def param_block_frames(encoder: Encoder, version: int, theta, policy: int | None = None,
                       crc: int | None = None) -> list[can.Message]:
    """ParamHeader + ParamData frames for a theta block (float64 little endian values).

    ``crc`` overrides the CRC-32 (fault injection only).
    """
    values = [float(v) for v in theta]
    if policy is None:
        policy = POLICY_IDS["rbf-paper" if len(values) == THETA_SIZES["rbf-paper"] else "rbf-rich"]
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
