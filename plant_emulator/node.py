"""The plant emulator on the bus: a thin shell around :class:`plant_emulator.plant.Plant`.

:class:`PlantNode`, per control tick k (10 ms of simulated time, 10 plant steps of 1 ms),
publishes PlantMeasA, PlantMeasB (the noisy, quantised z_k, saturated to the DBC ranges) and
PlantStatus (mode, faults, tick k), then advances the plant one period with the command I_L_ref
[A] it holds. Timing modes (lockstep: wait up to ``timeout_s`` [s] for tick k's command;
realtime: an absolute 10 ms wall-clock schedule) and the safe law after ``SAFE_AFTER_TICKS``
silent periods (:func:`safe_current_a`) are specified in docs/bus.md "Timing modes" and "Faults
and safe states"; latencies go into a fixed-size :class:`DurationHistogram` [ms]. An unknown
mode raises ValueError; nothing a peer sends raises."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from dbc.bus import BusConfig
from dbc.database import (
    MODE_CONTROLLER,
    MODE_DONE,
    MODE_INIT,
    MODE_PROTECTION,
    MODE_SAFE_LAW,
    MODE_STOPPED,
    TIMING_MODES,
    signal_range,
)
from dbc.node import Node, wait_until
from dbc.protocol import LOCKSTEP_TIMEOUT_S, SAFE_AFTER_TICKS
from dbc.ticks import low16
from plant_emulator import kernels
from plant_emulator.fault_kernels import dropped
from plant_emulator.faults import fault_report
from plant_emulator.jit import cache_stats
from plant_emulator.kernels import F_CMD_TIMEOUT
from plant_emulator.params import PlantParams, kw2_gain
from plant_emulator.plant import Plant

_NOMINAL = PlantParams()
_SAFE_K, _SAFE_B, _SAFE_KT = kw2_gain(_NOMINAL), _NOMINAL.b_fr_nms_rad, _NOMINAL.k_t_nm_a


def safe_current_a(omega_meas_rad_s: float, params: PlantParams) -> float:
    """The plant's built-in load law: I = (K omega^2 - b_fr omega) / K_t, nominal K, b_fr and
    K_t (computed once), in [0, I_max]."""
    w = omega_meas_rad_s
    i = (_SAFE_K * w * w - _SAFE_B * w) / _SAFE_KT
    return min(max(i, 0.0), params.i_max_a)


class PlantNode(Node):
    role = "plant"
    consumes = frozenset({"CtrlCommand", "CtrlStatus"})

    def __init__(self, bus: BusConfig, plant: Plant, mode: str = "lockstep",
                 timeout_s: float = LOCKSTEP_TIMEOUT_S, safe_wait_s: float = 0.01,
                 tick_hook: Callable[[int], None] | None = None):
        super().__init__(bus)
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be lockstep or realtime, got {mode}")
        self.plant = plant
        self.mode = mode
        self.timeout_s = timeout_s
        self.safe_wait_s = safe_wait_s
        self.tick_hook = tick_hook
        self.period_s = plant.params.dt_control_s
        self._lock = threading.Lock()
        self._event = threading.Event()
        self._waiting = -1        # lockstep: tick whose command we wait for
        self._t_pub_k = 0.0       # lockstep: when z of that tick was published [perf_counter s]
        self._probe = False       # lockstep: the controller is back, wait a full timeout
        self._z = np.zeros(4)
        self._i_ref = 0.0
        self._missed = 0
        self._alive = False       # any valid command since the last check
        self._last_echo = -1      # realtime: newest applied TickEcho
        self._pending: tuple[int, float] | None = None  # realtime: newest received (echo, I_ref)
        n_ring = 4096
        self._t_pub = np.zeros(n_ring)
        self._ring = n_ring - 1
        self.latencies = DurationHistogram()  # publication of z_k -> reception of its command
        self.wake_late = DurationHistogram()  # realtime: how late the plant itself woke per period
        self.command_timeouts = 0
        self.timeout_spans: list[list[int]] = []  # [first tick, n] of consecutive timed-out ticks
        self.deadline_misses = 0
        self.commands_applied = 0
        self.applied_ticks = 0     # ticks stepped with a command answering that very tick
        self.safe_law_ticks = 0
        self.safe_entries = 0
        self.safe_exits = 0
        self.first_safe_tick: int | None = None
        self.last_command_tick = -1
        self.overruns = 0
        self.run_wall_s = 0.0
        self.safe = False
        self.controller_status: dict | None = None
        self.fault_reference: np.ndarray | None = None  # per-tick E_elec of the no-fault run
        self._lim = {sig: signal_range(msg, sig) for msg, sig in (
            ("PlantMeasA", "U_w"), ("PlantMeasA", "Omega_r"), ("PlantMeasB", "I_L"),
            ("PlantMeasB", "V_L"))}
        self._timing = TIMING_MODES[mode.upper()]
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile / load the numba kernels before the first tick (not on the clock)."""
        p = Plant(self.plant.params, self.plant.wind[: self.plant.spc + 1], 0)
        p.step(0.0)
        self.encoder.encode("PlantMeasA", {"U_w": 0.0, "Omega_r": 0.0, "MeasA_Tick16": 0},
                            counter=0)

    def stop(self) -> None:
        super().stop()
        self._event.set()

    # ---- frames in -----------------------------------------------------------------------------
    def on_frame(self, name: str, signals: dict, msg) -> None:
        if name == "CtrlStatus":
            self.controller_status = signals
            return
        echo = signals["TickEcho"]
        now = time.perf_counter()
        with self._lock:
            self._alive = True
            if self.mode == "lockstep":
                if echo == self._waiting and echo >= 0:
                    self._finish_tick(signals["I_L_ref"])
                else:
                    self.reject("stale_tick")
            else:
                newest = self._pending[0] if self._pending else self._last_echo
                if newest < echo <= self.plant.tick:
                    self._pending = (echo, signals["I_L_ref"])
                    self.latencies.add(now - self._t_pub[echo & self._ring])
                elif echo != newest:
                    self.reject("stale_tick")

    # ---- frames out ----------------------------------------------------------------------------
    def _publish(self, z: np.ndarray, tick: int, mode: int) -> None:
        lim = self._lim
        t16 = low16(tick)
        table = self.plant.fault_table  # a drop fault stops a frame for its ticks
        if not (len(table) and dropped(table, tick, 0)):
            self.send("PlantMeasA", {"U_w": _clip(z[0], lim["U_w"]),
                                     "Omega_r": _clip(z[1], lim["Omega_r"]), "MeasA_Tick16": t16})
        if not (len(table) and dropped(table, tick, 1)):
            self.send("PlantMeasB", {"I_L": _clip(z[2], lim["I_L"]),
                                     "V_L": _clip(z[3], lim["V_L"]), "MeasB_Tick16": t16})
        self._send_status(tick, mode)

    def _send_status(self, tick: int, mode: int) -> None:
        faults = self.plant.faults | (F_CMD_TIMEOUT if self.safe else 0)
        self.send("PlantStatus", {"PlantMode": mode, "Faults": faults & 0x7, "Tick": tick,
                                  "TimingMode": self._timing})

    def _mode(self) -> int:
        if self.plant.protection_active:
            return MODE_PROTECTION
        if self.safe:
            return MODE_SAFE_LAW
        return MODE_INIT if self.commands_applied == 0 else MODE_CONTROLLER

    def _enter_safe(self, tick: int) -> None:
        if not self.safe:
            self.safe = True
            self.safe_entries += 1
            if self.first_safe_tick is None:
                self.first_safe_tick = tick

    def _leave_safe(self) -> None:
        if self.safe:
            self.safe = False
            self.safe_exits += 1

    # ---- the cycle -----------------------------------------------------------------------------
    def main(self) -> None:
        t0 = time.perf_counter()
        if self.mode == "lockstep":
            self._run_lockstep()
        else:
            self._run_realtime()
        self.run_wall_s = time.perf_counter() - t0
        mode = MODE_DONE if self.plant.done else MODE_STOPPED
        for _ in range(2):  # the controller stops on DONE; twice in case one frame is lost
            self._send_status(self.plant.tick, mode)

    def _run_lockstep(self) -> None:
        """Ticks advance in the Notifier thread as soon as the command arrives (one thread
        hand-off less per tick); this thread only applies the timeouts: it sleeps until the
        deadline of the tick it saw and is woken early only by stop() or the end of the wind,
        never per tick (a wake-up per tick costs a GIL hand-off on the critical path)."""
        with self._lock:
            self._z = self.plant.measure()
            self._i_ref = 0.0
            self._missed = 0
            self._begin_tick()
        while not self.stopping.is_set():
            with self._lock:
                if self.plant.done:
                    return
                k = self._waiting
                wait = self.safe_wait_s if (self.safe and not self._probe) else self.timeout_s
                left = self._t_pub_k + wait - time.perf_counter()
            if left > 0:
                self._event.wait(left)  # set when the wind ends or by stop(), not per tick
                continue
            with self._lock:
                if self._waiting == k and not self.plant.done:
                    self._finish_tick(None)

    def _begin_tick(self) -> None:
        """Publish z_k and wait for its command (lock held)."""
        k = self.plant.tick
        if self.tick_hook is not None:
            self.tick_hook(k)
        self._waiting = k
        self._alive = False
        self._t_pub_k = time.perf_counter()
        self._publish(self._z, k, self._mode())

    def _finish_tick(self, i_ref: float | None) -> None:
        """Step the plant with the tick's command, or after a timeout (i_ref None); lock held."""
        k = self._waiting
        self._waiting = -1
        if i_ref is not None:
            self._i_ref = i_ref
            self.latencies.add(time.perf_counter() - self._t_pub_k)
            self._applied(k, k)
            self._probe = False
        else:
            self._timed_out(k)
            self._probe = self._alive  # the controller is back: wait a full timeout next tick
        self._z = self._step(self._i_ref, self._z)
        if not self.plant.done and not self.stopping.is_set():
            self._begin_tick()
        else:
            self._event.set()

    def _applied(self, echo: int, k: int) -> None:
        """A valid command answering tick ``echo`` is applied at tick k (both modes)."""
        self.commands_applied += 1
        if echo == k:
            self.applied_ticks += 1
        self.last_command_tick = echo
        self._missed = 0
        self._leave_safe()

    def _timed_out(self, k: int) -> None:
        """Tick k steps without a command (both modes); the 10th in a row enters the safe law."""
        self.command_timeouts += 1
        spans = self.timeout_spans
        if spans and spans[-1][0] + spans[-1][1] == k:
            spans[-1][1] += 1
        else:
            spans.append([k, 1])
        self._missed += 1
        if self._missed >= SAFE_AFTER_TICKS:
            self._enter_safe(k)

    def _step(self, i_ref: float, z: np.ndarray) -> np.ndarray:
        """One period with i_ref, or in the safe law with its current from the published z."""
        if self.safe:
            i_ref = safe_current_a(z[1], self.plant.params)
            self.safe_law_ticks += 1
        return self.plant.step(i_ref)

    def _run_realtime(self) -> None:
        plant = self.plant
        period = self.period_s
        z = plant.measure()
        i_ref = 0.0
        self._missed = 0
        t0 = time.perf_counter() + 0.005
        wait_until(t0)
        while not plant.done and not self.stopping.is_set():
            k = plant.tick
            if self.tick_hook is not None:
                self.tick_hook(k)
            self._t_pub[k & self._ring] = time.perf_counter()
            self._publish(z, k, self._mode())
            boundary = t0 + (k + 1) * period
            wait_until(boundary)
            late = time.perf_counter() - boundary
            self.wake_late.add(late)
            if late > period:
                self.overruns += 1
            with self._lock:
                pending = self._pending
                self._pending = None
                alive = self._alive
                self._alive = False
            if pending is None or pending[0] != k:
                self.deadline_misses += 1
            if pending is not None:
                self._last_echo, i_ref = pending
                self._applied(pending[0], k)
            elif alive and not self.safe:
                self._missed = 0  # repeats of the last command: the controller is there, holding
            else:
                self._timed_out(k)
            z = self._step(i_ref, z)

    # ---- report --------------------------------------------------------------------------------
    def result(self) -> dict:
        extra = F_CMD_TIMEOUT if self.safe_entries else 0
        return {
            "metrics": self.plant.metrics(extra_faults=extra),
            "ticks": self.plant.tick,
            "run_wall_s": self.run_wall_s,
            "n_ticks": self.plant.n_ticks,
            "command_timeouts": self.command_timeouts,
            "timeout_spans": self.timeout_spans,
            "deadline_misses": self.deadline_misses,  # counted by the realtime loop only
            "commands_applied": self.commands_applied,
            "applied_ticks": self.applied_ticks,
            "safe_law_ticks": self.safe_law_ticks,
            "safe_law_entries": self.safe_entries,
            "safe_law_exits": self.safe_exits,
            "first_safe_tick": self.first_safe_tick,
            "last_command_tick": self.last_command_tick,
            "overruns": self.overruns,
            "latency_ms": self.latencies.summary_ms(),
            "wake_late_ms": self.wake_late.summary_ms(),
            "controller_status": self.controller_status,
            **cache_stats(kernels),
            **self._fault_report(),
        }

    def _fault_report(self) -> dict:
        """``plant_faults`` (plant_emulator.faults.fault_report) of a run with plant faults."""
        plant = self.plant
        if not plant.fault_plan:
            return {}
        n = plant.tick
        ref = self.fault_reference
        return {"plant_faults": fault_report(
            plant.fault_plan, plant.params.dt_control_s, plant.rec[:n, 0], plant.rec[:n, 1],
            plant.rec[:n, 2], None if ref is None else ref[:n])}


class DurationHistogram:
    """Durations [s] in fixed 10 us bins up to 0.2 s (longer ones counted apart, max kept
    exactly): percentiles in constant memory however long the run (a list of one float a tick
    grew the plant by 12 MB per simulated hour, found by `bench soak`)."""

    BIN_S = 1e-5
    N_BINS = 20_000

    def __init__(self):
        self.counts = np.zeros(self.N_BINS, dtype=np.int64)
        self.n = 0
        self.max_s = 0.0

    def add(self, seconds: float) -> None:
        i = int(seconds / self.BIN_S)
        if 0 <= i < self.N_BINS:
            self.counts[i] += 1
        elif i < 0:
            self.counts[0] += 1
        self.n += 1
        if seconds > self.max_s:
            self.max_s = seconds

    def percentile_s(self, q: float) -> float:
        """The q-th percentile (0..100) as the upper edge of its bin (10 us resolution); the
        maximum when it lies beyond the last bin."""
        rank = max(1, int(np.ceil(q / 100.0 * self.n)))
        i = int(np.searchsorted(np.cumsum(self.counts), rank))
        return min((i + 1) * self.BIN_S, self.max_s) if i < self.N_BINS else self.max_s

    def summary_ms(self) -> dict | None:
        if not self.n:
            return None
        return {"p50": self.percentile_s(50) * 1e3, "p99": self.percentile_s(99) * 1e3,
                "max": self.max_s * 1e3, "n": self.n}


def _clip(v: float, lim: tuple[float, float]) -> float:
    """A sensor saturates at its bus range (never happens within docs/plant-model.md limits)."""
    return lim[0] if v < lim[0] else lim[1] if v > lim[1] else float(v)
