"""The controller fault suite (tests/controller_faults.py) on real SocketCAN vcan0: the C node
(controller/c/, its own process on a raw socket with kernel filters) and the Python node (a thread
of this process, on python-can's socketcan interface), each against a scripted plant. On the
virtual bus, tests/test_controller_faults.py runs the same tests on the Python node."""

from __future__ import annotations

import pytest

from controller.c.build import ensure_built
from dbc.bus import BusConfig
from tests.controller_faults import CController, ControllerFaultSuite, PythonController

pytestmark = pytest.mark.vcan

CHANNEL = "vcan0"


@pytest.fixture
def bus() -> BusConfig:
    return BusConfig("socketcan", CHANNEL, "arguments")


class TestCNodeOnVcan0(ControllerFaultSuite):
    @pytest.fixture
    def controller(self):
        program = str(ensure_built().node)  # built by the pre-warm of `bench vcan test`
        return lambda: self.started(CController(program, CHANNEL))


class TestPythonNodeOnVcan0(ControllerFaultSuite):
    @pytest.fixture
    def controller(self, bus: BusConfig):
        return lambda: self.started(PythonController(bus))
