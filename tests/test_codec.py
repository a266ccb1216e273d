"""The DBC (dbc/vawt.dbc) and dbc/codec.py: scaling = Quantisation, exact rounding, E2E, rejects."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.auth import ParamKey
from dbc.bus import BusConfig, LightCopyVirtualBus, drain, received
from dbc.codec import MAX_LOST, REJECT_REASONS, Decoder, Encoder
from dbc.database import (
    BLOCK_POLICIES,
    DBC_PATH,
    FAULT_BITS,
    HEALTH_BITS,
    PARAM_MESSAGES,
    POLICY_IDS,
    THETA_SIZES,
    cycle_time_s,
    database,
    value_table_kind,
)
from dbc.paramblock import BLOCK_REJECT_REASONS, ParamAssembler, param_block_frames
from dbc.protocol import SAFE_AFTER_TICKS
from plant_emulator.params import Quantisation

E2E = ("CtrlCommand", "PlantMeasA", "PlantMeasB", "PlantStatus", "CtrlStatus")


def test_dbc_scaling_equals_bus_quantisation():
    q = Quantisation()
    db = database()
    for msg, sig, quantum in (("PlantMeasA", "U_w", q.u_w_m_s), ("PlantMeasA", "Omega_r", q.omega_rad_s),
                              ("PlantMeasB", "I_L", q.i_l_a), ("PlantMeasB", "V_L", q.v_l_v),
                              ("CtrlCommand", "I_L_ref", q.i_ref_a)):
        s = db.get_message_by_name(msg).get_signal_by_name(sig)
        assert s.scale == quantum, (msg, sig)
        assert s.offset == 0, (msg, sig)
        assert s.is_signed and s.length == 16


def test_every_frame_of_the_spec_with_units_cycle_times_and_comments():
    db = database()
    names = {m.name for m in db.messages}
    assert {"PlantMeasA", "PlantMeasB", "PlantStatus", "CtrlCommand", "CtrlStatus", "ParamHeader",
            "ParamData", "ParamFresh", "ParamAuth"} <= names
    for m in db.messages:
        assert m.length == 8 and not m.is_extended_frame and not m.is_fd
        assert m.comment, m.name
    for name in ("PlantMeasA", "PlantMeasB", "PlantStatus", "CtrlCommand"):
        assert cycle_time_s(name) == 0.01
    assert cycle_time_s("CtrlStatus") == 0.1
    units = {s.name: s.unit for m in db.messages for s in m.signals}
    assert units["U_w"] == "m/s" and units["Omega_r"] == "rad/s" and units["I_L"] == "A"
    assert units["V_L"] == "V" and units["I_L_ref"] == "A"
    status = {s.name for s in db.get_message_by_name("PlantStatus").signals}
    assert {"PlantMode", "Faults", "Tick"} <= status
    cstatus = {s.name for s in db.get_message_by_name("CtrlStatus").signals}
    assert {"dU_w_dt", "dOmega_r_dt", "PolicyId", "ParamVersion", "Health"} <= cstatus
    assert "TickEcho" in {s.name for s in db.get_message_by_name("CtrlCommand").signals}
    for name in E2E:
        sigs = {s.name for s in db.get_message_by_name(name).signals}
        assert {f"{name}_CRC", f"{name}_Counter"} <= sigs


def test_value_tables_are_the_dbcs_and_every_copy_matches_them():
    """PolicyId, Faults and Health: VAL_ tables in the DBC (the one source), read by cantools; the
    numba kernels' fault bits are the one copy (plain ints), tied here."""
    from plant_emulator import kernels
    from plant_emulator.plant import FAULT_NAMES

    db = database()
    status = db.get_message_by_name("PlantStatus")
    cstatus = db.get_message_by_name("CtrlStatus")
    kinds = {s.name: value_table_kind(s) for m in db.messages for s in m.signals if s.choices}
    assert kinds == {"PlantMode": "Names", "TimingMode": "Names", "Faults": "Bits",
                     "PolicyId": "Numbers", "Health": "Bits"}
    assert POLICY_IDS == {str(n): v for v, n in cstatus.get_signal_by_name("PolicyId").choices.items()}
    assert FAULT_BITS == {"overspeed": kernels.F_OVERSPEED, "overvoltage": kernels.F_OVERVOLTAGE,
                          "command_timeout": kernels.F_CMD_TIMEOUT}
    assert FAULT_NAMES == {bit: name for name, bit in FAULT_BITS.items()}
    for message, name, table in ((status, "Faults", FAULT_BITS), (cstatus, "Health", HEALTH_BITS)):
        # every mask one bit, and the DBC's range holds exactly their sums
        assert all(v > 0 and not v & (v - 1) for v in table.values())
        assert message.get_signal_by_name(name).maximum == sum(table.values())
    header = db.get_message_by_name("ParamHeader").get_signal_by_name("BlockPolicy")
    assert (header.minimum, header.maximum) == (min(BLOCK_POLICIES), max(BLOCK_POLICIES))
    assert not set(THETA_SIZES) - set(POLICY_IDS)


def test_the_dbc_comment_of_the_plant_states_the_safe_law_constant():
    plant = next(n for n in database().nodes if n.name == "Plant")
    assert f"after {SAFE_AFTER_TICKS} periods without one" in plant.comment


def test_cantools_dump_shows_the_dbc_cleanly():
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stderr.strip() == ""
    for name in E2E + PARAM_MESSAGES:
        assert f"Name:           {name}" in out.stdout
    assert "Cycle time:     10 ms" in out.stdout


def _quantised(x: float, q: float) -> float:
    """What the plant's measure kernel and the controller runtime put on the bus."""
    return round(x / q) * q


@settings(max_examples=300, deadline=None)
@given(u=st.floats(-9.9, 99.0), w=st.floats(-9.9, 149.0), i=st.floats(-4.9, 29.0),
       v=st.floats(-9.9, 249.0), iref=st.floats(0.0, 29.9))
def test_bus_round_trip_is_bit_identical_to_offline_quantisation(u, w, i, v, iref):
    q = Quantisation()
    enc, dec = Encoder(), Decoder()
    za = (_quantised(u, q.u_w_m_s), _quantised(w, q.omega_rad_s))
    zb = (_quantised(i, q.i_l_a), _quantised(v, q.v_l_v))
    a = dec.decode(enc.encode("PlantMeasA", {"U_w": za[0], "Omega_r": za[1], "MeasA_Tick16": 7}))
    b = dec.decode(enc.encode("PlantMeasB", {"I_L": zb[0], "V_L": zb[1], "MeasB_Tick16": 7}))
    c = dec.decode(enc.encode("CtrlCommand", {"I_L_ref": _quantised(iref, q.i_ref_a),
                                              "TickEcho": 7}))
    assert a[1]["U_w"] == za[0] and a[1]["Omega_r"] == za[1]
    assert b[1]["I_L"] == zb[0] and b[1]["V_L"] == zb[1]
    assert c[1]["I_L_ref"] == _quantised(iref, q.i_ref_a)


def test_numba_measure_rounding_matches_python_round():
    """The plant kernel rounds with numba; the DBC path with Python's round: same integers."""
    from numba import njit

    @njit
    def nround(x, q):
        return round(x / q) * q

    xs = np.concatenate([np.linspace(-5, 50, 20001), np.arange(-500, 5000) * 0.01 + 0.005])
    for q in (0.01, 0.001):
        assert all(nround(x, q) == _quantised(x, q) for x in xs)


def test_strict_encode_raises_on_out_of_range():
    with pytest.raises(cantools.database.EncodeError, match="I_L_ref"):
        Encoder().encode("CtrlCommand", {"I_L_ref": 31.0, "TickEcho": 1})
    with pytest.raises(cantools.database.EncodeError, match="TickEcho"):
        Encoder().encode("CtrlCommand", {"I_L_ref": 1.0, "TickEcho": -1})


def _cmd(enc: Encoder, tick: int = 1, **kw) -> can.Message:
    return enc.encode("CtrlCommand", {"I_L_ref": 1.234, "TickEcho": tick}, **kw)


def test_every_single_bit_error_is_a_bad_crc():
    enc = Encoder()
    good = _cmd(enc)
    for bit in range(64):
        data = bytearray(good.data)
        data[bit // 8] ^= 1 << (bit % 8)
        dec = Decoder()
        assert dec.decode(can.Message(arbitration_id=good.arbitration_id, data=data,
                                      is_extended_id=False)) is None
        assert dec.rejects["bad_crc"] == 1, bit


def test_frame_copied_to_another_id_fails_its_crc():
    good = Encoder().encode("PlantMeasB", {"I_L": 1.0, "V_L": 10.0, "MeasB_Tick16": 3})
    other = database().get_message_by_name("PlantMeasA").frame_id
    dec = Decoder()
    assert dec.decode(can.Message(arbitration_id=other, data=good.data, is_extended_id=False)) is None
    assert dec.rejects["bad_crc"] == 1


def test_counter_rules():
    enc, dec = Encoder(), Decoder()
    frames = [_cmd(enc, t) for t in range(40)]
    assert dec.decode(frames[0]) is not None
    assert dec.decode(frames[0]) is None and dec.rejects["bad_counter"] == 1  # repeated
    assert dec.decode(frames[1 + MAX_LOST]) is not None                      # tolerated loss
    assert dec.decode(frames[10]) is None and dec.rejects["bad_counter"] == 2  # jump
    assert dec.decode(frames[11]) is not None                                  # resync
    assert dec.decode(frames[12]) is not None
    # a restarted sender (counter from 0 again) costs at most one frame
    restarted = Encoder()
    got = [dec.decode(_cmd(restarted, t)) is not None for t in range(4)]
    assert got[1:] == [True, True, True]
    assert dec.rejected == dec.rejects["bad_counter"] <= 3


def test_dlc_id_and_range_rejects_and_counters_untouched():
    enc, dec = Encoder(), Decoder()
    assert dec.decode(_cmd(enc, 1)) is not None
    short = _cmd(enc, 2)
    assert dec.decode(can.Message(arbitration_id=short.arbitration_id, data=short.data[:7],
                                  is_extended_id=False)) is None
    assert dec.rejects["bad_dlc"] == 1
    assert dec.decode(can.Message(arbitration_id=0x7E5, data=bytes(8), is_extended_id=False)) is None
    assert dec.decode(can.Message(arbitration_id=short.arbitration_id, data=short.data,
                                  is_extended_id=True)) is None
    assert dec.decode(can.Message(arbitration_id=short.arbitration_id, is_remote_frame=True,
                                  is_extended_id=False, dlc=8)) is None
    assert dec.rejects["unknown_id"] == 3
    bad = enc.encode("CtrlCommand", {"I_L_ref": 31.5, "TickEcho": 3}, strict=False)
    assert dec.decode(bad) is None and dec.rejects["out_of_range"] == 1
    # none of the rejected frames moved the counter: the next in sequence (counter 1) is accepted
    assert dec.decode(_cmd(enc, 4, counter=1)) is not None
    assert set(REJECT_REASONS) <= set(dec.rejects)


def test_decoder_ignores_known_frames_it_does_not_consume():
    dec = Decoder({"CtrlCommand"})
    meas = Encoder().encode("PlantMeasA", {"U_w": 1.0, "Omega_r": 1.0, "MeasA_Tick16": 0})
    assert dec.decode(meas) is None
    assert dec.ignored == 1 and dec.rejected == 0


# ---- parameter transfer ------------------------------------------------------------------------

THETA = [20.0] * 6 + [1.0, -2.5, 3.25, 0.125, 7.0, 1e-3]


def _feed(frames, asm: ParamAssembler, running: int = 0):
    dec = Decoder(set(PARAM_MESSAGES))
    out = None
    for f in frames:
        d = dec.decode(f)
        assert d is not None
        out = asm.feed(d[0], d[1], running) or out
    return out


def test_param_block_round_trip_is_exact():
    for theta in (THETA, list(np.linspace(0.5, 9.5, 42))):
        frames = param_block_frames(Encoder(), 7, theta)
        assert len(frames) == 1 + math.ceil(8 * len(theta) / 7)
        block = _feed(frames, ParamAssembler())
        assert block.version == 7 and list(block.theta) == [float(v) for v in theta]
        assert block.policy == ("rbf-paper" if len(theta) == 12 else "rbf-rich")


def test_param_block_rejections():
    enc = Encoder()
    asm = ParamAssembler()
    assert _feed(param_block_frames(enc, 3, THETA, crc=1234), asm) is None
    assert asm.rejects["bad_crc"] == 1
    assert _feed(param_block_frames(enc, 3, THETA), asm, running=3) is None
    assert asm.rejects["stale"] == 1  # a version not above the running one
    assert _feed(param_block_frames(enc, 4, [-1.0] + THETA[1:]), asm) is None
    assert _feed(param_block_frames(enc, 4, [float("nan")] + THETA[1:]), asm) is None
    assert _feed(param_block_frames(enc, 4, THETA[:6] + [1e9] + THETA[7:]), asm) is None
    assert asm.rejects["out_of_range"] == 3
    frames = param_block_frames(enc, 5, THETA)
    assert _feed(frames[:3] + frames[4:], asm) is None  # a lost segment
    assert asm.rejects["truncated"] == 1
    assert _feed(frames[:5] + frames, asm).version == 5  # a new header aborts a started block
    assert asm.rejects["truncated"] == 2
    assert _feed(frames[3:], asm) is None  # segments without their header
    assert asm.rejects["truncated"] == 3
    assert set(asm.rejects) <= set(BLOCK_REJECT_REASONS)
    assert asm.accepted == 1
    assert _feed(param_block_frames(enc, 6, THETA), asm).version == 6


def test_param_block_without_a_key_ignores_freshness_and_tag():
    """A controller without a key takes an authenticated block on its CRC alone."""
    key = ParamKey(Path("k"), bytes(range(32)))
    frames = param_block_frames(Encoder(), 9, THETA, key=key, freshness=77, tag=1)  # a bad tag
    names = [database().get_message_by_frame_id(f.arbitration_id).name for f in frames]
    assert names == ["ParamHeader", "ParamFresh"] + ["ParamData"] * 14 + ["ParamAuth"]
    asm = ParamAssembler()
    assert _feed(frames, asm).version == 9 and not asm.rejects


def test_the_virtual_bus_copies_each_frame_per_receiver_and_drain_takes_them_in_order():
    channel = "test-drain"
    sender, light, plain = (LightCopyVirtualBus(channel=channel),
                            LightCopyVirtualBus(channel=channel), VirtualBus(channel=channel))
    tap = BusConfig("virtual", channel, "arguments").open(tap=True)
    recorder = LightCopyVirtualBus(channel=channel)  # an ordinary receiver beside the tap
    try:
        sent = [can.Message(arbitration_id=0x100 + k, data=bytes([k] * 8), is_extended_id=False)
                for k in range(5)]
        for msg in sent:
            sender.send(msg)
        # drain(): one lock on the bench's bus, recv(0) on others; (receive time, frame) pairs
        for receiver in (light, plain):
            got = drain(receiver)
            assert [m.arbitration_id for _, m in got] == [m.arbitration_id for m in sent]
            assert all(g.data == s.data and g.data is not s.data and g.is_rx and t == g.timestamp
                       for (t, g), s in zip(got, sent))
            assert drain(receiver) == []
        # the tap: the senders' own frames, at the time every other receiver got them
        taken = drain(tap)
        assert [m for _, m in taken] == sent and all(a is b for (_, a), b in zip(taken, sent))
        copies = [received(t, m, channel) for t, m in taken]
        assert [(c.timestamp, c.arbitration_id, bytes(c.data)) for c in copies] == \
            [(r.timestamp, r.arbitration_id, bytes(r.data)) for r in
             (recorder.recv(0.0) for _ in sent)]
        sender.send(sent[0])
        assert tap.recv(1.0).data == sent[0].data  # recv() on a tap gives a copy, as elsewhere
    finally:
        for bus in (sender, light, plain, tap, recorder):
            bus.shutdown()
