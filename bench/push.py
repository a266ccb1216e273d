"""`bench push`'s job: a theta file to a running controller as an authenticated parameter block
(docs/bus.md, "Parameter block"; docs/cli.md, "bench push").

:func:`push` checks everything first (the theta file with controller.thetas.load_theta, the key
file, the bus), then takes the next freshness (dbc/auth.py), sends ParamHeader, ParamFresh, the
ParamData segments and ParamAuth from a node of its own, and optionally waits for CtrlStatus to
report the new ParamVersion. Without a key the block goes without ParamFresh and ParamAuth: only a
controller without a key accepts it.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from controller.thetas import load_theta
from dbc.auth import ParamKey, load_key, next_freshness
from dbc.bus import BusConfig
from dbc.database import H_PARAM_REJECTED, POLICY_IDS
from dbc.errors import SpecError
from dbc.node import Node
from dbc.paramblock import param_block_frames

WAIT_S = 2.0  # --version-check: wall seconds to wait for CtrlStatus


class PushNode(Node):
    """Sends one block's frames and watches CtrlStatus for the controller's answer."""

    role = "pusher"
    consumes = frozenset({"CtrlStatus"})

    def __init__(self, bus: BusConfig):
        super().__init__(bus)
        self.statuses: list[tuple[int, int]] = []  # (ParamVersion, Health) heard after sending
        self.sent = threading.Event()
        self.changed = threading.Condition()

    def on_frame(self, name, s, msg):
        if self.sent.is_set():
            with self.changed:
                self.statuses.append((int(s["ParamVersion"]), int(s["Health"])))
                self.changed.notify_all()

    def wait_for(self, version: int, wait_s: float) -> dict:
        """The controller's answer, from the second CtrlStatus heard after the block on (the
        first may have left the controller before the block arrived): ``confirmed`` when one
        shows ``version`` without PARAM_REJECTED, ``rejected`` when one shows PARAM_REJECTED
        (the controller sets it for a rejected block, clears it for an accepted one)."""
        deadline = time.monotonic() + wait_s
        with self.changed:
            while True:
                after = self.statuses[1:]
                confirmed = any(v == version and not h & H_PARAM_REJECTED for v, h in after)
                rejected = any(h & H_PARAM_REJECTED for _, h in after)
                left = deadline - time.monotonic()
                if confirmed or rejected or left <= 0:
                    break
                self.changed.wait(left)
            last = self.statuses[-1] if self.statuses else (None, None)
            return {"confirmed": confirmed, "rejected": rejected and not confirmed,
                    "param_version": last[0], "health": last[1], "statuses": len(self.statuses)}


def load_block(theta_path: str | Path) -> tuple:
    """(theta, theta file document, block version) of a theta file that can be pushed; SpecError
    otherwise (controller.thetas.load_theta, and a version of at least 1)."""
    theta, doc = load_theta(theta_path)
    version = doc.get("version", 0)
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= 0xFFFF:
        raise SpecError(f"theta file {theta_path}: 'version' {version} cannot be pushed (a "
                        "block's version is 1 .. 65535 and must exceed the controller's "
                        "ParamVersion)")
    return theta, doc, version


def check_bus(bus: BusConfig, channel_given: bool) -> None:
    """SpecError for a bus no controller can hear: a `virtual` channel private to this run, or
    one no node of this process listens on (checked before a freshness value is spent)."""
    if bus.interface != "virtual":
        return
    # python-can's registry of the virtual channels open in this process and their receivers
    from can.interfaces.virtual import channels

    if bus.source == "fallback" or not channel_given or not channels.get(bus.channel):
        raise SpecError("no bus to push to: the 'virtual' bus reaches only nodes of this process "
                        "and none listens on it (give --interface socketcan --channel vcan0, "
                        "or another adapter)")


def push(theta_path: str | Path, bus: BusConfig, key_file: str | None,
         version_check: bool = False, wait_s: float = WAIT_S,
         key: ParamKey | None = None) -> dict:
    """Push one theta file; returns the ``bench push --json`` object (docs/cli.md).

    Every check comes before the first frame: a bad theta or key file is a SpecError and
    nothing is sent. ``key`` (already loaded) takes the place of ``key_file``.
    """
    theta, doc, version = load_block(theta_path)
    if key is None and key_file:
        key = load_key(key_file)
    freshness = next_freshness(key) if key is not None else None
    node = PushNode(bus)
    policy = doc.get("policy", "rbf-paper")
    frames = param_block_frames(node.encoder, version, theta, POLICY_IDS[policy],
                                key=key, freshness=freshness)
    node.start()
    try:
        for frame in frames:
            node.send_raw(frame)
        node.sent.set()
        answer = node.wait_for(version, wait_s) if version_check else None
    finally:
        node.stopping.set()
        node.close()
    return {"theta": str(theta_path), "policy": policy, "n_values": len(theta),
            "version": version, "freshness": freshness, "authenticated": key is not None,
            "frames": len(frames), "frames_sent": node.frames_sent,
            "send_errors": node.send_errors, "bus": bus.as_json(), "version_check": answer}


def summary_line(result: dict) -> str:
    """The one line `bench push` prints without --json."""
    auth = (f"freshness {result['freshness']}, authenticated" if result["authenticated"]
            else "unauthenticated")
    bus = result["bus"]
    line = (f"bench push: theta {result['theta']} ({result['policy']}, {result['n_values']} "
            f"values) as version {result['version']} ({auth}): {result['frames_sent']} of "
            f"{result['frames']} frames sent on {bus['interface']}:{bus['channel']}")
    check = result["version_check"]
    if check is not None:
        if check["confirmed"]:
            line += f"; the controller runs ParamVersion {result['version']}"
        elif check["statuses"] == 0:
            line += "; no CtrlStatus heard (is a controller running on this bus?)"
        else:
            why = "rejected the block" if check["rejected"] else "did not confirm it"
            line += (f"; the controller {why}: ParamVersion {check['param_version']}, Health "
                     f"0x{check['health']:02x} (its param_rejects say why)")
    return line


def succeeded(result: dict) -> bool:
    """Every frame went out and, with --version-check, the controller confirmed the version."""
    check = result["version_check"]
    return (result["frames_sent"] == result["frames"]
            and (check is None or check["confirmed"]))
