"""Tests marked `vcan` need real SocketCAN: they run where the kernel has it, never silently skip.

Where AF_CAN works and vcan0 is up (a kernel with vcan, after `bench vcan up vcan0 vcan1` as
root) they run on the host. Elsewhere each is skipped with the reason. Inside the `bench vm`
guest, which always has vcan0 and vcan1, a missing interface is a failure. `bench vcan test`
chooses between host and guest.
"""

from __future__ import annotations

import functools
import os
import socket
import struct
from collections.abc import Callable, Iterable, Iterator

import can
import pytest

from bench.guest import guest
from dbc.bus import grow_socket_receive_buffer

TIMINGS = pytest.StashKey[list[str]]()


@functools.cache
def _problem(channel: str) -> str | None:
    return guest.socketcan_problem(channel)


def require_channel(channel: str) -> None:
    """Skip (on a host) or fail (in the guest) unless SocketCAN works on ``channel``."""
    problem = _problem(channel)
    if problem is None:
        return
    if os.environ.get(guest.GUEST_ENV) == "1":
        pytest.fail(f"the bench vm guest must have {channel}, but: {problem}")
    pytest.skip(f"needs SocketCAN: {problem}; `bench vcan test` runs these inside a qemu guest")


def raw_can_socket(channel: str, ids: Iterable[int], queue_bytes: int = 4 << 20,
                   timeout_s: float = 0.2) -> socket.socket:
    """A bare CAN_RAW socket (not python-can: under TCG a listener must keep up with the run)
    bound to ``channel``, receiving only the standard-ID data frames ``ids`` (kernel filters),
    with a ``queue_bytes`` receive queue (room for a whole run; as root beyond rmem_max)."""
    sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, b"".join(
        struct.pack("=II", i, 0x7FF | socket.CAN_EFF_FLAG) for i in ids))
    grow_socket_receive_buffer(sock, queue_bytes)
    sock.settimeout(timeout_s)
    sock.bind((channel,))
    return sock


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Check vcan0 before any fixture of a `vcan` test starts a peer."""
    if item.get_closest_marker("vcan") is not None:
        require_channel("vcan0")


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter,
                            config: pytest.Config) -> None:
    """Show the frame timings the tests measured (before pytest's closing line)."""
    notes = config.stash.get(TIMINGS, [])
    if notes:
        terminalreporter.section("vcan timings")
        for note in notes:
            terminalreporter.write_line(note)


@pytest.fixture
def timing_note(request: pytest.FixtureRequest) -> Callable[[str], None]:
    """Record one line for the `vcan timings` section of the terminal summary."""
    return request.config.stash.setdefault(TIMINGS, []).append


@pytest.fixture
def vcan1() -> str:
    """The second virtual bus, for isolation tests."""
    require_channel("vcan1")
    return "vcan1"


@pytest.fixture
def open_bus() -> Iterator[Callable[..., can.BusABC]]:
    """Open python-can socketcan buses (``open_bus(channel="vcan0", **kwargs)``), shut after."""
    buses: list[can.BusABC] = []

    def open_(channel: str = "vcan0", **kwargs: object) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=channel, **kwargs)
        buses.append(bus)
        return bus

    yield open_
    for bus in buses:
        bus.shutdown()
