"""The buses of the shared bus suite (tests/bus/), as pytest params of the ``bus`` fixture.

Like python-can's back2back tests, one suite runs on every bus:

* ``virtual``: python-can's in-process virtual bus, on any host (`pytest -m "not vcan"`);
* ``socketcan-vcan0``: the kernel's vcan0 through python-can's socketcan interface, marked
  ``vcan``: `bench vcan test` runs it where SocketCAN is (a host kernel with vcan0, else the qemu
  guest of `bench vm`, docs/testing-without-kernel-can.md).

On both the nodes are threads of the test process (several socketcan Bus objects in one process
are separate CAN_RAW sockets), so the tick hooks of the fault injection act at the same ticks;
separate node processes are tests/vcan/'s.

A run on SocketCAN may be shorter, or wait longer for a command (:func:`per_bus`): the guest runs
Python ~25x slower than the host under qemu TCG. The assertions are the same on both buses.
"""

from __future__ import annotations

import pytest

from dbc.bus import BusConfig

VIRTUAL = pytest.param(("virtual", None), id="virtual")
SOCKETCAN = pytest.param(("socketcan", "vcan0"), id="socketcan-vcan0", marks=pytest.mark.vcan)
BUSES = [VIRTUAL, SOCKETCAN]
# The lockstep wait for a command, in runs that assert no tick ever timed out: a wait ends when
# the command is there, so it costs nothing when all is well and keeps a loaded host or the guest
# (round trips of 30 to 70 ms there with the host's cores busy) from timing a tick out.
PATIENT_LOCKSTEP_S = 5.0


def on_kernel(bus: BusConfig) -> bool:
    """Whether ``bus`` is SocketCAN, where the kernel filters each node's frames by ID."""
    return bus.interface == "socketcan"


def per_bus(bus: BusConfig, virtual: float, socketcan: float) -> float:
    """A run's figure (duration, wait) on ``bus``: ``socketcan`` on SocketCAN, else ``virtual``."""
    return socketcan if on_kernel(bus) else virtual
