"""The plant node suite (tests/plant_node_suite.py) on real SocketCAN vcan0: the plant emulator
(a thread of this process, python-can's socketcan interface, kernel filters) against a scripted
controller. On the virtual bus, tests/test_plant_node.py runs the same tests."""

from __future__ import annotations

import pytest

from dbc.bus import BusConfig
from tests.plant_node_suite import PlantNodeSuite

pytestmark = pytest.mark.vcan


class TestPlantNodeOnVcan0(PlantNodeSuite):
    hears_unknown_ids = False  # the plant node's kernel filters drop them

    @pytest.fixture
    def bus(self) -> BusConfig:
        return BusConfig("socketcan", "vcan0", "arguments")
