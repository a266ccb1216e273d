"""The plant emulator's bus tests, one suite for every bus (python-can's back2back style).

``tests/test_plant_node.py`` runs :class:`PlantNodeSuite` over python-can's virtual bus,
``tests/vcan/test_vcan_plant_node.py`` over SocketCAN vcan0 in the qemu guest. The plant emulator
(``PlantNode``, a thread of this process) runs in lockstep against a :class:`ScriptedController`
that answers every tick with a command of its own law and injects the faulty commands of
docs/bus.md (bad CRC, replayed counter, out-of-range current, bad DLC, unknown id) before the
genuine one, where a command the plant wrongly applied would change the tick's step.
"""

from __future__ import annotations

import can

from bench.orchestration.nodes import make_plant_node
from bench.orchestration.spec import BenchSpec
from dbc.bus import BusConfig
from dbc.codec import Decoder, Encoder
from dbc.database import MODE_DONE, signal_range
from tests.controller_node_suite import expected_rejects

RUN_S = 0.6                 # 60 lockstep ticks of step:10
TIMEOUT_S = 10.0            # the plant waits this long for a command: no tick may time out
UNKNOWN_ID = 0x7E6          # in no message of the DBC
# tick -> the faulty commands sent before the tick's genuine command
FAULT_PLAN = {4: ("bad_crc",), 9: ("replay",) * 2, 13: ("out_of_range",), 17: ("bad_dlc",),
              21: ("unknown_id",) * 2, 30: ("bad_crc", "out_of_range", "replay", "bad_dlc"),
              44: ("unknown_id", "replay")}
REASON = {"bad_crc": "bad_crc", "replay": "bad_counter", "out_of_range": "out_of_range",
          "bad_dlc": "bad_dlc", "unknown_id": "unknown_id"}
ENERGY_KEYS = ("energy_star_J", "energy_aero_J", "energy_elec_J", "energy_friction_J",
               "energy_copper_J", "ke_end_J", "max_current_A", "max_voltage_V",
               "max_omega_rad_s")


def law(tick: int) -> float:
    """The scripted controller's I_L_ref for ``tick`` [A]: a ramp of 1 mA steps, repeating."""
    return round(1.0 + 0.02 * (tick % 50), 3)


class ScriptedController(can.Listener):
    """The controller's side of the bus: on each PlantStatus, the faults planned for its tick,
    then CtrlCommand ``law(tick)`` with TickEcho = the tick."""

    def __init__(self, bus: BusConfig, plan: dict[int, tuple[str, ...]]):
        self.encoder = Encoder()
        self.decoder = Decoder({"PlantStatus"})
        self.plan = dict(plan)
        self._last: can.Message | None = None
        self._bus = bus.open()
        self._notifier = can.Notifier(self._bus, [self], timeout=0.05)

    def close(self) -> None:
        self._notifier.stop(timeout=1.0)
        self._bus.shutdown()

    def on_message_received(self, msg: can.Message) -> None:
        decoded = self.decoder.decode(msg)
        if decoded is None or decoded[1]["PlantMode"] == MODE_DONE:
            return
        tick = int(decoded[1]["Tick"])
        for fault in self.plan.pop(tick, ()):
            self._bus.send(self._faulty(fault, tick), timeout=1.0)
        self._last = self.encoder.encode("CtrlCommand", {"I_L_ref": law(tick), "TickEcho": tick})
        self._bus.send(self._last, timeout=1.0)

    def _faulty(self, fault: str, tick: int) -> can.Message:
        next_counter = ((self._last.data[1] if self._last else 15) + 1) & 0xF
        wrong = {"I_L_ref": law(tick) + 3.0, "TickEcho": tick}
        if fault == "bad_crc":
            msg = Encoder().encode("CtrlCommand", wrong, counter=next_counter)
            msg.data[0] ^= 0xA5
            return msg
        if fault == "replay":  # the previous tick's command again: its counter repeats
            return can.Message(arbitration_id=self._last.arbitration_id,
                               data=bytes(self._last.data), is_extended_id=False)
        if fault == "out_of_range":  # above the DBC maximum, with a valid CRC and counter
            too_much = dict(wrong, I_L_ref=signal_range("CtrlCommand", "I_L_ref")[1] + 1.0)
            return Encoder().encode("CtrlCommand", too_much, counter=next_counter, strict=False)
        if fault == "bad_dlc":
            good = Encoder().encode("CtrlCommand", wrong, counter=next_counter)
            return can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:6]),
                               is_extended_id=False)
        if fault == "unknown_id":
            return can.Message(arbitration_id=UNKNOWN_ID, data=bytes(8), is_extended_id=False)
        raise ValueError(f"unknown fault {fault!r}")


class PlantNodeSuite:
    """The tests. A subclass provides the fixture ``bus`` (the :class:`BusConfig`)."""

    #: whether the plant node hears frames of unknown ids (SocketCAN's kernel filters drop them)
    hears_unknown_ids: bool

    def run(self, bus: BusConfig, plan: dict) -> dict:
        """The plant emulator's report of a lockstep run answered by a scripted controller."""
        spec = BenchSpec("step:10", "kw2", RUN_S, seed=3, lockstep_timeout_s=TIMEOUT_S)
        controller = ScriptedController(bus, plan)
        try:
            return make_plant_node(spec, bus).run()
        finally:
            controller.close()

    def test_faulty_commands_are_counted_by_reason_and_never_applied(self, bus) -> None:
        clean, faulted = self.run(bus, {}), self.run(bus, FAULT_PLAN)
        ticks = clean["ticks"]
        assert clean["frames_rejected"] == 0 and ticks == round(RUN_S / 0.01)
        expected = expected_rejects(FAULT_PLAN, REASON, self.hears_unknown_ids)
        assert faulted["frames_rejected_by_reason"] == expected
        assert faulted["frames_rejected"] == sum(expected.values())
        # every tick stepped with its own genuine command: the same run to the last bit
        assert faulted["applied_ticks"] == faulted["commands_applied"] == ticks
        assert faulted["command_timeouts"] == 0 and faulted["safe_law_ticks"] == 0
        for key in ENERGY_KEYS:
            assert faulted["metrics"][key] == clean["metrics"][key], key
        assert faulted["metrics"]["max_current_A"] < law(49) + 1e-3  # no wrong command ran
