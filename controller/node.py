"""The controller on the bus: a thin shell around :class:`controller.runtime.ControllerRuntime`.

:class:`ControllerNode` collects PlantMeasA and PlantMeasB of a tick; when that tick's
PlantStatus arrives it runs one ControllerRuntime step (estimator + policy + the 1 mA command
quantum) and sends CtrlCommand (I_L_ref [A], TickEcho = the tick) and, every ``status_every``
ticks (100 ms), CtrlStatus; it stops when the plant reports PlantMode DONE. Parameter blocks are
assembled by :class:`dbc.paramblock.ParamAssembler` and applied whole between control steps; a
rejected block is counted by reason (``param_rejects``) and leaves the running theta. With a
realtime plant, measurements missing for ``stale_s`` (50 ms) make it hold its last output. The
rules: docs/bus.md "Parameter block" and "Faults and safe states". Nothing a peer sends raises."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np

from controller import estimator, kernels
from controller.planning import dp
from controller.policies import rbf_policy
from controller.runtime import ControllerRuntime
from dbc.auth import KEY_ENV, ControllerAuth
from dbc.bus import BusConfig
from dbc.database import (
    H_EST_SATURATED,
    H_HOLDING,
    H_MEAS_STALE,
    H_PARAM_LOADING,
    H_PARAM_REJECTED,
    MODE_DONE,
    PARAM_MESSAGES,
    TIMING_MODES,
    signal_range,
)
from dbc.errors import SpecError
from dbc.node import Node
from dbc.paramblock import ParamAssembler
from dbc.ticks import low16
from plant_emulator.jit import cache_stats

NO_KEY_NOTICE = (f"controller: no parameter key (--key-file or {KEY_ENV}): parameter blocks are "
                 "accepted on CRC-32 alone, unauthenticated")
_noticed: set[str] = set()  # notices already printed by this process


class ControllerNode(Node):
    role = "controller"
    consumes = frozenset({"PlantMeasA", "PlantMeasB", "PlantStatus", *PARAM_MESSAGES})

    def __init__(self, bus: BusConfig, runtime: ControllerRuntime, status_every: int = 10,
                 stale_s: float = 0.05, auth: ControllerAuth | None = None):
        super().__init__(bus)
        self.runtime = runtime
        self.status_every = status_every
        self.stale_s = stale_s
        self.assembler = ParamAssembler(auth, check=self._theta_refused)
        self._param_lock = threading.Lock()  # the assembler: frames (Notifier) and expiry (main)
        self._pending_block = None
        self.param_applied_ticks: list[int] = []
        self._a = (-1, 0.0, 0.0)
        self._b = (-1, 0.0, 0.0)
        self._z = np.zeros(4)
        self._last_tick = -1
        self._t_meas = time.perf_counter()
        self._realtime = False
        self._lock = threading.Lock()
        self.steps = 0
        self.incomplete_ticks = 0
        self.stale_events = 0
        self.held_commands = 0
        self.param_rejected = False
        self.params_applied = 0
        self.health = 0
        self._rate_lim = signal_range("CtrlStatus", "dU_w_dt")
        self._warm_up()

    def _theta_refused(self, theta) -> str | None:
        """Why the policy refuses a theta (controller.policies.rbf_policy), or None."""
        try:
            rbf_policy(np.asarray(theta, dtype=float), self.runtime.plant)
        except SpecError as exc:
            return str(exc)
        return None

    def start(self) -> None:
        super().start()
        if self.assembler.auth is None and NO_KEY_NOTICE not in _noticed:
            _noticed.add(NO_KEY_NOTICE)
            sys.stderr.write(NO_KEY_NOTICE + "\n")

    def _warm_up(self) -> None:
        scratch = ControllerRuntime(self.runtime.policy, self.runtime.plant)
        scratch.step(np.array([8.0, 10.0, 2.0, 10.0]))

    # ---- frames in -----------------------------------------------------------------------------
    def on_frame(self, name: str, s: dict, msg) -> None:
        if name == "PlantMeasA":
            self._a = (s["MeasA_Tick16"], s["U_w"], s["Omega_r"])
        elif name == "PlantMeasB":
            self._b = (s["MeasB_Tick16"], s["I_L"], s["V_L"])
        elif name == "PlantStatus":
            self._on_status(s)
        else:
            with self._param_lock:
                before = sum(self.assembler.rejects.values())
                pending = self._pending_block
                running = max(self.runtime.policy.version, pending.version if pending else 0)
                block = self.assembler.feed(name, s, running)
                if block is not None:
                    self._pending_block = block
                elif sum(self.assembler.rejects.values()) > before:
                    self.param_rejected = True

    def _on_status(self, s: dict) -> None:
        if s["PlantMode"] == MODE_DONE:
            self.stop()
            return
        self._realtime = s["TimingMode"] == TIMING_MODES["REALTIME"]
        tick = s["Tick"]
        t16 = low16(tick)
        a, b = self._a, self._b
        if a[0] != t16 or b[0] != t16 or tick <= self._last_tick:
            self.incomplete_ticks += 1
            return
        with self._lock:
            self._apply_pending_block(tick)
            z = self._z
            z[0], z[1], z[2], z[3] = a[1], a[2], b[1], b[2]
            i_ref = self.runtime.step(z)
            self._last_tick = tick
            self._t_meas = time.perf_counter()
            self.health &= ~(H_MEAS_STALE | H_HOLDING)
            self.steps += 1
            self.send("CtrlCommand", {"I_L_ref": i_ref, "TickEcho": tick})
            if (self.steps - 1) % self.status_every == 0:  # steps 1, 1 + n, 1 + 2n ...
                self._send_status()

    def _apply_pending_block(self, tick: int) -> None:
        block, self._pending_block = self._pending_block, None
        if block is None:
            return
        try:
            policy = rbf_policy(np.array(block.theta), self.runtime.plant, version=block.version,
                                name=block.policy)
        except SpecError:
            self.param_rejected = True
            return
        self.runtime.set_policy(policy)
        self.params_applied += 1
        self.param_applied_ticks.append(int(tick))
        self.param_rejected = False

    def _send_status(self) -> None:
        est = self.runtime.estimates
        lo, hi = self._rate_lim
        du, dw = float(est[1]), float(est[5])
        health = self.health & (H_MEAS_STALE | H_HOLDING)
        if not (lo <= du <= hi and lo <= dw <= hi):
            health |= H_EST_SATURATED
        if self.param_rejected:
            health |= H_PARAM_REJECTED
        if self.assembler.loading:
            health |= H_PARAM_LOADING
        pol = self.runtime.policy
        self.send("CtrlStatus", {"PolicyId": pol.policy_id & 0xF, "Health": health,
                                 "dU_w_dt": min(max(du, lo), hi), "dOmega_r_dt": min(max(dw, lo), hi),
                                 "ParamVersion": int(pol.version) & 0xFFFF})

    # ---- the cycle: transfers that stopped half-way, stale measurements (realtime plants) ----------
    def main(self) -> None:
        period = self.runtime.plant.dt_control_s
        while not self.stopping.wait(period):
            if self.assembler.loading:
                with self._param_lock:
                    before = sum(self.assembler.rejects.values())
                    self.assembler.expire()  # a transfer that stopped half-way: truncated
                    if sum(self.assembler.rejects.values()) > before:
                        self.param_rejected = True
            if not self._realtime or self._last_tick < 0:
                continue
            with self._lock:
                if time.perf_counter() - self._t_meas > self.stale_s:
                    if not self.health & H_MEAS_STALE:
                        self.stale_events += 1
                    self.health |= H_MEAS_STALE | H_HOLDING
                    self.held_commands += 1
                    self.send("CtrlCommand", {"I_L_ref": self.runtime.last_i_ref,
                                              "TickEcho": self._last_tick})
                    self._send_status()

    def result(self) -> dict:
        pol = self.runtime.policy
        return {"steps": self.steps, "incomplete_ticks": self.incomplete_ticks,
                "stale_events": self.stale_events, "held_commands": self.held_commands,
                "params_applied": self.params_applied,
                "param_applied_ticks": list(self.param_applied_ticks),
                "param_rejects": dict(self.assembler.rejects),
                "param_auth": "hmac-sha256-64" if self.assembler.auth is not None else "none",
                "param_freshness": self.assembler.highest_freshness,
                "policy": pol.name, "policy_id": pol.policy_id, "param_version": int(pol.version),
                **cache_stats(kernels, estimator, dp)}
