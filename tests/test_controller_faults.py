"""The controller fault suite (tests/controller_faults.py) on the Python node over python-can's
virtual bus; tests/vcan/test_vcan_controller_faults.py runs the same tests on SocketCAN."""

from __future__ import annotations

import pytest

from dbc.bus import BusConfig, resolve_bus
from tests.controller_faults import ControllerFaultSuite, PythonController


class TestPythonNodeOnVirtualBus(ControllerFaultSuite):
    @pytest.fixture
    def bus(self) -> BusConfig:
        return resolve_bus("virtual")

    @pytest.fixture
    def controller(self, bus: BusConfig):
        return lambda: self.started(PythonController(bus))
