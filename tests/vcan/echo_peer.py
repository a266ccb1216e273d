"""Echo peer for the vcan tests: a separate OS process on a SocketCAN channel.

``python echo_peer.py CHANNEL`` opens its own python-can socketcan bus with a kernel filter for
the request IDs, prints ``ready``, then answers every request frame with the same data (and the
same ID format) on ID + 1. It exits on a STOP_ID frame, or after IDLE_S without a request.
"""

from __future__ import annotations

import sys

import can

REQUEST_STD = 0x100
REQUEST_EXT = 0x18DA_F100
STOP_ID = 0x7FF
IDLE_S = 60.0


def reply_id(arbitration_id: int) -> int:
    """The ID the peer answers a request on."""
    return arbitration_id + 1


def serve(channel: str) -> int:
    """Echo until told to stop; 1 if it went idle first."""
    filters = [
        {"can_id": REQUEST_STD, "can_mask": 0x7FF, "extended": False},
        {"can_id": REQUEST_EXT, "can_mask": 0x1FFF_FFFF, "extended": True},
        {"can_id": STOP_ID, "can_mask": 0x7FF, "extended": False},
    ]
    with can.Bus(interface="socketcan", channel=channel, can_filters=filters) as bus:
        print("ready", flush=True)
        while (request := bus.recv(timeout=IDLE_S)) is not None:
            if request.arbitration_id == STOP_ID:
                return 0
            bus.send(can.Message(arbitration_id=reply_id(request.arbitration_id),
                                 is_extended_id=request.is_extended_id, data=request.data))
    return 1


if __name__ == "__main__":
    sys.exit(serve(sys.argv[1]))
