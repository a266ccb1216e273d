"""The ``bus`` fixture of the shared bus suite: one BusConfig per param of buses.BUSES.

The host run (`pytest -m "not vcan"`) takes the virtual half, `bench vcan test` the socketcan half
(``pytest --confcutdir tests/bus -m vcan tests/bus tests/vcan``: tests/conftest.py, with its
numba-heavy fixtures, is not loaded there, so nothing here may need it).
"""

from __future__ import annotations

import pytest
from buses import BUSES

from bench.vcan import require_channel
from dbc.bus import BusConfig, resolve_bus


@pytest.fixture(params=BUSES)
def bus(request: pytest.FixtureRequest) -> BusConfig:
    """The bus under test (python-can's back2back style); SocketCAN is checked first: skipped on a
    host without vcan0, a failure inside the guest."""
    interface, channel = request.param
    if interface == "socketcan":
        require_channel(channel)
    return resolve_bus(interface, channel)
