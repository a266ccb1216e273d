"""What the nodes agree on besides the DBC: the node processes' pipe protocol and the lockstep
timing constants (docs/bus.md, "Timing modes" and "Faults and safe states").

Pipe protocol, run by bench/orchestration/protocol.py and spoken by the C node too
(controller/c/main_socketcan.c; tests/test_c_controller.py ties its strings to these): the
parent writes one JSON line; the child answers ``READY`` once its bus is open, or ``ERROR
<message>`` and exits 1; it runs until stdin says ``STOP`` or closes, then writes ``REPORT
<json>``.
"""

from __future__ import annotations

READY = "READY"
STOP = "STOP"
ERROR = "ERROR "    # + the one-line message of bad input
REPORT = "REPORT "  # + the node's report as JSON

SAFE_AFTER_TICKS = 10       # silent control periods (100 ms) before the plant's safe law
LOCKSTEP_TIMEOUT_S = 0.25   # the plant's default lockstep wait for a tick's command [wall s]
