"""Two OS processes on vcan0 through python-can's socketcan interface: frames and round trips."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest
from echo_peer import REQUEST_EXT, REQUEST_STD, STOP_ID, reply_id

from bench.guest import guest

pytestmark = pytest.mark.vcan

PEER = Path(__file__).with_name("echo_peer.py")
REPLY_TIMEOUT_S = 5.0
ROUND_TRIPS = 200
# On a real kernel a 10 ms control cycle needs round trips well inside it; under qemu TCG (25x and
# more slower, on a shared 2-core host) the guest only shows that frames keep flowing.
MEDIAN_BOUND_MS = 100.0 if os.environ.get(guest.GUEST_ENV) == "1" else 5.0


@pytest.fixture(scope="module")
def echo_peer() -> Iterator[subprocess.Popen[str]]:
    """The echo peer, running as its own process until the module is done."""
    peer = subprocess.Popen([sys.executable, str(PEER), "vcan0"], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert peer.stdout is not None
        assert peer.stdout.readline().strip() == "ready", f"echo peer exited with {peer.poll()}"
        yield peer
    finally:
        with can.Bus(interface="socketcan", channel="vcan0") as bus:
            bus.send(can.Message(arbitration_id=STOP_ID, is_extended_id=False))
        try:
            peer.wait(timeout=30)
        except subprocess.TimeoutExpired:
            peer.kill()
            peer.wait()


@pytest.fixture
def client(open_bus: Callable[..., can.BusABC]) -> can.BusABC:
    """A bus that receives only the peer's replies (kernel filters)."""
    return open_bus(can_filters=[
        {"can_id": reply_id(REQUEST_STD), "can_mask": 0x7FF, "extended": False},
        {"can_id": reply_id(REQUEST_EXT), "can_mask": 0x1FFF_FFFF, "extended": True},
    ])


def exchange(bus: can.BusABC, request: can.Message) -> can.Message:
    """Send one request, wait for its reply."""
    bus.send(request)
    reply = bus.recv(timeout=REPLY_TIMEOUT_S)
    assert reply is not None, f"no reply to {request} within {REPLY_TIMEOUT_S} s"
    return reply


def test_frames_cross_between_processes(echo_peer: subprocess.Popen[str],
                                        client: can.BusABC) -> None:
    for length in range(9):
        for arbitration_id, extended in ((REQUEST_STD, False), (REQUEST_EXT, True)):
            data = bytes((length * 31 + i) & 0xFF for i in range(length))
            reply = exchange(client, can.Message(arbitration_id=arbitration_id,
                                                 is_extended_id=extended, data=data))
            assert (reply.arbitration_id, reply.is_extended_id, bytes(reply.data)) == (
                reply_id(arbitration_id), extended, data)
            assert reply.channel == "vcan0"


def test_round_trip_timing(echo_peer: subprocess.Popen[str], client: can.BusABC,
                           timing_note: Callable[[str], None]) -> None:
    trips_ms = []
    for i in range(ROUND_TRIPS):
        request = can.Message(arbitration_id=REQUEST_STD, is_extended_id=False,
                              data=i.to_bytes(2, "little"))
        start = time.perf_counter()
        reply = exchange(client, request)
        trips_ms.append((time.perf_counter() - start) * 1e3)
        assert bytes(reply.data) == bytes(request.data), "replies out of order"
    trips_ms.sort()
    median, p95 = statistics.median(trips_ms), trips_ms[int(0.95 * len(trips_ms))]
    timing_note(f"two-process round trip on vcan0 over {ROUND_TRIPS}: median {median:.2f} ms, "
                f"p95 {p95:.2f} ms, max {trips_ms[-1]:.2f} ms")
    assert median < MEDIAN_BOUND_MS, f"median round trip {median:.2f} ms"
