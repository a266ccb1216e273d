"""`bench push` and the authenticated parameter block (docs/bus.md, "Parameter block"; docs/cli.md,
"bench push"), on python-can's virtual bus with thread nodes.

A push from a separate process reaches nothing on the virtual bus, so the runs here push from
inside the test process: the plant's tick hook (called before tick k is published) sends the
frames, so they reach the controller before z_k and the block runs from control step k on.
"""

from __future__ import annotations

import json
import math
import os
import struct
import threading
from pathlib import Path

import can
import pytest

import controller.node
from bench.cli import main as bench_main
from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec, Fault
from bench.push import push
from controller.policies import THETA_S0
from dbc.auth import (
    ACCEPTED_SUFFIX,
    KEY_ENV,
    PUSHED_SUFFIX,
    ParamKey,
    controller_auth,
    load_key,
    next_freshness,
)
from dbc.bus import resolve_bus
from dbc.codec import Decoder, Encoder
from dbc.database import H_PARAM_REJECTED, PARAM_MESSAGES, database
from dbc.errors import SpecError
from dbc.mcap_reader import read_decoded, read_raw, to_can_message
from dbc.node import Node
from dbc.paramblock import BLOCK_REJECT_REASONS, ParamAssembler, param_block_frames
from learner.sim.simulator import Scenario

PUSHED = [20.0] * 6 + [-3.0] * 6  # drives I_L_ref to 0: visibly different energies
PARAM_IDS = [database().get_message_by_name(n).frame_id for n in PARAM_MESSAGES]
ENERGY_KEYS = ("energy_elec_J", "energy_aero_J", "ke_end_J", "max_current_A")
# lockstep wait of the runs whose energies are compared: on a loaded machine a 0.25 s wait can
# time out, and a tick stepped without its command changes the energies
LONG_WAIT_S = 2.0


def write_theta(path: Path, theta, version: int) -> Path:
    path.write_text(json.dumps({"policy": "rbf-paper", "theta": list(theta), "version": version}))
    return path


def write_key(folder: Path, key: bytes | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "param.key"
    path.write_bytes(os.urandom(32) if key is None else key)
    path.chmod(0o600)  # a key file others may read is refused (ssh's rule)
    return path


def node(result: dict, role: str, index: int = 0) -> dict:
    return [n for n in result["nodes"] if n["role"] == role][index]


def offline(spec: BenchSpec) -> dict:
    return Scenario(spec.wind, spec.duration_s, spec.plant_params(), seed=spec.seed).run(
        spec.controller).metrics


class Sender(Node):
    """A test node that sends prepared frames (a recorded or crafted push) from a tick hook."""

    role = "test_sender"


def run_with_pushes(spec: BenchSpec, bus, plan: dict, faults=(), log=None) -> dict:
    """run_bench with ``plan`` = {tick: [frames or a callable]} sent before tick k is published."""
    sender = Sender(bus)
    sender.start()

    def hook(k):
        for item in plan.get(k, ()):
            if callable(item):
                item()
            else:
                for frame in item:
                    sender.send_raw(frame)

    try:
        return run_bench(spec, bus, faults=list(faults), tick_hook=hook, log=log)
    finally:
        sender.close()


@pytest.fixture
def bus():
    return resolve_bus("virtual")


@pytest.fixture(scope="module")
def base_theta(tmp_path_factory) -> Path:
    """The theta the controller starts with (version 3)."""
    return write_theta(tmp_path_factory.mktemp("theta") / "start.json", THETA_S0, 3)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, base_theta) -> dict:
    """One keyed run with a good push at tick 100 (bench.push.push, from the tick hook), recorded
    to MCAP; its push frames, read back from the log, are the replays of the other tests."""
    tmp = tmp_path_factory.mktemp("recorded")
    key_file = write_key(tmp / "keys")
    push_file = write_theta(tmp / "pushed.json", PUSHED, 4)
    bus = resolve_bus("virtual")
    spec = BenchSpec("step:9", f"rbf:{base_theta}", 3.0, seed=1, key_file=str(key_file),
                     lockstep_timeout_s=LONG_WAIT_S)
    pushed = {}
    log = tmp / "run.mcap"

    def do_push():
        pushed.update(push(push_file, bus, str(key_file)))

    result = run_with_pushes(spec, bus, {100: [do_push]}, log=str(log))
    frames = [to_can_message(f) for _, f in read_raw(log, ids=PARAM_IDS)]
    return {"result": result, "push": pushed, "key_file": key_file, "log": log, "spec": spec,
            "frames": frames, "tmp": tmp}


def fresh_key_copy(recorded: dict, folder: Path) -> Path:
    """The recorded run's key in a folder of its own: a controller with no freshness history."""
    return write_key(folder, recorded["key_file"].read_bytes())


# ---- a good push -------------------------------------------------------------------------------

def test_a_good_authenticated_push_takes_effect_within_one_control_period(recorded):
    result, pushed = recorded["result"], recorded["push"]
    ctl = node(result, "controller")
    assert pushed["authenticated"] and pushed["frames_sent"] == pushed["frames"] == 1 + 1 + 14 + 1
    # the last frame went out before tick 100 was published: control step 100 runs the new theta
    assert ctl["param_applied_ticks"] == [100] and ctl["params_applied"] == 1
    assert ctl["param_rejects"] == {} and ctl["param_auth"] == "hmac-sha256-64"
    assert result["param_version"] == 4
    assert node(result, "plant")["controller_status"]["ParamVersion"] == 4
    assert result["energy_elec_J"] != offline(recorded["spec"])["energy_elec_J"]
    # the freshness is recorded on both sides, beside the key file
    fresh = pushed["freshness"]
    assert ctl["param_freshness"] == fresh
    key_file = recorded["key_file"]
    accepted = json.loads(Path(f"{key_file}{ACCEPTED_SUFFIX}").read_text())
    assert accepted == {"highest_accepted_freshness": fresh}
    assert json.loads(Path(f"{key_file}{PUSHED_SUFFIX}").read_text()) == {
        "last_pushed_freshness": fresh}


def test_the_recorder_records_freshness_and_tag_but_never_the_key(recorded):
    log, key = recorded["log"], recorded["key_file"].read_bytes()
    (_, fresh), = read_decoded(log, "ParamFresh")
    (_, auth), = read_decoded(log, "ParamAuth")
    assert fresh["BlockFreshness"] == recorded["push"]["freshness"]
    assert 0 <= auth["BlockTag"] < 2**64
    assert len(read_decoded(log, "ParamData")) == 14
    assert key not in log.read_bytes() and key.hex() not in log.read_text(errors="replace")
    assert [f.arbitration_id for f in recorded["frames"]] == [0x600, 0x602] + [0x601] * 14 + [0x603]


# ---- rejects -----------------------------------------------------------------------------------

def test_every_bad_push_is_rejected_by_reason_and_the_running_theta_stays(recorded, tmp_path):
    """After the recorded push (accepted by a controller that never saw it), a replay, a wrong
    tag, a stale freshness, a bad CRC, a truncated transfer and out-of-range thetas."""
    key_file = fresh_key_copy(recorded, tmp_path / "keys")
    key = load_key(key_file)
    other = ParamKey(Path("other"), os.urandom(32))
    fresh = recorded["push"]["freshness"]
    enc = Encoder()

    def block(theta=PUSHED, version=5, freshness=fresh + 1, signer=key, **kw):
        return param_block_frames(enc, version, theta, key=signer, freshness=freshness, **kw)

    truncated = block()
    del truncated[5]  # a lost segment
    spec = BenchSpec("step:9", recorded["spec"].controller, 3.0, seed=1, key_file=str(key_file),
                     lockstep_timeout_s=LONG_WAIT_S)
    plan = {100: [recorded["frames"]],                    # accepted: version 4
            110: [recorded["frames"]],                    # replayed: stale
            120: [block(signer=other)],                   # wrong key: bad_tag
            130: [block(tag=12345)],                      # wrong tag: bad_tag
            140: [block(freshness=fresh)],                # freshness not above the accepted one
            150: [block(version=4, freshness=fresh + 9)],  # version not above the running one
            160: [block(crc=99)],                         # bad_crc
            170: [truncated],                             # truncated
            180: [block()[:4] + block(signer=other)],     # header before the last one finished
            190: [block(theta=[-1.0] + PUSHED[1:]),       # sigma <= 0: out_of_range
                  block(theta=[math.nan] + PUSHED[1:])],  # NaN: out_of_range
            200: [param_block_frames(enc, 5, PUSHED)]}    # no freshness, no tag: bad_tag
    result = run_with_pushes(spec, resolve_bus("virtual"), plan)
    ctl = node(result, "controller")
    assert ctl["param_rejects"] == {"stale": 3, "bad_tag": 4, "bad_crc": 1, "truncated": 2,
                                    "out_of_range": 2}
    assert set(ctl["param_rejects"]) == set(BLOCK_REJECT_REASONS)
    assert ctl["params_applied"] == 1 and ctl["param_applied_ticks"] == [100]
    assert result["param_version"] == 4 and ctl["param_freshness"] == fresh
    assert node(result, "plant")["controller_status"]["Health"] & H_PARAM_REJECTED
    # the theta of the accepted push ran to the end: the same energies as the recorded run
    for k in ENERGY_KEYS:
        assert result[k] == recorded["result"][k], k
    assert json.loads(Path(f"{key_file}{ACCEPTED_SUFFIX}").read_text())[
        "highest_accepted_freshness"] == fresh
    assert ctl["frames_rejected"] == 0  # every frame was well formed: block rejects only


def test_a_replay_after_a_controller_restart_is_stale(recorded, tmp_path):
    key_file = fresh_key_copy(recorded, tmp_path / "keys")
    spec = BenchSpec("step:9", recorded["spec"].controller, 3.0, seed=1, key_file=str(key_file),
                     lockstep_timeout_s=0.1)
    faults = [Fault(150, "kill_controller"), Fault(152, "restart_controller")]
    result = run_with_pushes(spec, resolve_bus("virtual"),
                             {100: [recorded["frames"]], 200: [recorded["frames"]]}, faults)
    first, second = node(result, "controller", 0), node(result, "controller", 1)
    assert first["params_applied"] == 1 and first["param_version"] == 4
    # the restarted controller starts from its theta file (version 3), so version 4 would pass:
    # the freshness it read from the state file makes the replay stale
    assert second["param_rejects"] == {"stale": 1} and second["params_applied"] == 0
    assert second["param_version"] == 3 and result["param_version"] == 3


def test_a_new_controller_reads_the_freshness_of_the_old_one(recorded):
    """The recorded run's own key folder: a new controller (process) rejects its replay."""
    auth = controller_auth(recorded["key_file"])
    assert auth.store.highest == recorded["push"]["freshness"]
    asm = ParamAssembler(auth)
    dec = Decoder(set(PARAM_MESSAGES))
    for frame in recorded["frames"]:
        assert asm.feed(*dec.decode(frame), running_version=3) is None
    assert asm.rejects == {"stale": 1}


# ---- without a key -----------------------------------------------------------------------------

def test_without_a_key_blocks_are_accepted_on_crc_alone_with_one_notice(recorded, bus, capsys,
                                                                        monkeypatch):
    monkeypatch.setattr(controller.node, "_noticed", set())
    spec = BenchSpec("step:9", recorded["spec"].controller, 3.0, seed=1, lockstep_timeout_s=0.1)
    plain = param_block_frames(Encoder(), 6, PUSHED)
    faults = [Fault(150, "kill_controller"), Fault(152, "restart_controller")]
    result = run_with_pushes(spec, bus, {100: [recorded["frames"]], 200: [plain]}, faults)
    first, second = node(result, "controller", 0), node(result, "controller", 1)
    assert first["param_auth"] == "none" and first["param_applied_ticks"] == [100]
    assert second["param_applied_ticks"] == [200] and result["param_version"] == 6
    assert first["param_rejects"] == second["param_rejects"] == {}
    err = capsys.readouterr().err.splitlines()
    assert err == [controller.node.NO_KEY_NOTICE]  # once, though two controllers started
    assert "CRC-32 alone" in err[0]


def test_a_keyed_controller_prints_no_notice(recorded, bus, capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(controller.node, "_noticed", set())
    key_file = fresh_key_copy(recorded, tmp_path)
    run_bench(BenchSpec("step:9", "kw2", 0.2, key_file=str(key_file)), bus)
    assert capsys.readouterr().err == ""


# ---- the command -------------------------------------------------------------------------------

def test_bench_push_version_check_confirms_or_reports_a_rejected_block(recorded, tmp_path,
                                                                      capsys):
    """`bench push --version-check --json` in a thread of the test process, against a running
    controller: a new version is confirmed; the same version again is rejected (stale), exit 1."""
    key_file = fresh_key_copy(recorded, tmp_path / "keys")
    push_file = write_theta(tmp_path / "pushed.json", PUSHED, 4)
    bus = resolve_bus("virtual")
    spec = BenchSpec("step:9", recorded["spec"].controller, 5.0, seed=1, key_file=str(key_file))
    codes, threads = [], []

    def cli_push():
        argv = ["push", "--theta", str(push_file), "--interface", "virtual", "--channel",
                bus.channel, "--key-file", str(key_file), "--version-check", "--json"]
        t = threading.Thread(target=lambda: codes.append(bench_main(argv)))
        threads.append(t)
        t.start()

    run_with_pushes(spec, bus, {50: [cli_push], 300: [cli_push]})
    for t in threads:
        t.join(10.0)
    out = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert codes == [0, 1]
    assert out[0]["version_check"]["confirmed"] and out[0]["version_check"]["param_version"] == 4
    assert out[1]["version_check"]["rejected"] and not out[1]["version_check"]["confirmed"]
    assert out[1]["freshness"] > out[0]["freshness"]


def test_bench_push_line_without_json(recorded, tmp_path, capsys):
    key_file = fresh_key_copy(recorded, tmp_path)
    push_file = write_theta(tmp_path / "p.json", PUSHED, 4)
    listener = can.Bus(interface="virtual", channel="push-line")
    try:
        code = bench_main(["push", "--theta", str(push_file), "--interface", "virtual",
                           "--channel", "push-line", "--key-file", str(key_file)])
        frames = [listener.recv(1.0) for _ in range(17)]
    finally:
        listener.shutdown()
    assert code == 0
    out = capsys.readouterr()
    line, = out.out.splitlines()
    assert "version 4" in line and "authenticated" in line and "17 of 17 frames" in line
    assert [f.arbitration_id for f in frames] == [0x600, 0x602] + [0x601] * 14 + [0x603]
    # the tag checks out with the key, over the freshness the pusher recorded
    asm = ParamAssembler(controller_auth(key_file))
    dec = Decoder(set(PARAM_MESSAGES))
    blocks = [asm.feed(*dec.decode(f), running_version=0) for f in frames]
    assert blocks[-1].version == 4 and list(blocks[-1].theta) == PUSHED


def _bad_input_cases(tmp_path):
    good = write_theta(tmp_path / "good.json", PUSHED, 4)
    key = write_key(tmp_path / "k")
    short = tmp_path / "short.key"
    short.write_bytes(os.urandom(16))
    zeros = tmp_path / "zeros.key"
    zeros.write_bytes(bytes(32))
    bad_theta = tmp_path / "bad.json"
    bad_theta.write_text(json.dumps({"policy": "rbf-paper", "theta": [0.0] * 12, "version": 4}))
    v0 = write_theta(tmp_path / "v0.json", PUSHED, 0)
    on = ["--interface", "virtual", "--channel", "push-bad"]
    return [
        (["--theta", str(tmp_path / "missing.json"), "--key-file", str(key), *on], "missing.json"),
        (["--theta", str(bad_theta), "--key-file", str(key), *on], "sigma"),
        (["--theta", str(v0), "--key-file", str(key), *on], "version"),
        (["--theta", str(good), "--key-file", str(key), "--interface", "nope", "--channel", "x"],
         "nope"),
        (["--theta", str(good), "--key-file", str(key), "--interface", "udp_multicast",
          "--channel", "x"], "udp_multicast"),
        (["--theta", str(good), "--key-file", str(key), "--interface", "virtual"], "virtual"),
        (["--theta", str(good), "--key-file", str(tmp_path / "nokey"), *on], "nokey"),
        (["--theta", str(good), "--key-file", str(short), *on], "16 bytes"),
        (["--theta", str(good), "--key-file", str(zeros), *on], "not random"),
        (["--theta", str(good), *on], "16 bytes", {KEY_ENV: str(short)}),
    ]


def test_bench_push_bad_input_is_one_line_exit_2_and_nothing_sent(tmp_path, capsys, monkeypatch):
    listener = can.Bus(interface="virtual", channel="push-bad")
    try:
        for case in _bad_input_cases(tmp_path):
            argv, needle = case[0], case[1]
            with monkeypatch.context() as m:
                for name, value in (case[2] if len(case) > 2 else {}).items():
                    m.setenv(name, value)
                assert bench_main(["push", *argv]) == 2, argv
            err = capsys.readouterr().err.splitlines()
            assert len(err) == 1 and needle in err[0] and err[0].startswith("bench push: error:"), err
        assert listener.recv(0.05) is None  # nothing was sent
    finally:
        listener.shutdown()
    assert not (tmp_path / "k" / f"param.key{PUSHED_SUFFIX}").exists()  # no freshness used up


@pytest.mark.parametrize("verb", ["run", "soak"])
def test_run_and_soak_refuse_a_bad_key_file_before_any_node(verb, tmp_path, capsys, monkeypatch):
    short = tmp_path / "short.key"
    short.write_bytes(b"x" * 31)
    args = (["run", "--wind", "step:9", "--controller", "kw2", "--duration", "1"] if verb == "run"
            else ["soak", "--hours", "0.001", "--controller", "kw2", "--out", str(tmp_path / "o")])
    assert bench_main([*args, "--interface", "virtual", "--key-file", str(short)]) == 2
    monkeypatch.setenv(KEY_ENV, str(tmp_path / "absent.key"))
    assert bench_main([*args, "--interface", "virtual"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "31 bytes" in err[0] and "absent.key" in err[1]


# ---- the pieces ----------------------------------------------------------------------------------

def _frames_fed(asm, frames, running=0):
    dec = Decoder(set(PARAM_MESSAGES))
    out = None
    for f in frames:
        out = asm.feed(*dec.decode(f), running_version=running) or out
    return out


def test_the_tag_covers_header_freshness_and_payload(tmp_path):
    auth = controller_auth(write_key(tmp_path))
    enc = Encoder()
    good = param_block_frames(enc, 4, PUSHED, key=auth.key, freshness=10)
    # the same tag on another freshness, version or payload does not verify
    for forged in (param_block_frames(enc, 4, PUSHED, key=auth.key, freshness=11),
                   param_block_frames(enc, 5, PUSHED, key=auth.key, freshness=10),
                   param_block_frames(enc, 4, PUSHED[:11] + [-2.0], key=auth.key, freshness=10)):
        forged[-1] = good[-1]
        assert _frames_fed(ParamAssembler(auth), forged) is None
    asm = ParamAssembler(auth)
    assert _frames_fed(asm, good).freshness == 10 and auth.store.highest == 10


def test_frames_out_of_place_and_a_transfer_that_stops_are_truncated(tmp_path):
    auth = controller_auth(write_key(tmp_path))
    now = [0.0]
    asm = ParamAssembler(auth, clock=lambda: now[0])
    frames = param_block_frames(Encoder(), 4, PUSHED, key=auth.key, freshness=10)
    moved = frames[:1] + frames[2:3] + frames[1:2] + frames[3:]  # ParamFresh after segment 1
    assert _frames_fed(asm, moved) is None and asm.rejects == {"truncated": 1}
    assert _frames_fed(asm, frames[:-1]) is None and asm.loading  # the tag has not come yet
    now[0] = 5.0
    asm.expire()
    assert asm.rejects == {"truncated": 2} and not asm.loading
    assert _frames_fed(asm, frames[-1:]) is None  # the late tag of that block: dropped
    assert asm.rejects == {"truncated": 2}
    assert _frames_fed(asm, frames).version == 4
    assert _frames_fed(asm, frames[-1:]) is None  # a tag that belongs to no block at all
    assert asm.rejects == {"truncated": 3}


def test_freshness_only_increases_and_survives_in_its_files(tmp_path):
    key = load_key(write_key(tmp_path))
    assert [next_freshness(key, now=1000.0) for _ in range(3)] == [1000, 1001, 1002]  # a burst
    assert next_freshness(key, now=5000.9) == 5000  # the clock ahead of the last push
    assert next_freshness(key, now=10.0) == 5001    # a clock set back never goes back
    auth = controller_auth(key.path)
    auth.store.accept(77)
    assert controller_auth(key.path).store.highest == 77
    Path(f"{key.path}{ACCEPTED_SUFFIX}").write_text("{\"highest_accepted_freshness\": -1}")
    with pytest.raises(SpecError, match="freshness file"):
        controller_auth(key.path)
    Path(f"{key.path}{PUSHED_SUFFIX}").write_text(json.dumps({"last_pushed_freshness": 2**32 - 1}))
    with pytest.raises(SpecError, match="used up"):
        next_freshness(key)
    assert "key=" not in repr(key) and key.key.hex() not in repr(key)


def test_param_frames_are_classic_8_byte_frames_near_0x600():
    db = database()
    for name, fid in (("ParamHeader", 0x600), ("ParamData", 0x601), ("ParamFresh", 0x602),
                      ("ParamAuth", 0x603)):
        m = db.get_message_by_name(name)
        assert m.frame_id == fid and m.length == 8 and not m.is_fd and m.comment
    tag = db.get_message_by_name("ParamAuth").get_signal_by_name("BlockTag")
    assert tag.length == 64 and tag.start == 0
    frame = param_block_frames(Encoder(), 4, PUSHED, key=ParamKey(Path("k"), b"k" * 32),
                               freshness=1, tag=0x0123456789ABCDEF)[-1]
    assert bytes(frame.data) == struct.pack("<Q", 0x0123456789ABCDEF)

