"""The plant node suite (tests/plant_node_suite.py) over python-can's virtual bus;
tests/vcan/test_vcan_plant_node.py runs the same tests on SocketCAN."""

from __future__ import annotations

import pytest

from dbc.bus import BusConfig, resolve_bus
from tests.plant_node_suite import PlantNodeSuite


class TestPlantNodeOnVirtualBus(PlantNodeSuite):
    hears_unknown_ids = True  # python-can's virtual bus does not filter

    @pytest.fixture
    def bus(self) -> BusConfig:
        return resolve_bus("virtual")
