"""The fault side of `bench soak` (decisions: docs/cli.md "bench soak", "Decisions"): the fault
profiles and their plan of :class:`~bench.orchestration.spec.Fault` s, and the accounting of
lost and double-applied commands and of what the bench recovered from."""

from __future__ import annotations

import math
import struct
from collections import Counter

from bench.orchestration.spec import SOAK_PROFILES, Fault
from controller.policies import THETA_S0
from dbc.errors import SpecError
from dbc.paramblock import block_crc32
from dbc.protocol import SAFE_AFTER_TICKS

CYCLE_S = 300.0            # standard profile: one fault cycle per 5 simulated minutes
RESTART_AFTER_S = 1.0      # standard profile: simulated seconds from a kill to its restart
FLOOD_AFTERMATH_TICKS = 5  # a timeout this soon after a flood is counted in lost_after_floods

# standard profile: (fraction of the cycle, action, count); kill and restart come last
_STANDARD_CYCLE = (
    (0.10, "corrupt_crc", 3), (0.15, "bad_dlc", 3), (0.20, "unknown_id", 3),
    (0.25, "out_of_range", 3), (0.30, "replay", 3), (0.35, "corrupt_meas", 3),
    (0.40, "flood", 20), (0.45, "param_block", 1), (0.60, "kill_controller", 1),
)
# an injected frame -> (the node role that must reject it, the reasons it may be counted under)
_REJECTED_AS = {
    "corrupt_crc": ("plant", ("bad_crc",)),
    "bad_dlc": ("plant", ("bad_dlc",)),
    "unknown_id": ("plant", ("unknown_id",)),
    "out_of_range": ("plant", ("out_of_range",)),
    "replay": ("plant", ("bad_counter", "stale_tick")),
    "flood": ("plant", ("bad_counter", "stale_tick")),
    "corrupt_meas": ("controller", ("bad_crc",)),
}


def fault_plan(profile: str, n_ticks: int, dt_s: float) -> list:
    """The :class:`~bench.orchestration.spec.Fault` list of a profile for a run of ``n_ticks``."""

    if profile not in SOAK_PROFILES:
        raise SpecError(f"unknown fault profile '{profile}' ({', '.join(SOAK_PROFILES)})")
    if profile == "none":
        return []
    cycle = n_ticks // max(1, n_ticks // int(round(CYCLE_S / dt_s)))  # whole cycles, >= 5 min
    restart = int(round(RESTART_AFTER_S / dt_s))
    plan = []
    for start in range(0, n_ticks - cycle + 1, cycle):
        for frac, action, count in _STANDARD_CYCLE:
            tick = start + int(frac * cycle)
            payload = _bad_theta_block() if action == "param_block" else ()
            plan.append(Fault(tick, action, count, payload))
            if action == "kill_controller":
                plan.append(Fault(min(tick + restart, n_ticks - 1), "restart_controller"))
    return plan


def _bad_theta_block() -> tuple:
    """A well-formed 12-value theta block (version 65535) whose CRC-32 is off by one bit."""

    theta = tuple(float(v) for v in THETA_S0)
    crc = block_crc32(65535, 4, struct.pack("<12d", *theta)) ^ 1
    return (65535, theta, crc)


def outages(plan: list) -> list[tuple[int, int]]:
    """(kill tick, restart tick) of every controller outage of a fault plan."""
    kills = sorted(f.tick for f in plan if f.action == "kill_controller")
    restarts = sorted(f.tick for f in plan if f.action == "restart_controller")
    return [(k, next((r for r in restarts if r >= k), math.inf)) for k in kills]


def _node_reports(result: dict, role: str) -> list[dict]:
    return [n for n in result["nodes"] if n.get("role") == role]


def command_accounting(result: dict, plan: list) -> dict:
    """Lost and double-applied commands from the plant's and controllers' counters (docs/cli.md
    "bench soak", "Commands")."""
    plant = _node_reports(result, "plant")[0]
    ctrls = _node_reports(result, "controller")
    ticks, applied = result["ticks"], result["commands_applied"]
    applied_ticks, timeouts = result["applied_ticks"], result["command_timeouts"]
    windows = outages(plan)
    floods = [f.tick for f in plan if f.action == "flood"]
    lost = excused = after_flood = 0
    takeovers: list[int] = []
    for first, n in plant["timeout_spans"]:
        window = next(((k, r) for k, r in windows if k <= first <= r), None)
        if window is None:
            lost += n
            if any(f <= first <= f + FLOOD_AFTERMATH_TICKS for f in floods):
                after_flood += n
        else:
            excused += n
            if first + n < ticks and window[1] != math.inf:
                takeovers.append(max(0, first + n - window[1]))
    n_controllers = 1 + sum(f.count for f in plan if f.action == "restart_controller")
    sent = result["controller_steps"] if len(ctrls) == n_controllers else None
    foreign = max(0, applied - sent) if sent is not None else 0
    double = max(0, applied - applied_ticks) + max(0, applied_ticks + timeouts - ticks) + foreign
    return {"commands_lost": lost, "commands_double_applied": double,
            "ticks": ticks, "commands_applied": applied, "applied_ticks": applied_ticks,
            "command_timeouts": timeouts, "timeouts_during_outages": excused,
            "lost_after_floods": after_flood,
            "timeout_spans": len(plant["timeout_spans"]), "commands_sent": sent,
            "controller_reports": len(ctrls), "controllers_started": n_controllers,
            "takeover_ticks_max": max(takeovers) if takeovers else None}


def fault_recovery(result: dict, plan: list) -> dict:
    """What the bench recovered from: kills (via the safe law), rejected frames and theta blocks."""

    plant = _node_reports(result, "plant")[0]
    ticks = result["ticks"]
    recovered = 0
    for kill, restart in outages(plan):
        span = next(((f, n) for f, n in plant["timeout_spans"] if kill <= f <= restart), None)
        if span is not None and span[1] >= SAFE_AFTER_TICKS and span[0] + span[1] < ticks:
            recovered += 1
    injected: Counter[tuple] = Counter()
    for f in plan:
        if f.action in _REJECTED_AS:
            injected[_REJECTED_AS[f.action]] += f.count
    kernel_filtered = result["bus"]["interface"] == "socketcan"  # dbc/node.py kernel_filters
    rejected = 0
    for (role, reasons), n in injected.items():
        if kernel_filtered and reasons == ("unknown_id",):
            rejected += n  # the nodes' kernel receive filters drop them before any decoder
            continue
        seen = sum(r.get("frames_rejected_by_reason", {}).get(reason, 0)
                   for r in _node_reports(result, role) for reason in reasons)
        rejected += min(n, seen)
    blocks = sum(r.get("param_rejects", {}).get("bad_crc", 0)
                 for r in _node_reports(result, "controller"))
    return {"controller_kills": sum(f.count for f in plan if f.action == "kill_controller"),
            "controller_kills_recovered": min(recovered, plant["safe_law_exits"]),
            "safe_law_entries": plant["safe_law_entries"],
            "safe_law_exits": plant["safe_law_exits"],
            "bad_frames_injected": sum(injected.values()), "bad_frames_rejected": rejected,
            "theta_blocks_injected": sum(f.count for f in plan if f.action == "param_block"),
            "theta_blocks_rejected": blocks}
