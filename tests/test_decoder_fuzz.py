"""Random frames never crash a decoder or a node's listener, and every one is accounted for."""

from __future__ import annotations

import can
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.node import ControllerNode
from controller.policies import kw2_policy
from controller.runtime import ControllerRuntime
from dbc.bus import resolve_bus
from dbc.codec import Decoder, Encoder
from dbc.database import database
from plant_emulator.node import PlantNode
from plant_emulator.params import PlantParams
from plant_emulator.plant import Plant

KNOWN_IDS = [m.frame_id for m in database().messages]

frames = st.builds(
    lambda fid, ext, data, remote, err, fd: can.Message(
        arbitration_id=fid, is_extended_id=ext, data=data, is_remote_frame=remote and not fd,
        is_error_frame=err, is_fd=fd),
    fid=st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF)),
    ext=st.booleans() | st.just(False),
    data=st.binary(min_size=0, max_size=8),
    remote=st.sampled_from([False] * 9 + [True]),
    err=st.sampled_from([False] * 9 + [True]),
    fd=st.sampled_from([False] * 9 + [True]),
)


def _valid_e2e_frames():
    """Frames with a correct CRC but arbitrary signal values (what a buggy peer could send)."""
    enc = Encoder()
    db = database()

    @st.composite
    def build(draw):
        m = draw(st.sampled_from([m for m in db.messages]))
        values = {}
        for s in m.signals:
            if s.name.endswith("_CRC") or s.name.endswith("_Counter"):
                continue
            lo = s.minimum if s.minimum is not None else 0
            hi = s.maximum if s.maximum is not None else 1
            raw = draw(st.integers(-(2 ** (s.length - 1)) if s.is_signed else 0,
                                   2 ** (s.length - 1) - 1 if s.is_signed else 2 ** s.length - 1))
            values[s.name] = raw * s.scale if draw(st.booleans()) else \
                draw(st.floats(float(lo), float(hi), allow_nan=False).filter(
                    lambda v, lo=lo, hi=hi: lo <= v <= hi))
            if s.scale == 1 and not s.is_float:
                values[s.name] = int(round(values[s.name]))
        try:
            return enc.encode(m.name, values, strict=False,
                              counter=draw(st.integers(0, 15)) if draw(st.booleans()) else None)
        except Exception:  # noqa: BLE001 - value does not fit the raw field: send garbage instead
            return can.Message(arbitration_id=m.frame_id, is_extended_id=False,
                               data=draw(st.binary(min_size=8, max_size=8)))

    return build()


@settings(max_examples=600, deadline=None)
@given(st.lists(frames | _valid_e2e_frames(), min_size=1, max_size=40))
def test_decoder_never_raises_and_counts_every_frame(batch):
    dec = Decoder()
    for msg in batch:
        dec.decode(msg)
    assert dec.received == len(batch)
    assert dec.accepted + dec.rejected + dec.ignored == len(batch)


def _nodes():
    bus = resolve_bus("virtual")  # never opened: send() without a bus is a no-op
    params = PlantParams()
    wind = np.full(params.steps_per_control * 50 + 1, 9.0)
    plant = PlantNode(bus, Plant(params, wind, 0), mode="lockstep")
    ctrl = ControllerNode(bus, ControllerRuntime(kw2_policy(params), params))
    return plant, ctrl


PLANT, CTRL = _nodes()


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames | _valid_e2e_frames(), min_size=1, max_size=30))
def test_nothing_a_peer_sends_crashes_a_node(batch):
    for node in (PLANT, CTRL):
        before = node.decoder.received
        for msg in batch:
            node.on_message_received(msg)
        assert node.listener_errors == 0
        assert node.decoder.received - before == len(batch)
