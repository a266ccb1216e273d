"""The controller node's bus tests, one suite for every controller implementation and bus.

As python-can's back2back tests do, the tests are written once, in :class:`ControllerNodeSuite`
(:class:`ScriptedPlantSuite` and :class:`PlantEmulatorSuite`),
and run wherever a subclass points them: ``tests/test_controller_node.py`` runs them on the
Python node over python-can's virtual bus; ``tests/vcan/test_vcan_controller_node.py`` on the C
node (controller/c/) and on the Python node over SocketCAN vcan0, in the qemu guest of
``bench vcan test``. No test starts a process but the C node, so the guest pays no imports for
them beyond its own.

* Lockstep with the plant emulator (``PlantNode``, a thread of this process): the energies of
  `bench simulate` for kw2 and rlmcmc, bit for bit.
* Faulty frames: a :class:`ScriptedPlant` stands in for the plant emulator. It sends each tick's
  PlantMeasA, PlantMeasB and PlantStatus with the codec's E2E protection, injects the faulty
  frames of docs/bus.md (bad CRC, replayed counter, out-of-range value, bad DLC, unknown id)
  between a tick's measurements and its status, where a frame the controller wrongly accepted
  would change that tick's command, and collects what the controller answers. The controller
  runs the kw2 law, so a faulted run must answer exactly as a clean one.
* Stale measurements from a realtime plant: hold, flag, recover.
* A controller killed mid-run: the plant emulator's safe law takes over after 10 silent periods.
"""

from __future__ import annotations

import json
import math
import selectors
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import can
import pytest

from bench.orchestration.nodes import make_plant_node, run_scenario
from bench.orchestration.spec import BenchSpec
from controller.c.child import node_arguments
from controller.node import ControllerNode
from controller.runtime import ControllerRuntime
from controller.specs import parse_controller
from controller.thetas import DATA_DIR, load_theta, shipped_theta_path
from dbc.auth import controller_auth, load_key, next_freshness
from dbc.bus import BusConfig
from dbc.codec import Decoder, Encoder
from dbc.database import (
    H_HOLDING,
    H_MEAS_STALE,
    MODE_CONTROLLER,
    MODE_DONE,
    POLICY_IDS,
    TIMING_MODES,
    signal_range,
)
from dbc.paramblock import param_block_frames
from dbc.protocol import READY, REPORT, SAFE_AFTER_TICKS, STOP
from plant_emulator.params import PlantParams

TICKS = 40                  # lockstep ticks of the fault runs
ANSWER_TIMEOUT_S = 10.0     # the wait for one command (a Python node under qemu TCG is slow)
STALE_S = 0.05              # docs/bus.md: no complete tick for 50 ms -> hold and flag
SILENCE_S = 0.5             # the plant's silence in the stale test (10 x STALE_S)
UNKNOWN_ID = 0x7E5          # in no message of the DBC
KILL_TICK = 30              # the kill test: the controller dies as the plant begins this tick
KILL_RUN_S = 0.6            # ... of a 60-tick run
PUSH_TICKS, PUSH_AT, REPLAY_AT = 25, 4, 15  # the push test: block before these ticks' frames
# the lockstep test: 200 ticks of the vcan suite's scenario (bench/guest/vcan.py), never a timeout
LOCKSTEP_WIND, LOCKSTEP_NOISE_SEED, LOCKSTEP_S, LOCKSTEP_TIMEOUT_S = "dryden:seed=3", 5, 2.0, 10.0
ENERGY_KEYS = ("energy_star_J", "energy_aero_J", "energy_elec_J", "energy_error_J",
               "energy_friction_J", "energy_copper_J", "ke_end_J", "max_current_A",
               "max_voltage_V", "max_omega_rad_s", "efficiency_aero", "efficiency_elec")
# tick -> the faulty frames sent between its measurements and its status
FAULT_PLAN = {5: ("bad_crc",), 8: ("replay",), 11: ("out_of_range",) * 2, 14: ("bad_dlc",),
              17: ("unknown_id",) * 3, 20: ("bad_crc", "replay", "status_replay"),
              26: ("status_replay",), 30: ("out_of_range", "bad_dlc", "unknown_id")}
# the Decoder's reject reason of each fault (docs/bus.md, "Validation")
REASON = {"bad_crc": "bad_crc", "replay": "bad_counter", "status_replay": "bad_counter",
          "out_of_range": "out_of_range", "bad_dlc": "bad_dlc", "unknown_id": "unknown_id"}


def expected_rejects(plan: dict[int, tuple[str, ...]], reason: dict[str, str],
                     hears_unknown_ids: bool) -> dict[str, int]:
    """The reject counts by reason that the faults of ``plan`` must leave (``reason``: fault ->
    reject reason); unknown ids 0 for a node behind kernel filters. Both node suites use it."""
    expected = {r: 0 for r in reason.values()}
    for faults in plan.values():
        for fault in faults:
            expected[reason[fault]] += 1
    if not hears_unknown_ids:
        expected["unknown_id"] = 0
    return expected


def measurements(tick: int) -> tuple[dict, dict]:
    """PlantMeasA and PlantMeasB signals of ``tick``: a turbine speeding up in a wavy wind
    (U_w [m/s], Omega_r [rad/s], I_L [A], V_L [V])."""
    t16 = tick & 0xFFFF
    a = {"U_w": round(8.0 + 0.8 * math.sin(tick / 6.0), 2), "Omega_r": round(9.0 + 0.05 * tick, 3),
         "MeasA_Tick16": t16}
    b = {"I_L": round(1.5 + 0.01 * tick, 3), "V_L": round(11.0 + 0.04 * tick, 2),
         "MeasB_Tick16": t16}
    return a, b


@dataclass
class Answers:
    """What the controller sent: (TickEcho, I_L_ref) of each CtrlCommand, and each CtrlStatus."""

    commands: list[tuple[int, float]] = field(default_factory=list)
    statuses: list[dict] = field(default_factory=list)
    arrived: threading.Condition = field(default_factory=threading.Condition)


class ScriptedPlant(can.Listener):
    """The plant's side of the bus, scripted: genuine frames through the codec, faulty ones
    built from them, and every CtrlCommand and CtrlStatus the controller sends."""

    def __init__(self, bus: BusConfig):
        self.encoder = Encoder()
        self.decoder = Decoder({"CtrlCommand", "CtrlStatus"})
        self.answers = Answers()
        self._bus = bus.open()
        self._notifier = can.Notifier(self._bus, [self], timeout=0.05)
        self._last: dict[str, can.Message] = {}

    def on_message_received(self, msg: can.Message) -> None:
        decoded = self.decoder.decode(msg)
        if decoded is None:
            return
        name, s = decoded
        with self.answers.arrived:
            if name == "CtrlCommand":
                self.answers.commands.append((int(s["TickEcho"]), float(s["I_L_ref"])))
            else:
                self.answers.statuses.append(s)
            self.answers.arrived.notify_all()

    def close(self) -> None:
        self._notifier.stop(timeout=1.0)
        self._bus.shutdown()

    def _send(self, msg: can.Message) -> None:
        self._bus.send(msg, timeout=1.0)

    def send_frames(self, frames: list[can.Message]) -> None:
        """Frames of another sender (a parameter block), as they are."""
        for msg in frames:
            self._send(msg)

    def genuine(self, name: str, values: dict) -> None:
        self._last[name] = msg = self.encoder.encode(name, values)
        self._send(msg)

    def tick(self, tick: int, timing: str = "LOCKSTEP", faults: tuple[str, ...] = ()) -> None:
        """One tick of the plant: its measurements, ``faults``, then its status."""
        a, b = measurements(tick)
        self.genuine("PlantMeasA", a)
        self.genuine("PlantMeasB", b)
        for fault in faults:
            if fault != "status_replay":
                self.inject(fault, tick)
        self.genuine("PlantStatus", {"PlantMode": MODE_CONTROLLER, "Faults": 0, "Tick": tick,
                                     "TimingMode": TIMING_MODES[timing]})
        if "status_replay" in faults:
            self.inject("status_replay", tick)

    def done(self, tick: int) -> None:
        """PlantStatus DONE: the run is over, the controller stops by itself."""
        self.genuine("PlantStatus", {"PlantMode": MODE_DONE, "Faults": 0, "Tick": tick,
                                     "TimingMode": TIMING_MODES["REALTIME"]})

    def inject(self, fault: str, tick: int) -> None:
        """One faulty frame that, were it accepted, would change ``tick``'s command."""
        a, _ = measurements(tick)
        last_a = self._last["PlantMeasA"]
        next_counter = (last_a.data[1] + 1) & 0xF  # what the next genuine frame will carry
        wrong = dict(a, U_w=a["U_w"] + 5.0)
        if fault == "bad_crc":
            msg = Encoder().encode("PlantMeasA", wrong, counter=next_counter)
            msg.data[0] ^= 0x5A
        elif fault == "replay":  # a copy of the tick's PlantMeasA: its counter repeats
            msg = can.Message(arbitration_id=last_a.arbitration_id, data=bytes(last_a.data),
                              is_extended_id=False)
        elif fault == "status_replay":  # the tick's PlantStatus once more: never a second step
            last = self._last["PlantStatus"]
            msg = can.Message(arbitration_id=last.arbitration_id, data=bytes(last.data),
                              is_extended_id=False)
        elif fault == "out_of_range":  # above the DBC maximum, with a valid CRC and counter
            too_fast = dict(a, U_w=signal_range("PlantMeasA", "U_w")[1] + 50.0)
            msg = Encoder().encode("PlantMeasA", too_fast, counter=next_counter, strict=False)
        elif fault == "bad_dlc":
            good = Encoder().encode("PlantMeasA", wrong, counter=next_counter)
            msg = can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:7]),
                              is_extended_id=False)
        elif fault == "unknown_id":
            msg = can.Message(arbitration_id=UNKNOWN_ID, data=bytes(8), is_extended_id=False)
        else:
            raise ValueError(f"unknown fault {fault!r}")
        self._send(msg)

    def wait_for(self, condition, timeout_s: float = ANSWER_TIMEOUT_S) -> None:
        with self.answers.arrived:
            if not self.answers.arrived.wait_for(lambda: condition(self.answers), timeout_s):
                raise AssertionError(f"no answer within {timeout_s} s: "
                                     f"{self.answers.commands[-3:]}")


class ControllerUnderTest:
    """A controller node on a bus, running the kw2 law: started, stopped, and its report."""

    #: whether the bus delivers frames of unknown ids to the node (SocketCAN's kernel filters
    #: drop them before the node; python-can's virtual bus does not filter)
    hears_unknown_ids: bool

    def start(self) -> None:
        raise NotImplementedError

    def stop(self) -> dict:
        """Stop the node; its report (the ``nodes`` entry of ``bench run --json``), or {} for a
        node that was killed and took its report with it."""
        raise NotImplementedError

    def kill(self) -> None:
        """Die at once, answering nothing more (returns once the node is gone)."""
        raise NotImplementedError


def started(node: ControllerUnderTest) -> ControllerUnderTest:
    """``node``, started (the ``controller`` fixtures' helper)."""
    node.start()
    return node


class ScriptedPlantSuite:
    """The tests against a :class:`ScriptedPlant`: faulty frames, stale measurements. A subclass
    provides the fixtures ``bus`` (the :class:`BusConfig`) and ``controller``
    (``controller(spec="kw2", key_file=None)`` builds and starts a new
    :class:`ControllerUnderTest` on it running that controller spec, with that key file)."""

    @pytest.fixture
    def plant(self, bus: BusConfig) -> Iterator[ScriptedPlant]:
        plant = ScriptedPlant(bus)
        yield plant
        plant.close()

    def lockstep_run(self, controller, plant: ScriptedPlant, plan: dict, ticks: int = TICKS,
                     blocks: dict | None = None, **node_args) -> tuple[ControllerUnderTest, dict,
                                                                        list]:
        """``ticks`` lockstep ticks with the faults of ``plan`` and, before tick k's frames, the
        frames ``blocks[k]``: the node (``controller(**node_args)``), its report, and its
        commands."""
        node = controller(**node_args)
        try:
            for k in range(ticks):
                plant.send_frames((blocks or {}).get(k, []))
                plant.tick(k, faults=plan.get(k, ()))
                plant.wait_for(lambda ans, k=k: any(t == k for t, _ in ans.commands))
            time.sleep(0.05)  # a late, wrong second answer would arrive by now
        finally:
            report = node.stop()
        return node, report, list(plant.answers.commands)

    def test_faulty_frames_are_counted_by_reason_and_never_change_a_command(
            self, controller, bus: BusConfig) -> None:
        clean_plant = ScriptedPlant(bus)
        try:
            _, clean, clean_commands = self.lockstep_run(controller, clean_plant, {})
        finally:
            clean_plant.close()
        faulted_plant = ScriptedPlant(bus)
        try:
            node, report, commands = self.lockstep_run(controller, faulted_plant, FAULT_PLAN)
        finally:
            faulted_plant.close()
        assert clean["frames_rejected"] == 0 and clean["steps"] == TICKS
        # one command per tick, in order, equal to the clean run's to the last bit
        assert [t for t, _ in commands] == list(range(TICKS))
        assert commands == clean_commands
        expected = expected_rejects(FAULT_PLAN, REASON, node.hears_unknown_ids)
        assert report["frames_rejected_by_reason"] == expected
        assert report["frames_rejected"] == sum(expected.values())
        assert report["steps"] == TICKS and report["incomplete_ticks"] == 0
        assert report["held_commands"] == 0 and report["stale_events"] == 0

    def test_an_authenticated_push_runs_from_its_tick_on_and_its_replay_is_refused(
            self, controller, bus: BusConfig, tmp_path) -> None:
        """rlmcmc with a key file; a block of version v + 1 (what `bench push` sends: HMAC tag,
        fresh freshness) before tick PUSH_AT, the same frames again before REPLAY_AT. The
        estimator does not depend on the policy and the scripted plant's readings not on the
        commands, so from PUSH_AT on every command must be the new theta's, as a run of the new
        theta from the start gives them, and before it the shipped theta's."""
        key_file = tmp_path / "param.key"
        key_file.write_bytes(bytes(range(32)))
        key_file.chmod(0o600)
        doc = load_theta(shipped_theta_path())[1]
        version = int(doc["version"]) + 1
        # a paper-policy theta (the shipped S3's with other weights): other commands than the
        # shipped theta's on the scripted readings, whatever the shipped policy is
        pushed = load_theta(DATA_DIR / "theta_S3.json")[0]
        pushed[6:] *= 0.8
        pushed_file = tmp_path / "pushed.json"
        pushed_file.write_text(json.dumps({"policy": "rbf-paper", "theta": pushed.tolist(),
                                           "version": version}))
        key = load_key(key_file)
        block = param_block_frames(Encoder(), version, pushed, key=key,
                                   freshness=next_freshness(key))
        runs = {}
        for name, spec, blocks in (("shipped", "rlmcmc", None), ("new", f"rbf:{pushed_file}", None),
                                   ("pushed", "rlmcmc", {PUSH_AT: block, REPLAY_AT: block})):
            plant = ScriptedPlant(bus)
            try:
                runs[name] = self.lockstep_run(controller, plant, {}, PUSH_TICKS, blocks,
                                               spec=spec, key_file=str(key_file))[1:]
                runs[name] += (list(plant.answers.statuses),)
            finally:
                plant.close()
        report, commands, statuses = runs["pushed"]
        assert runs["shipped"][1][PUSH_AT:] != runs["new"][1][PUSH_AT:]  # the push can show
        assert commands[:PUSH_AT] == runs["shipped"][1][:PUSH_AT]
        assert commands[PUSH_AT:] == runs["new"][1][PUSH_AT:]
        assert report["params_applied"] == 1 and report["param_applied_ticks"] == [PUSH_AT]
        assert report["param_version"] == version and report["param_auth"] == "hmac-sha256-64"
        assert {k: v for k, v in report["param_rejects"].items() if v} == {"stale": 1}
        # CtrlStatus (steps 1, 11, 21) reports the version that runs, never back
        assert [(st["ParamVersion"], st["PolicyId"]) for st in statuses] == \
            [(version - 1, POLICY_IDS["rlmcmc"])] + [(version, POLICY_IDS["rbf-paper"])] * 2

    def test_stale_measurements_hold_the_last_command_and_flag_it_until_the_plant_is_back(
            self, controller, plant: ScriptedPlant) -> None:
        node = controller()
        try:
            for k in range(5):  # a realtime plant, every 10 ms
                plant.tick(k, timing="REALTIME")
                plant.wait_for(lambda ans, k=k: any(t == k for t, _ in ans.commands))
                time.sleep(0.01)
            time.sleep(SILENCE_S)  # silent for 10 x STALE_S
            held = list(plant.answers.commands)
            stale_statuses = list(plant.answers.statuses)
            for k in range(5, 11):  # back: steps 6..11, and the status of step 11
                plant.tick(k, timing="REALTIME")
                plant.wait_for(lambda ans, k=k: any(t == k for t, _ in ans.commands))
            plant.wait_for(lambda ans: any(not s["Health"] & (H_MEAS_STALE | H_HOLDING)
                                           for s in ans.statuses[len(stale_statuses):]))
            plant.done(11)  # before it could go stale again
        finally:
            report = node.stop()
        answered_4 = [i for t, i in held if t == 4]
        assert len(answered_4) > 5  # the answer to tick 4, then repeats of it while stale
        assert len(set(answered_4)) == 1
        assert any(s["Health"] & H_MEAS_STALE and s["Health"] & H_HOLDING for s in stale_statuses)
        # at least the one silence: a loaded host (the qemu guest) may leave 50 ms between two
        # of the plant's ticks elsewhere too, and each such gap is a stale event of its own
        assert report["stale_events"] >= 1, report
        assert report["held_commands"] >= len(answered_4) - 1, report
        assert report["steps"] == 11 and report["frames_rejected"] == 0


class PlantEmulatorSuite:
    """The tests with the plant emulator itself (``PlantNode``, a thread of this process):
    lockstep energies, a killed controller. Fixtures as :class:`ScriptedPlantSuite`."""

    @pytest.mark.parametrize("policy", ["kw2", "rlmcmc"])
    def test_lockstep_energies_equal_the_offline_simulator(self, controller, bus: BusConfig,
                                                           policy: str) -> None:
        """The plant emulator itself (a thread of this process) and the node in lockstep: the
        same energies as `bench simulate`'s rollout of the same wind, noise and policy, bit for
        bit (the C node computes in double what the kernels compute: docs/c-controller.md)."""
        spec = BenchSpec(LOCKSTEP_WIND, policy, LOCKSTEP_S, seed=LOCKSTEP_NOISE_SEED,
                         lockstep_timeout_s=LOCKSTEP_TIMEOUT_S)
        scenario = run_scenario(spec)
        node = controller(policy)
        try:
            report = make_plant_node(spec, bus, scenario).run()
        finally:
            ctl = node.stop()
        offline = scenario.run(policy).metrics
        ticks = round(LOCKSTEP_S / spec.plant_params().dt_control_s)
        assert report["ticks"] == report["applied_ticks"] == ticks
        assert report["command_timeouts"] == 0 and ctl["steps"] == ticks
        for key in ENERGY_KEYS:
            assert report["metrics"][key] == offline[key], (key, report["metrics"][key],
                                                            offline[key])
        assert report["metrics"]["faults"] == offline["faults"]

    def test_a_killed_controller_leaves_the_plant_in_its_safe_law(
            self, controller, bus: BusConfig) -> None:
        """The plant emulator itself (a thread of this process) in lockstep; the controller dies
        as the plant begins KILL_TICK (its answers to every earlier tick are in)."""
        timeout_s = 0.25 if bus.interface == "virtual" else 1.0  # per silent tick
        spec = BenchSpec("step:10", "kw2", KILL_RUN_S, seed=1, lockstep_timeout_s=timeout_s,
                         safe_wait_s=0.002)
        node = controller()

        def kill_at(tick: int) -> None:
            if tick == KILL_TICK:
                node.kill()

        plant = make_plant_node(spec, bus, tick_hook=kill_at)
        try:
            report = plant.run()
        finally:
            node.stop()
        ticks = round(KILL_RUN_S / spec.plant_params().dt_control_s)
        first_safe = KILL_TICK + SAFE_AFTER_TICKS - 1  # the 10th silent period
        assert report["ticks"] == ticks  # the run completes
        assert report["applied_ticks"] == KILL_TICK
        assert report["last_command_tick"] == KILL_TICK - 1
        assert report["first_safe_tick"] == first_safe and report["safe_law_entries"] == 1
        assert report["safe_law_ticks"] == ticks - first_safe
        # every tick from the kill on timed out: 9 waits of the full timeout, then the safe law
        assert report["timeout_spans"] == [[KILL_TICK, ticks - KILL_TICK]]
        assert "command_timeout" in report["metrics"]["faults"]
        assert report["metrics"]["max_current_A"] <= spec.plant_params().i_max_a + 1e-9


class ControllerNodeSuite(ScriptedPlantSuite, PlantEmulatorSuite):
    """Every test of both."""


class PythonController(ControllerUnderTest):
    """controller.node.ControllerNode running ``spec`` (kw2, rlmcmc, ...), in a thread of this
    process."""

    def __init__(self, bus: BusConfig, spec: str = "kw2", key_file: str | None = None):
        params = PlantParams()
        self.hears_unknown_ids = bus.interface != "socketcan"
        policy = parse_controller(spec).bind(params)
        auth = controller_auth(key_file) if key_file else None
        self.node = ControllerNode(bus, ControllerRuntime(policy, params), stale_s=STALE_S,
                                   auth=auth)
        self._report: dict = {}
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self._report = self.node.run()

    def start(self) -> None:
        self._thread.start()
        assert self.node.started.wait(10.0), "the Python controller node did not start"

    def stop(self) -> dict:
        self.node.stop()
        self._thread.join(10.0)
        return self._report

    def kill(self) -> None:
        self.node.kill()
        self._thread.join(10.0)


READY_TIMEOUT_S = 10.0   # CController.start: the C node's READY line


class CController(ControllerUnderTest):
    """The C controller node (controller/c/) running ``c:<spec>`` (kw2, rlmcmc, rbf:FILE), as
    its own process on SocketCAN."""

    hears_unknown_ids = False  # its raw socket has kernel filters

    def __init__(self, program: str, channel: str, spec: str = "kw2",
                 key_file: str | None = None):
        self.argv = [program, *node_arguments(f"c:{spec}", channel, key_file)]
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        """Start the node and wait up to READY_TIMEOUT_S for its READY line (a node that hangs
        before it is killed and fails the test instead of hanging the suite)."""
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            if not sel.select(READY_TIMEOUT_S):
                self.proc.kill()
                self.proc.wait(10.0)
                raise AssertionError(f"the C node said nothing in {READY_TIMEOUT_S:g} s")
        line = self.proc.stdout.readline()
        assert line.strip() == READY, f"the C node said {line!r}"

    def kill(self) -> None:
        self.proc.kill()  # SIGKILL
        self.proc.wait(10.0)

    def stop(self) -> dict:
        if self.proc.returncode == -9:  # killed: no report
            return {}
        out, _ = self.proc.communicate(STOP + "\n", timeout=10.0)
        reports = [ln for ln in out.splitlines() if ln.startswith(REPORT)]
        assert self.proc.returncode == 0 and reports, f"C node exit {self.proc.returncode}: {out}"
        return json.loads(reports[-1][len(REPORT):])
