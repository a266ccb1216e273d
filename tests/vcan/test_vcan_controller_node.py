"""The controller node suite (tests/controller_node_suite.py) on real SocketCAN vcan0.

The C node (controller/c/, its own process on a raw socket with kernel filters) gets every test:
lockstep with the plant emulator (kw2 and rlmcmc, energies bit for bit those of the offline
simulator), faulty frames, stale measurements, a SIGKILL mid-run. The Python node (a thread of
this process, python-can's socketcan interface) gets the scripted-plant tests. On the virtual
bus, tests/test_controller_node.py runs every test on the Python node."""

from __future__ import annotations

import pytest

from controller.c.build import ensure_built
from dbc.bus import BusConfig
from tests.controller_node_suite import (
    CController,
    ControllerNodeSuite,
    PythonController,
    ScriptedPlantSuite,
    started,
)

pytestmark = pytest.mark.vcan

CHANNEL = "vcan0"


@pytest.fixture
def bus() -> BusConfig:
    return BusConfig("socketcan", CHANNEL, "arguments")


class TestCNodeOnVcan0(ControllerNodeSuite):
    @pytest.fixture
    def controller(self):
        program = str(ensure_built().node)  # built by the pre-warm of `bench vcan test`
        return lambda spec="kw2", key_file=None: started(
            CController(program, CHANNEL, spec, key_file))


class TestPythonNodeOnVcan0(ScriptedPlantSuite):
    """Only the scripted-plant tests: the vcan suite's three-process bench run
    (test_vcan_bench.py) already checks the Python node's lockstep energies and SIGKILL on
    SocketCAN."""

    @pytest.fixture
    def controller(self, bus: BusConfig):
        return lambda spec="kw2", key_file=None: started(PythonController(bus, spec, key_file))
