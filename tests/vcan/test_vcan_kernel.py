"""What the kernel does for the bench: CAN_RAW filters, separate buses, the broadcast manager,
and an independent listener (candump) that sees exactly the frames python-can sent."""

from __future__ import annotations

import itertools
import queue
import select
import shutil
import socket
import statistics
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest
from can.interfaces.socketcan.constants import CAN_EFF_FLAG, CAN_RAW_FILTER, SOL_CAN_RAW
from can.interfaces.socketcan.socketcan import CyclicSendTask

pytestmark = pytest.mark.vcan

OpenBus = Callable[..., can.BusABC]
QUIET_S = 0.3  # no frame for this long: the bus is drained
CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame
CAN_ID_MASK = 0x1FFF_FFFF
PROBE_ID = 0x7FE
CANDUMP = shutil.which("candump")


def drain(bus: can.BusABC, quiet_s: float = QUIET_S) -> list[can.Message]:
    """Every frame ``bus`` receives until it has been quiet for ``quiet_s``."""
    frames = []
    while (msg := bus.recv(timeout=quiet_s)) is not None:
        frames.append(msg)
    return frames


def raw_frames(sock: socket.socket, quiet_s: float = QUIET_S) -> list[tuple[int, bytes]]:
    """(can_id with flags, data) of what the kernel queued on ``sock``, read below python-can."""
    frames = []
    while select.select([sock], [], [], quiet_s)[0]:
        can_id, length, data = CAN_FRAME.unpack(sock.recv(CAN_FRAME.size))
        frames.append((can_id, data[:length]))
    return frames


def key(msg: can.Message) -> tuple[int, bool, bool, int, bytes]:
    """What must survive a trip over the bus."""
    return (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data))


def test_filtered_socket_gets_only_its_ids_from_the_kernel(open_bus: OpenBus) -> None:
    wanted = {"can_id": 0x123, "can_mask": 0x7FF, "extended": False}
    filtered, control, sender = open_bus(can_filters=[wanted]), open_bus(), open_bus()
    assert filtered._is_filtered, "python-can fell back to filtering in user space"
    installed = filtered.socket.getsockopt(SOL_CAN_RAW, CAN_RAW_FILTER, 64)
    assert struct.unpack("=2I", installed) == (0x123, 0x7FF | CAN_EFF_FLAG)

    foreign = [can.Message(arbitration_id=0x124, is_extended_id=False, data=b"\x01"),
               can.Message(arbitration_id=0x523, is_extended_id=False, data=b"\x02"),
               can.Message(arbitration_id=0x123, is_extended_id=True, data=b"\x03")]
    match = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x04")
    for msg in [*foreign, match]:
        sender.send(msg)

    assert [key(m) for m in drain(control)] == [key(m) for m in [*foreign, match]]
    # Read from the socket itself: whatever is queued there got past the kernel's filter.
    assert raw_frames(filtered.socket) == [(0x123, b"\x04")]


def test_vcan1_is_a_separate_bus(open_bus: OpenBus, vcan1: str) -> None:
    on0, on1 = open_bus("vcan0"), open_bus(vcan1)
    send0, send1 = open_bus("vcan0"), open_bus(vcan1)
    send0.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=b"zero"))
    send1.send(can.Message(arbitration_id=0x201, is_extended_id=False, data=b"one"))
    assert [(m.arbitration_id, m.channel) for m in drain(on0)] == [(0x200, "vcan0")]
    assert [(m.arbitration_id, m.channel) for m in drain(on1)] == [(0x201, vcan1)]


def test_send_periodic_runs_in_the_broadcast_manager(open_bus: OpenBus,
                                                     timing_note: Callable[[str], None]) -> None:
    period_s = 0.010
    sender = open_bus()
    listener = open_bus(can_filters=[{"can_id": 0x321, "can_mask": 0x7FF, "extended": False}])
    first = can.Message(arbitration_id=0x321, is_extended_id=False, data=bytes(8))
    task = sender.send_periodic(first, period_s)
    assert isinstance(task, CyclicSendTask), "not the kernel's broadcast manager (can-bcm)"
    time.sleep(0.5)
    task.modify_data(can.Message(arbitration_id=0x321, is_extended_id=False, data=b"\xff" * 8))
    time.sleep(0.5)
    task.stop()
    frames = drain(listener)

    payloads = [bytes(m.data) for m in frames]
    switch = payloads.index(b"\xff" * 8)
    assert set(payloads[:switch]) == {bytes(8)} and set(payloads[switch:]) == {b"\xff" * 8}
    gaps_ms = [(b.timestamp - a.timestamp) * 1e3 for a, b in itertools.pairwise(frames)]
    median = statistics.median(gaps_ms)
    timing_note(f"send_periodic every {period_s * 1e3:g} ms: {len(frames)} frames in ~1 s, "
                f"median gap {median:.2f} ms, max {max(gaps_ms):.2f} ms")
    # the period is the kernel's timer, the spread the host's (a guest under TCG on a loaded
    # host stalls): a bound only a broken or absent cyclic task misses
    assert 0.5 * period_s * 1e3 < median < 2.0 * period_s * 1e3
    assert len(frames) >= 20, "the broadcast manager skipped most periods"


class Candump:
    """``candump -L`` as a separate process, its lines collected by a thread."""

    def __init__(self, channel: str) -> None:
        assert CANDUMP is not None
        self.proc = subprocess.Popen([CANDUMP, "-L", channel], stdout=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._collect, daemon=True).start()

    def _collect(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)

    def wait_listening(self, bus: can.BusABC, timeout_s: float = 30.0) -> None:
        """Send probe frames until candump prints one: from then on it sees every frame."""
        deadline = time.monotonic() + timeout_s
        while self.lines.empty():
            assert time.monotonic() < deadline, "candump never saw a probe frame"
            bus.send(can.Message(arbitration_id=PROBE_ID, is_extended_id=False))
            time.sleep(0.05)

    def wait_frames(self, count: int, timeout_s: float = 10.0) -> None:
        """Wait until candump printed ``count`` frames besides the probes."""
        probe = f" {PROBE_ID:03X}#"
        deadline = time.monotonic() + timeout_s
        while sum(probe not in line for line in list(self.lines.queue)) < count:
            if time.monotonic() > deadline:
                return
            time.sleep(0.05)

    def stop(self) -> list[str]:
        """Terminate candump; every line it printed."""
        self.proc.terminate()
        self.proc.wait(timeout=10)
        return list(self.lines.queue)


@pytest.fixture
def candump() -> Iterator[Candump]:
    if CANDUMP is None:
        pytest.skip("candump is missing: apt-get install can-utils")
    dump = Candump("vcan0")
    yield dump
    if dump.proc.poll() is None:
        dump.proc.kill()


def test_candump_sees_exactly_what_python_can_sent(open_bus: OpenBus, candump: Candump,
                                                   tmp_path: Path) -> None:
    sent = [can.Message(arbitration_id=0x200 + n, is_extended_id=False, data=bytes(range(n)))
            for n in range(9)]
    sent += [can.Message(arbitration_id=0x1ABC_DE00 + n, is_extended_id=True,
                         data=bytes([0xA5] * n)) for n in (0, 3, 8)]
    sent.append(can.Message(arbitration_id=0x2F0, is_extended_id=False, is_remote_frame=True))
    bus = open_bus()
    candump.wait_listening(bus)
    for msg in sent:
        bus.send(msg)
    candump.wait_frames(len(sent))
    time.sleep(QUIET_S)  # room for a frame that should not be there
    log = tmp_path / "candump.log"
    log.write_text("".join(candump.stop()))

    dumped = [m for m in can.LogReader(log) if m.arbitration_id != PROBE_ID]
    assert [key(m) for m in dumped] == [key(m) for m in sent]
    assert {m.channel for m in dumped} == {"vcan0"}
