"""The MCAP ``/faults`` channel: one JSON message when each plant fault starts and ends.

The run's fault plan (plant_emulator.faults.PlantFault.plan, put in the metadata's
``plant_faults`` by the supervisor) is known before the run; the recorder writes a fault's start
on the first PlantStatus frame of its first tick and its end on the first of the tick after it
(the DONE status when it lasts to the end), stamped with that frame's time. Faults are not CAN
frames: nothing of this goes on the bus.
"""

from __future__ import annotations

import json

TOPIC_FAULTS = "/faults"
FAULT_SCHEMA = {"type": "object", "properties": {
    "event": {"type": "string", "enum": ["start", "end"]}, "fault": {"type": "string"},
    "kind": {"type": "string"}, "target": {"type": "string"}, "tick": {"type": "integer"},
    "t0_s": {"type": "number"}, "t1_s": {"type": "number"}}}


class FaultChannel:
    """The start and end events of a fault plan, fed with the PlantStatus ticks."""

    def __init__(self, plan):
        self.plan = list(plan or ())
        self._sent: set[tuple[int, str]] = set()

    def register(self, writer, encoding: str) -> int:
        sid = writer.register_schema("PlantFault", "jsonschema",
                                     json.dumps(FAULT_SCHEMA).encode())
        return writer.register_channel(TOPIC_FAULTS, encoding, sid)

    def events(self, tick: int) -> list[dict]:
        out = []
        for i, f in enumerate(self.plan):
            for event, k in (("start", f["k0"]), ("end", f["k1"])):
                if tick >= k and (i, event) not in self._sent:
                    self._sent.add((i, event))
                    out.append({"event": event, "tick": int(tick), **{
                        key: f[key] for key in ("fault", "kind", "target", "t0_s", "t1_s")}})
        return out
