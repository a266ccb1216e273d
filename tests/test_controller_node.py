"""The controller fault suite (tests/controller_node_suite.py) on the Python node over python-can's
virtual bus; tests/vcan/test_vcan_controller_node.py runs the same tests on SocketCAN."""

from __future__ import annotations

import pytest

from dbc.bus import BusConfig, resolve_bus
from tests.controller_node_suite import ControllerNodeSuite, PythonController, started


class TestPythonNodeOnVirtualBus(ControllerNodeSuite):
    @pytest.fixture
    def bus(self) -> BusConfig:
        return resolve_bus("virtual")

    @pytest.fixture
    def controller(self, bus: BusConfig):
        return lambda spec="kw2", key_file=None: started(PythonController(bus, spec, key_file))
