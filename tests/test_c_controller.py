"""The C controller node (controller/c/, docs/c-controller.md) on a host without kernel CAN: its
core driven through the test harness binary (controller/c/harness.c), frame by frame.

* golden vectors: a bus run of the Python controller recorded in an MCAP; the recorded plant
  frames fed to the C node give the Python node's CtrlCommand and CtrlStatus frames (rlmcmc), and
  the C node's I_L_ref equals ControllerRuntime's on the same measurements (kw2, rbf-rich);
* the E2E and range rejects of dbc.codec.Decoder (bad CRC, bad counter, bad DLC, out of range,
  unknown and extended IDs), the stale-measurement hold of a realtime plant;
* parameter blocks with and without a key (accepted, replayed, bad tag, bad CRC), the freshness
  state file the Python side reads;
* the same golden vectors under AddressSanitizer and UndefinedBehaviorSanitizer; no heap (nm);
  the stack depth from gcc's call graphs;
  the generated codec is the one cantools generates now, and is not in git;
* the reference energies of tests/vcan/test_vcan_c_node.py are still `bench simulate`'s.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import can
import numpy as np
import pytest

from bench.cli import main as bench_main
from bench.orchestration.processes import C_NODE_COMMAND
from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec
from controller.c.build import ROOT, Build, codec_command, ensure_built
from controller.c.child import node_arguments
from controller.c.figures import ENTRY_POINTS, worst_stack
from controller.node import ControllerNode
from controller.policies import rbf_policy
from controller.runtime import ControllerRuntime
from controller.specs import parse_controller
from controller.thetas import DATA_DIR, load_theta, shipped_theta_path
from dbc.auth import ParamKey, block_tag
from dbc.bus import BusConfig
from dbc.codec import Decoder, Encoder
from dbc.database import HEALTH_BITS, POLICY_IDS
from dbc.mcap_reader import read_raw
from dbc.paramblock import param_block_frames
from dbc.protocol import ERROR, READY, REPORT, STOP
from plant_emulator.params import PlantParams

WIND, SEED, DURATION_S = "dryden:seed=3", 5, 20.0
PLANT_IDS = (0x120, 0x121, 0x130)
COMMAND, STATUS = 0x110, 0x140
I_QUANT_A = 0.001


# ---- the harness ---------------------------------------------------------------------------------

def frame_line(t: float, can_id: int, data: bytes, flags: int = 0) -> str:
    return f"R {t:.6f} {can_id} {flags} {len(data)} {bytes(data).hex()}\n"


def drive(build: Build, args: list[str], lines: list[str]) -> tuple[list[tuple[int, bytes]], dict]:
    """Feed ``lines`` to the harness; (frames it sent, its report)."""
    done = subprocess.run([str(build.harness), *args], input="".join(lines), capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stderr == "", done.stderr  # sanitizers report on stderr
    sent, report = [], None
    for line in done.stdout.splitlines():
        if line.startswith("TX "):
            _, can_id, hexdata = line.split()
            sent.append((int(can_id), bytes.fromhex(hexdata)))
        elif line.startswith(REPORT):
            report = json.loads(line[len(REPORT):])
    assert report is not None
    return sent, report


def shipped_version() -> int:
    """ParamVersion of the shipped theta (its stage number)."""
    return load_theta(shipped_theta_path())[1]["version"]


def theta_args(path: Path, name: str | None = None) -> list[str]:
    theta, doc = load_theta(path)
    return ["--policy", "rbf", "--policy-id", str(POLICY_IDS[name or doc["policy"]]),
            "--version", str(doc["version"]), "--theta", ",".join(repr(float(v)) for v in theta)]


@pytest.fixture(scope="module")
def build() -> Build:
    return ensure_built()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    """The raw frames of a 20 s bus run of the Python rlmcmc controller (virtual bus, MCAP)."""
    log = tmp_path_factory.mktemp("golden") / "rlmcmc.mcap"
    spec = BenchSpec(WIND, "rlmcmc", DURATION_S, seed=SEED)
    run_bench(spec, BusConfig("virtual", "vawt-c-golden", "arguments"), log=str(log))
    return [frame for _, frame in read_raw(str(log))]


def plant_lines(frames: list[dict]) -> list[str]:
    """The plant's frames as harness lines, 1 ms apart."""
    return [frame_line(i * 1e-3, f["id"], f["data"]) for i, f in enumerate(frames)
            if f["id"] in PLANT_IDS]


def measurements(frames: list[dict]) -> list[tuple[int, np.ndarray]]:
    """(tick, z) of every complete tick, decoded and checked by dbc.codec.Decoder."""
    dec = Decoder(accept={"PlantMeasA", "PlantMeasB", "PlantStatus"})
    a = b = None
    out = []
    for f in frames:
        if f["id"] not in PLANT_IDS:
            continue
        msg = can.Message(arbitration_id=f["id"], data=f["data"], is_extended_id=False)
        name, s = dec.decode(msg)
        if name == "PlantMeasA":
            a = s
        elif name == "PlantMeasB":
            b = s
        elif s["PlantMode"] != 4:
            out.append((s["Tick"], np.array([a["U_w"], a["Omega_r"], b["I_L"], b["V_L"]])))
    return out


# ---- golden vectors ------------------------------------------------------------------------------

def test_golden_rlmcmc_frames_match_the_recorded_python_node(build: Build, recorded) -> None:
    sent, report = drive(build, theta_args(shipped_theta_path(), "rlmcmc"), plant_lines(recorded))
    python = [(f["id"], f["data"]) for f in recorded if f["id"] in (COMMAND, STATUS)]
    assert [i for i, _ in sent] == [i for i, _ in python]
    commands = [(c, p) for c, p in zip(sent, python) if c[0] == COMMAND]
    assert len(commands) == DURATION_S * 100 == report["steps"]
    diff = max(abs(int.from_bytes(c[1][2:4], "little", signed=True)
                   - int.from_bytes(p[1][2:4], "little", signed=True)) for c, p in commands)
    assert diff <= 1  # at most one 1 mA quantum
    same = sum(c == p for c, p in zip(sent, python))
    assert same == len(python), f"{len(python) - same} of {len(python)} frames differ"
    assert report["frames_rejected"] == 0 and report["policy"] == "c:rlmcmc"
    assert report["policy_id"] == 7 and report["param_version"] == shipped_version()


@pytest.mark.parametrize("policy", ["kw2", "rbf-rich"])
def test_golden_i_l_ref_matches_controller_runtime(build: Build, recorded, policy: str,
                                                   tmp_path: Path) -> None:
    plant = PlantParams()
    if policy == "kw2":
        args, python = ["--policy", "kw2"], parse_controller("kw2").bind(plant)
    else:
        rng = np.random.default_rng(7)
        theta = np.concatenate((rng.uniform(5.0, 30.0, 6), rng.normal(0.0, 1.0, 36)))
        path = tmp_path / "rich.json"
        path.write_text(json.dumps({"policy": "rbf-rich", "theta": list(theta), "version": 9}))
        args, python = theta_args(path), rbf_policy(theta, plant, version=9)
    runtime = ControllerRuntime(python, plant)
    want = [round(runtime.step(z) / I_QUANT_A) for _, z in measurements(recorded)]
    sent, _ = drive(build, args, plant_lines(recorded))
    got = [int.from_bytes(d[2:4], "little", signed=True) for i, d in sent if i == COMMAND]
    assert len(got) == len(want)
    assert max(abs(g - w) for g, w in zip(got, want)) <= 1
    assert sum(g != w for g, w in zip(got, want)) <= len(want) // 1000


def test_golden_vectors_under_asan_and_ubsan(recorded) -> None:
    san = ensure_built(sanitize=True)
    symbols = subprocess.run(["nm", str(san.harness)], capture_output=True, text=True,
                             check=True).stdout
    assert "__asan_init" in symbols and "__ubsan_handle" in symbols
    sent, report = drive(san, theta_args(shipped_theta_path(), "rlmcmc"), plant_lines(recorded))
    plain, _ = drive(ensure_built(), theta_args(shipped_theta_path(), "rlmcmc"),
                     plant_lines(recorded))
    assert sent == plain and report["steps"] == DURATION_S * 100
    key = ParamKey(Path("k"), bytes(range(32)))
    lines = block_lines(key, 5, 1000)
    sent, report = drive(san, theta_args(shipped_theta_path(), "rlmcmc"), lines + faulty_lines())
    assert report["params_applied"] == 1


def test_child_arguments_run_the_shipped_theta(build: Build, recorded) -> None:
    """What controller/c/child.py execs the node with: the harness (same argument parser) runs
    the recorded stream as the golden test's rlmcmc."""
    args = node_arguments("c:rlmcmc", "vcan0", None)
    assert args[:2] == ["--channel", "vcan0"]
    sent, report = drive(build, args, plant_lines(recorded))
    assert report["policy"] == "c:rlmcmc" and report["param_version"] == shipped_version()
    assert sent == drive(build, theta_args(shipped_theta_path(), "rlmcmc"),
                         plant_lines(recorded))[0]


def test_child_refuses_bad_input_in_one_line() -> None:
    conf = {"spec": {"controller": "c:rbf:/no/such/theta.json", "key_file": None},
            "bus": {"interface": "socketcan", "channel": "vcan0"}}
    done = subprocess.run(C_NODE_COMMAND, input=json.dumps(conf) + "\n", capture_output=True,
                          text=True, cwd=ROOT, timeout=60)
    assert done.returncode == 1
    assert done.stdout.startswith("ERROR theta file /no/such/theta.json: No such file")
    assert len(done.stdout.splitlines()) == 1


# ---- E2E, ranges, stale measurements --------------------------------------------------------------

def tick_frames(enc: Encoder, tick: int, timing: int = 1) -> list:
    return [enc.encode("PlantMeasA", {"U_w": 8.0, "Omega_r": 20.0, "MeasA_Tick16": tick}),
            enc.encode("PlantMeasB", {"I_L": 3.0, "V_L": 20.0, "MeasB_Tick16": tick}),
            enc.encode("PlantStatus", {"PlantMode": 1, "Faults": 0, "Tick": tick,
                                       "TimingMode": timing})]


def faulty_lines() -> list[str]:
    """Good ticks with every kind of bad frame between them, as harness lines."""
    enc = Encoder()
    frames = []
    for tick in range(12):
        frames += tick_frames(enc, tick)
    good = list(frames)
    bad_crc = bytearray(good[3].data)
    bad_crc[0] ^= 0xFF
    short = bytes(good[4].data[:7])
    out_of_range = enc.encode("PlantMeasA", {"U_w": 120.0, "Omega_r": 20.0, "MeasA_Tick16": 1},
                              strict=False)
    lines = []
    for i, msg in enumerate(good):
        lines.append(frame_line(i * 1e-3, msg.arbitration_id, msg.data))
        if i == 5:
            lines += [frame_line(0.0051, 0x120, bad_crc), frame_line(0.0052, 0x121, short),
                      frame_line(0.0053, 0x120, out_of_range.data),
                      frame_line(0.0054, 0x130, good[5].data),  # repeated counter
                      frame_line(0.0055, 0x7E5, bytes(8)),
                      frame_line(0.0056, 0x120, good[6].data, flags=1),  # extended
                      frame_line(0.0057, 0x110, bytes(8))]  # a message it does not consume
    return lines


def test_e2e_and_range_rejects_match_the_python_decoder(build: Build) -> None:
    lines = faulty_lines()
    sent, report = drive(build, ["--policy", "kw2"], lines)
    dec = Decoder(accept=ControllerNode.consumes)
    for line in lines:
        _, _, can_id, flags, _, hexdata = line.split()
        dec.decode(can.Message(arbitration_id=int(can_id), data=bytes.fromhex(hexdata),
                               is_extended_id=flags == "1", dlc=len(hexdata) // 2))
    python = {k: v for k, v in dec.rejects.items() if v}
    c = {k: v for k, v in report["frames_rejected_by_reason"].items() if v}
    assert c == python == {"bad_crc": 1, "bad_dlc": 1, "out_of_range": 1, "bad_counter": 1,
                           "unknown_id": 2}
    assert report["steps"] == 12 and sum(i == COMMAND for i, _ in sent) == 12


def test_stale_measurements_hold_the_last_output(build: Build) -> None:
    enc = Encoder()
    lines = [frame_line(0.001 * i, m.arbitration_id, m.data)
             for i, m in enumerate(tick_frames(enc, 0, timing=0))]
    lines += ["C 0.020\n", "C 0.070\n", "C 0.080\n"]
    lines += [frame_line(0.09 + 0.001 * i, m.arbitration_id, m.data)
              for i, m in enumerate(tick_frames(enc, 1, timing=0))]
    sent, report = drive(build, ["--policy", "kw2"], lines)
    assert report["stale_events"] == 1 and report["held_commands"] == 2
    commands = [d for i, d in sent if i == COMMAND]
    assert commands[1][2:] == commands[2][2:] == commands[0][2:]  # same I_L_ref and TickEcho
    health = [d[2] for i, d in sent if i == STATUS]
    assert health[1] & 3 == 3 and health[2] & 3 == 3  # stale and holding


# ---- parameter blocks ----------------------------------------------------------------------------

def block_lines(key: ParamKey | None, version: int, freshness: int, t0: float = 0.0,
                tag: int | None = None, crc: int | None = None) -> list[str]:
    """A block of a paper-policy theta (theta_S3 x 1.01: 12 values, BlockPolicy rbf-paper)."""
    theta = load_theta(DATA_DIR / "theta_S3.json")[0] * 1.01
    frames = param_block_frames(Encoder(), version, theta, key=key,
                                freshness=freshness if key else None, tag=tag, crc=crc)
    return [frame_line(t0 + 1e-3 * i, m.arbitration_id, m.data) for i, m in enumerate(frames)]


def ticks(first: int, n: int, enc: Encoder, t0: float) -> list[str]:
    return [frame_line(t0 + 1e-4 * i, m.arbitration_id, m.data)
            for i, m in enumerate(f for k in range(first, first + n) for f in tick_frames(enc, k))]


def test_authenticated_pushes(build: Build, tmp_path: Path) -> None:
    key_file = tmp_path / "param.key"
    key_file.write_bytes(bytes(range(7, 39)))
    key_file.chmod(0o600)
    key = ParamKey(key_file, key_file.read_bytes())
    enc = Encoder()
    good = block_lines(key, 4, 2000, t0=0.1)
    lines = (ticks(0, 2, enc, 0.0) + good + ticks(2, 2, enc, 0.2)
             + block_lines(key, 5, 1999, t0=0.3)                        # stale freshness
             + [line.replace("R 0.1", "R 0.4", 1) for line in good]   # replayed
             + block_lines(key, 6, 3000, t0=0.5, tag=block_tag(b"x" * 32, 6, 4, 12, 0, 3000, b""))
             + block_lines(key, 7, 3001, t0=0.6, crc=1)
             + block_lines(None, 8, 0, t0=0.7)                         # no tag at all
             + ticks(4, 11, enc, 0.8))
    # the node runs theta_S3 (version 3), so the blocks of versions 4.. are newer
    sent, report = drive(build, [*theta_args(DATA_DIR / "theta_S3.json"),
                                 "--key-file", str(key_file), "--highest", "1000"], lines)
    assert report["params_applied"] == 1 and report["param_applied_ticks"] == [2]
    assert report["param_version"] == 4 and report["policy_id"] == 4
    assert {k: v for k, v in report["param_rejects"].items() if v} == {
        "stale": 2, "bad_tag": 2, "bad_crc": 1}
    assert report["param_auth"] == "hmac-sha256-64" and report["param_freshness"] == 2000
    assert json.loads((tmp_path / "param.key.accepted").read_text()) == {
        "highest_accepted_freshness": 2000}
    status = [d for i, d in sent if i == STATUS]
    assert status[-1][6] == 4 and status[-1][2] & 4  # ParamVersion 4, last block rejected


def test_unauthenticated_push_without_a_key(build: Build) -> None:
    enc = Encoder()
    lines = ticks(0, 1, enc, 0.0) + block_lines(None, 9, 0, t0=0.1) + ticks(1, 1, enc, 0.2)
    _, report = drive(build, ["--policy", "kw2"], lines)
    assert report["params_applied"] == 1 and report["param_version"] == 9
    assert report["param_auth"] == "none" and report["policy"] == "c:rbf-paper"


# ---- the build -------------------------------------------------------------------------------------

def test_no_heap_and_warning_free_build(build: Build) -> None:
    heap = {"malloc", "calloc", "realloc", "free", "aligned_alloc", "posix_memalign"}
    for obj in build.objects:
        undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True,
                                   check=True).stdout.split()
        assert heap.isdisjoint(undefined), (obj.name, heap & set(undefined))
    assert build.node.exists() and build.harness.exists()  # built with -Wall -Wextra -Werror


def without_date(text: str) -> list[str]:
    """The generated file's lines but the one that says when cantools generated it."""
    return [line for line in text.splitlines() if "generated by cantools version" not in line]


def test_stack_depth_is_bounded(build: Build) -> None:
    """gcc's frames along the deepest call path (docs/c-controller.md): under 2 KiB, and nothing
    reached outside the core but libm, memcpy and the host's callbacks."""
    for name, entry, leave_out in ENTRY_POINTS:
        stack = worst_stack(build, entry, leave_out)
        assert 0 < stack["bytes"] <= 2048, (name, stack)
        assert set(stack["external"]) <= {"exp", "nearbyint", "__builtin_memcpy",
                                          "__indirect_call"}, (name, stack)


def test_generated_codec_is_cantools_output_and_not_committed(build: Build,
                                                              tmp_path: Path) -> None:
    subprocess.run(codec_command(tmp_path), check=True, capture_output=True)
    for generated in build.codec:
        assert without_date((tmp_path / generated.name).read_text()) == without_date(
            generated.read_text())
    tracked = subprocess.run(["git", "ls-files", "controller/c"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout.split()
    assert not {"controller/c/vawt.h", "controller/c/vawt.c", "controller/c/vawt_calib.h"} & set(
        tracked)


def test_calibration_tables_are_the_generated_codecs_choices(build: Build) -> None:
    """The calibration header's Health bits and policy ids (written from dbc.database) equal the
    choice #defines cantools generates from the DBC's VAL_ tables: the C node's copies, tied."""
    define = re.compile(r"#define (VAWT_\w+) \((\d+)u?\)")
    calib = dict(define.findall((build.folder / "gen" / "vawt_calib.h").read_text()))
    codec = dict(define.findall(build.codec[0].read_text()))
    pairs = {f"VAWT_CAL_H_{n.upper()}": f"VAWT_CTRL_STATUS_HEALTH_{n.upper()}_CHOICE"
             for n in HEALTH_BITS}
    pairs |= {f"VAWT_CAL_POLICY_{c}": f"VAWT_CTRL_STATUS_POLICY_ID_{c}_CHOICE"
              for c in (n.upper().replace("-", "_") for n in POLICY_IDS)
              if f"VAWT_CAL_POLICY_{c}" in calib}
    assert {k for k in calib if k.startswith(("VAWT_CAL_H_", "VAWT_CAL_POLICY_"))} == set(pairs)
    for cal, generated in pairs.items():
        assert calib[cal] == codec[generated], (cal, generated)


def test_the_c_node_speaks_the_pipe_protocol_of_dbc(build: Build) -> None:
    """The C sources name no word of the pipe protocol themselves: they use the calibration
    header's VAWT_CAL_PIPE_*, written from dbc.protocol."""
    calib = dict(re.findall(r'#define VAWT_CAL_PIPE_(\w+) "([^"]*)"',
                            (build.folder / "gen" / "vawt_calib.h").read_text()))
    assert calib == {"READY": READY, "STOP": STOP, "ERROR": ERROR, "REPORT": REPORT}
    for source in sorted((ROOT / "controller" / "c").glob("*.[ch]")):
        code = re.sub(r"/\*.*?\*/", "", source.read_text(), flags=re.S)  # comments aside
        for word in calib.values():
            assert f'"{word.strip()}' not in code, (source.name, word)
    main = (ROOT / "controller" / "c" / "main_socketcan.c").read_text()
    assert all(f"VAWT_CAL_PIPE_{word}" in main for word in calib)


def test_c_spec_on_the_virtual_bus_is_one_line_exit_2(capsys) -> None:
    assert bench_main(["run", "--interface", "virtual", "--wind", "step:10", "--controller",
                       "c:kw2", "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs a kernel CAN bus" in err[0]
