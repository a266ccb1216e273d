"""The one frame-validation rule of the bus, shared by every node (:class:`dbc.codec.Decoder`)
and the recorder's decoded channels (:class:`dbc.mcap_format.FrameDecoder`).

A frame of a DBC message is valid when, in this order:

1. ``bad_dlc``: it is a classic CAN frame (not FD) whose payload has exactly the message's
   length and whose DLC says so;
2. ``out_of_range``: cantools decodes it (no truncated or excess bytes), and every signal that
   has a [min, max] in the DBC lies within it, with half a quantisation step of slack (a raw
   integer r decodes to r * scale, which may miss a decimal bound by an ulp; no raw value lies
   strictly between a bound and half a step beyond it, so the slack never admits a value the DBC
   excludes). Non-finite values are out of range.

The E2E checks (CRC-8, alive counter) of protected frames come on top, in :mod:`dbc.codec`.
"""

from __future__ import annotations

from typing import NamedTuple

import can
import cantools

# the reasons a frame fails the rule, one name each wherever frames are counted (nodes, recorder)
BAD_DLC = "bad_dlc"            # rule 1
OUT_OF_RANGE = "out_of_range"  # rule 2 (decode or range)
FRAME_REJECT_REASONS = (BAD_DLC, OUT_OF_RANGE)


class Limit(NamedTuple):
    """A signal's accepted range [lo, hi] including the slack, and the DBC's own [min, max]."""

    signal: str
    lo: float
    hi: float
    minimum: float
    maximum: float


def limits(message: cantools.database.can.Message,
           skip: frozenset[str] | set[str] = frozenset()) -> tuple[Limit, ...]:
    """The range checks of one message's signals (those with a DBC min and max, but ``skip``)."""
    out = []
    for s in message.signals:
        if s.name in skip or s.minimum is None or s.maximum is None:
            continue
        slack = 0.0 if s.is_float else 0.5 * abs(s.scale)
        out.append(Limit(s.name, s.minimum - slack, s.maximum + slack, s.minimum, s.maximum))
    return tuple(out)


def length_ok(message: cantools.database.can.Message, msg: can.Message) -> bool:
    """Rule 1: a classic frame with exactly the message's payload length."""
    return (not msg.is_fd and len(msg.data) == message.length and msg.dlc == message.length)


def in_range(value: float, limit: Limit) -> bool:
    """Rule 2 for one decoded value (a number; NaN and inf fail the comparison)."""
    return limit.lo <= value <= limit.hi
