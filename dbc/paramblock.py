"""The parameter block of docs/bus.md: a theta vector as ParamHeader [+ ParamFresh] + ParamData
[+ ParamAuth] frames.

:func:`param_block_frames` splits a block into frames; :class:`ParamAssembler` rebuilds it from
decoded frames and checks sequence, CRC-32, tag, freshness / version and bounds before handing out
a whole block. A block is BlockNValues float64 values (little endian) in 7-byte segments;
BlockCrc32 is zlib's CRC-32 over BlockVersion (u16 LE), BlockPolicy (u8), BlockNValues (u8) and
the payload. An authenticated block has ParamFresh right after its header and ParamAuth after its
last segment (the tag and the freshness rule: :mod:`dbc.auth`).
"""

from __future__ import annotations

import math
import struct
import time
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can

from dbc.auth import ControllerAuth, ParamKey
from dbc.codec import Encoder
from dbc.database import BLOCK_POLICIES, POLICY_IDS, THETA_SIZES

THETA_ABS_MAX = 1.0e4  # bounds check of a received theta: finite, |value| <= this, sigma > 0
SEG_BYTES = 7
BLOCK_TIMEOUT_S = 1.0  # wall seconds between two frames of one block before it is truncated
# why a block is rejected (docs/bus.md, "Parameter block"), in the order the checks run
BLOCK_REJECT_REASONS = ("truncated", "bad_crc", "bad_tag", "stale", "out_of_range")


def block_crc32(version: int, policy: int, values: bytes) -> int:
    """The block's CRC-32 over its header fields and payload ``values`` (module docstring)."""
    n = len(values) // 8
    return zlib.crc32(struct.pack("<HBB", version, policy, n) + values) & 0xFFFFFFFF


def param_block_frames(encoder: Encoder, version: int, theta, policy: int | None = None,
                       crc: int | None = None, key: ParamKey | None = None,
                       freshness: int | None = None, tag: int | None = None) -> list[can.Message]:
    """ParamHeader + ParamData frames for a theta block (float64 little endian values); with a
    ``key`` (and its ``freshness``) also ParamFresh after the header and ParamAuth at the end.

    ``crc`` and ``tag`` override the CRC-32 and the tag (fault injection only).
    """
    values = [float(v) for v in theta]
    if policy is None:
        policy = POLICY_IDS["rbf-paper" if len(values) == THETA_SIZES["rbf-paper"] else "rbf-rich"]
    payload = struct.pack(f"<{len(values)}d", *values)
    if crc is None:
        crc = block_crc32(version, policy, payload)
    frames = [encoder.encode("ParamHeader", {"BlockVersion": version, "BlockPolicy": policy,
                                             "BlockNValues": len(values), "BlockCrc32": crc})]
    if key is not None:
        if freshness is None:
            raise ValueError("an authenticated block needs its freshness")
        frames.append(encoder.encode("ParamFresh", {"BlockFreshness": freshness}))
    n_seg = -(-len(payload) // SEG_BYTES)
    padded = payload.ljust(n_seg * SEG_BYTES, b"\0")
    for i in range(n_seg):
        chunk = int.from_bytes(padded[i * SEG_BYTES:(i + 1) * SEG_BYTES], "little")
        frames.append(encoder.encode("ParamData", {"SegIndex": i + 1, "SegData": chunk}))
    if key is not None:
        if tag is None:
            tag = key.tag(version, policy, len(values), crc, freshness, payload)
        frames.append(encoder.encode("ParamAuth", {"BlockTag": tag}))
    return frames


@dataclass
class ParamBlock:
    version: int
    policy: str
    theta: tuple[float, ...]
    freshness: int | None = None


class ParamAssembler:
    """Rebuilds a theta block from decoded ParamHeader / ParamFresh / ParamData / ParamAuth
    signals.

    :meth:`feed` returns a :class:`ParamBlock` once a block has passed every check (docs/bus.md):
    with ``auth`` (a controller with a key) when its ParamAuth arrives, without one at its last
    segment (ParamFresh and ParamAuth are then ignored: CRC alone). Rejected blocks are counted in
    :attr:`rejects` under :data:`BLOCK_REJECT_REASONS` and leave nothing behind. ``check(theta)``
    returns what is wrong with the values, or None (the controller's own rule, on top of the
    bounds here). A block whose next frame does not come within ``timeout_s`` is truncated.
    """

    def __init__(self, auth: ControllerAuth | None = None,
                 check: Callable[[tuple[float, ...]], str | None] | None = None,
                 timeout_s: float = BLOCK_TIMEOUT_S, clock: Callable[[], float] = time.monotonic):
        self.auth = auth
        self.check = check
        self.timeout_s = timeout_s
        self.clock = clock
        self.rejects: Counter[str] = Counter()
        self.accepted = 0
        self._discard = False  # the rest of a rejected block: dropped, not counted again
        self._reset()

    def _reset(self) -> None:
        self._header: dict | None = None
        self._fresh: int | None = None
        self._segs: list[int] = []
        self._payload: bytes | None = None  # complete payload of an authenticated block, untagged
        self._t_last = 0.0

    def _reject(self, reason: str) -> None:
        self.rejects[reason] += 1
        self._discard = True
        self._reset()

    @property
    def loading(self) -> bool:
        return self._header is not None

    @property
    def highest_freshness(self) -> int | None:
        return self.auth.store.highest if self.auth is not None else None

    def expire(self, now: float | None = None) -> None:
        """Count an unfinished block whose last frame is older than ``timeout_s`` as truncated."""
        now = self.clock() if now is None else now
        if self._header is not None and now - self._t_last > self.timeout_s:
            self._reject("truncated")

    def feed(self, name: str, signals: dict, running_version: int) -> ParamBlock | None:
        now = self.clock()
        self.expire(now)
        keyed = self.auth is not None
        if name == "ParamHeader":
            if self._header is not None:
                self.rejects["truncated"] += 1  # a new header aborts an unfinished block
            self._reset()
            self._header, self._t_last, self._discard = signals, now, False
            return None
        if name not in ("ParamData", "ParamFresh", "ParamAuth") or (
                not keyed and name != "ParamData"):
            return None  # without a key, freshness and tag are ignored: CRC alone
        if self._header is None:
            if not self._discard:
                self._reject("truncated")  # a piece of a block whose header was not heard
            return None
        self._t_last = now
        if name == "ParamFresh":
            if self._segs or self._fresh is not None:
                self._reject("truncated")
                return None
            self._fresh = int(signals["BlockFreshness"])
            return None
        if name == "ParamAuth":
            if self._payload is None:
                self._reject("truncated")  # a tag before the last segment
                return None
            return self._finish(self._payload, running_version, int(signals["BlockTag"]))
        n_values = int(self._header["BlockNValues"])
        n_seg = -(-8 * n_values // SEG_BYTES)
        idx = int(signals["SegIndex"])
        if idx != len(self._segs) + 1 or idx > n_seg:
            self._reject("truncated")  # a missing, repeated or extra segment
            return None
        self._segs.append(int(signals["SegData"]))
        if idx < n_seg:
            return None
        payload = b"".join(s.to_bytes(SEG_BYTES, "little") for s in self._segs)[:8 * n_values]
        h = self._header
        if block_crc32(int(h["BlockVersion"]), int(h["BlockPolicy"]), payload) != \
                int(h["BlockCrc32"]):
            self._reject("bad_crc")
            return None
        if not keyed:
            return self._finish(payload, running_version, None)
        if self._fresh is None:
            self._reject("bad_tag")  # no ParamFresh: an unauthenticated block
            return None
        self._payload = payload  # wait for its ParamAuth
        return None

    def _finish(self, payload: bytes, running_version: int, tag: int | None) -> ParamBlock | None:
        h, fresh = self._header, self._fresh
        version, policy = int(h["BlockVersion"]), int(h["BlockPolicy"])
        n_values = int(h["BlockNValues"])
        auth = self.auth
        if auth is not None and not auth.key.verify(tag, version, policy, n_values,
                                                    int(h["BlockCrc32"]), fresh, payload):
            self._reject("bad_tag")
            return None
        if version <= running_version or (auth is not None and fresh <= auth.store.highest):
            self._reject("stale")
            return None
        kind = BLOCK_POLICIES.get(policy)
        theta = struct.unpack(f"<{n_values}d", payload)
        if (kind is None or kind[1] != n_values
                or not all(math.isfinite(v) and abs(v) <= THETA_ABS_MAX for v in theta)
                or not all(v > 0.0 for v in theta[:6])
                or (self.check is not None and self.check(theta) is not None)):
            self._reject("out_of_range")
            return None
        if auth is not None:
            try:
                auth.store.accept(fresh)  # recorded before the block can run
            except OSError:
                self._reject("state_error")
                return None
        self._reset()
        self.accepted += 1
        return ParamBlock(version, kind[0], theta, fresh if auth is not None else None)
