"""MCAP recorder and reader (bench/recorder/recorder.py, dbc/mcap_reader.py) against docs/bus.md, Logs.

Frames travel over python-can's `virtual` bus (one sender Bus, one recorder Bus with a Notifier);
the files are checked with mcap's own reader, decoded channels against cantools run independently.
"""

from __future__ import annotations

import base64
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from bench.recorder.recorder import McapRecorder, RecorderListener
from bench.recorder.recorder_process import record_bus
from dbc import mcap_reader
from dbc.mcap_format import (
    TOPIC_RAW,
    message_schema,
    raw_frame_schema,
    rotated_files,
    rotated_path,
    topic_for,
)

ROOT = Path(__file__).resolve().parents[1]
MAGIC = b"\x89MCAP0\r\n"

# A small stand-in for dbc/vawt.dbc: scaled signals, a signed one with an offset, choices, an
# extended ID and an IEEE float. The recorder must be generic over any cantools database.
TEST_DBC = """\
VERSION ""

NS_ :

BS_:

BU_: PLANT CTRL

BO_ 256 PlantMeas: 8 PLANT
 SG_ U_w : 0|16@1+ (0.01,0) [0|60] "m/s" CTRL
 SG_ omega_r : 16|16@1+ (0.01,0) [0|100] "rad/s" CTRL
 SG_ I_L : 32|16@1- (0.001,0) [-20|20] "A" CTRL
 SG_ V_L : 48|16@1+ (0.01,0) [0|200] "V" CTRL

BO_ 257 PlantStatus: 4 PLANT
 SG_ mode : 0|8@1+ (1,0) [0|3] "" CTRL
 SG_ faults : 8|8@1+ (1,0) [0|255] "" CTRL
 SG_ tick : 16|16@1+ (1,0) [0|65535] "" CTRL

BO_ 2566914304 CtrlCmd: 8 CTRL
 SG_ I_L_ref : 0|32@1- (0.001,-1) [-20|20] "A" PLANT
 SG_ gain : 32|32@1- (1,0) [0|10] "" PLANT

CM_ BO_ 256 "Plant measurements";
CM_ SG_ 256 U_w "Wind speed at hub";
CM_ SG_ 257 mode "Plant operating mode";
VAL_ 257 mode 0 "STOP" 1 "RUN" 2 "SAFE" ;
SIG_VALTYPE_ 2566914304 gain : 1;
"""

METADATA = {
    "scenario": "gusty-start",
    "wind": {"spec": "kaimal:mean=8,ti=0.25", "seed": 11},
    "controller": "table-v2",
    "theta_version": 7,
    "project_version": "0.1.0",
}


@pytest.fixture(scope="module")
def dbc_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("dbc") / "test.dbc"
    path.write_text(TEST_DBC)
    return path


@pytest.fixture(scope="module")
def db(dbc_path) -> cantools.database.Database:
    return cantools.database.load_file(str(dbc_path))


# --------------------------------------------------------------------------------------------------
# helpers

def valid_frames(db, n: int, seed: int) -> list[can.Message]:
    """n frames cycling through the DBC's messages, values drawn within min/max, encoded strictly."""
    rng = random.Random(seed)
    out = []
    messages = db.messages
    for i in range(n):
        m = messages[i % len(messages)]
        values = {}
        for s in m.signals:
            if s.choices:
                values[s.name] = rng.choice(list(s.choices.values()))
            elif s.is_float:
                values[s.name] = rng.uniform(s.minimum, s.maximum)
            else:
                raw = rng.randint(round((s.minimum - s.offset) / s.scale), round((s.maximum - s.offset) / s.scale))
                values[s.name] = raw * s.scale + s.offset
        data = m.encode(values, strict=True)
        out.append(can.Message(arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame, data=data))
    return out


def bad_frames(db) -> tuple[list[can.Message], dict[str, int]]:
    """Frames the decoded channels must not carry, and how the recorder must count them."""
    meas = db.get_message_by_name("PlantMeas")
    status = db.get_message_by_name("PlantStatus")
    cmd = db.get_message_by_name("CtrlCmd")
    ok = meas.encode({"U_w": 7.5, "omega_r": 3.0, "I_L": 1.0, "V_L": 48.0})
    frames = [
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\x01\x02"),  # unknown
        can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b""),  # unknown
        can.Message(arbitration_id=meas.frame_id, is_extended_id=True, data=ok),  # std id sent as ext
        can.Message(arbitration_id=meas.frame_id, is_extended_id=False, data=ok[:6]),  # short
        can.Message(arbitration_id=status.frame_id, is_extended_id=False, data=b"\x01\x00\x05\x00\x00"),  # long
        can.Message(arbitration_id=meas.frame_id, is_extended_id=False,
                    data=b"\xff\xff" + ok[2:]),  # U_w = 655.35 > 60
        can.Message(arbitration_id=cmd.frame_id, is_extended_id=True,
                    data=b"\x00\x00\x00\x00" + b"\x00\x00\xc0\x7f"),  # gain = NaN: not within [0, 10]
        can.Message(arbitration_id=status.frame_id, is_extended_id=False, is_remote_frame=True, dlc=4),
        can.Message(arbitration_id=0, is_error_frame=True, data=b"\x00" * 8),
    ]
    expected = {"unknown_id": 3, "bad_dlc": 2, "out_of_range": 1, "remote_frames": 1, "error_frames": 1}
    return frames, expected


def record_virtual(path: Path, db, frames: list[can.Message], **recorder_kwargs):
    """Send frames on a fresh virtual channel; record them with a second Bus and a Notifier.
    Returns (recorder, frames as the recorder's bus received them)."""
    channel = f"rec-{uuid.uuid4().hex}"
    sender = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    recorder = McapRecorder(path, db, METADATA, **recorder_kwargs)
    seen = can.BufferedReader()
    notifier = can.Notifier(rx, [RecorderListener(recorder), seen], timeout=0.05)
    try:
        for frame in frames:
            sender.send(frame)
        deadline = time.monotonic() + 20
        while recorder.stats.frames < len(frames) and time.monotonic() < deadline:
            time.sleep(0.005)
    finally:
        notifier.stop()  # RecorderListener.stop closes the recorder
        sender.shutdown()
        rx.shutdown()
    assert recorder.closed
    received = []
    while (m := seen.get_message(timeout=0)) is not None:
        received.append(m)
    assert len(received) == len(frames)
    return recorder, received


def mcap_messages(path: Path, topics=None):
    """(topic, log_time, publish_time, decoded JSON) with mcap's own reader, in log-time order."""
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.publish_time, json.loads(m.data))
                for _, ch, m in make_reader(f, validate_crcs=True).iter_messages(topics=topics)]


def expected_decoded(db, frame: can.Message):
    """cantools, independently of the recorder: (name, values) or None. A decoded record exists for
    a data frame of a DBC id with the DBC's exact length, values within min/max."""
    if frame.is_error_frame or frame.is_remote_frame:
        return None
    try:
        m = db.get_message_by_frame_id(frame.arbitration_id)
    except KeyError:
        return None
    if m.is_extended_frame != frame.is_extended_id or len(frame.data) != m.length:
        return None
    values = m.decode(bytes(frame.data), decode_choices=True, scaling=True)
    raw = m.decode(bytes(frame.data), decode_choices=False, scaling=False)
    for s in m.signals:
        if s.is_float:  # an IEEE value: compared as it is
            v = raw[s.name]
            if v != v or (s.minimum is not None and v < s.minimum) or (s.maximum is not None and v > s.maximum):
                return None
        else:  # an integer raw value: against the raw bounds the DBC's min/max give
            r = raw[s.name]
            lo, hi = sorted(((s.minimum - s.offset) / s.scale, (s.maximum - s.offset) / s.scale))
            if r < math.ceil(lo - 1e-6) or r > math.floor(hi + 1e-6):
                return None
    return m.name, {k: (str(v) if type(v).__name__ == "NamedSignalValue" else v) for k, v in values.items()}


def same_values(got: dict, want: dict) -> bool:
    """Equal keys; equal values, a scaled float within rounding of the bound the recorder clamps to."""
    return got.keys() == want.keys() and all(
        got[k] == want[k] or (isinstance(want[k], float) and abs(got[k] - want[k]) <= 1e-9 * max(1, abs(want[k])))
        for k in got)


def _is_type(value, t: str) -> bool:
    return {
        "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
        "string": lambda v: isinstance(v, str),
        "boolean": lambda v: isinstance(v, bool),
        "null": lambda v: v is None,
        "object": lambda v: isinstance(v, dict),
        "array": lambda v: isinstance(v, list),
    }[t](value)


def validate(value, schema: dict, where: str = "$") -> None:
    """The JSON-schema keywords the recorder emits, checked by hand (no new dependency)."""
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        assert any(_is_type(value, t) for t in types), f"{where}: {value!r} is not {types}"
    if "enum" in schema:
        assert value in schema["enum"], f"{where}: {value!r} not in {schema['enum']}"
    if _is_type(value, "number"):
        if "minimum" in schema:
            assert value >= schema["minimum"], f"{where}: {value} < {schema['minimum']}"
        if "maximum" in schema:
            assert value <= schema["maximum"], f"{where}: {value} > {schema['maximum']}"
    if schema.get("contentEncoding") == "base64":
        base64.b64decode(value, validate=True)
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for key in schema.get("required", []):
            assert key in value, f"{where}: missing {key}"
        if schema.get("additionalProperties") is False:
            assert set(value) <= set(props), f"{where}: extra keys {set(value) - set(props)}"
        for key, item in value.items():
            if key in props:
                validate(item, props[key], f"{where}.{key}")


# --------------------------------------------------------------------------------------------------
# (a) raw channel, (b) decoded channels, (c) schemas, (d) metadata, (e) chunked + zstd + indexed

@pytest.fixture(scope="module")
def recorded(tmp_path_factory, db):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    bad, _ = bad_frames(db)
    frames = valid_frames(db, 3000, seed=5)
    frames[1000:1000] = bad
    recorder, received = record_virtual(path, db, frames, chunk_size=16 * 1024)
    return path, recorder, frames, received


def test_raw_channel_holds_every_frame_byte_for_byte(recorded):
    path, recorder, frames, received = recorded
    raw = mcap_messages(path, [TOPIC_RAW])
    assert len(raw) == len(frames) == recorder.stats.frames
    for (_, log_time, publish_time, rec), sent, got in zip(raw, frames, received):
        assert base64.b64decode(rec["data"]) == bytes(sent.data)
        assert (rec["id"], rec["is_extended"], rec["dlc"]) == (sent.arbitration_id, sent.is_extended_id, sent.dlc)
        assert (rec["is_remote"], rec["is_error_frame"]) == (sent.is_remote_frame, sent.is_error_frame)
        assert log_time == publish_time == round(got.timestamp * 1e9)
        assert rec["timestamp"]["sec"] * 10**9 + rec["timestamp"]["nsec"] == log_time
        assert rec["channel"] == str(got.channel)


def test_decoded_channels_match_cantools_on_the_raw_frames(recorded, db):
    path, recorder, frames, _ = recorded
    raw = mcap_messages(path, [TOPIC_RAW])
    want: dict[str, list] = {m.name: [] for m in db.messages}
    for _, log_time, _, rec in raw:
        frame = can.Message(arbitration_id=rec["id"], is_extended_id=rec["is_extended"],
                            is_remote_frame=rec["is_remote"], is_error_frame=rec["is_error_frame"],
                            dlc=rec["dlc"], data=base64.b64decode(rec["data"]))
        if (got := expected_decoded(db, frame)) is not None:
            want[got[0]].append((log_time, got[1]))
    assert sum(map(len, want.values())) == recorder.stats.decoded == 3000
    for m in db.messages:
        have = [(t, rec) for _, t, _, rec in mcap_messages(path, [topic_for(m.name)])]
        assert len(have) == len(want[m.name]) == 1000
        for (t1, v1), (t2, v2) in zip(have, want[m.name]):
            assert t1 == t2
            assert v1.keys() == v2.keys()
            assert same_values(v1, v2), (t1, v1, v2)


def test_json_schemas_validate_every_message(recorded, db):
    path, _, _, _ = recorded
    with open(path, "rb") as f:
        reader = make_reader(f)
        schemas = {ch.topic: json.loads(reader.get_summary().schemas[ch.schema_id].data)
                   for ch in reader.get_summary().channels.values()}
        encodings = {(s.encoding, s.name) for s in reader.get_summary().schemas.values()}
        assert {ch.message_encoding for ch in reader.get_summary().channels.values()} == {"json"}
    assert encodings == {("jsonschema", "bench.CanFrame")} | {("jsonschema", m.name) for m in db.messages}
    assert set(schemas) == {TOPIC_RAW} | {topic_for(m.name) for m in db.messages}
    u_w = schemas["/can/PlantMeas"]["properties"]["U_w"]
    assert u_w == {"type": "number", "description": "Wind speed at hub [m/s]", "unit": "m/s",
                   "minimum": 0, "maximum": 60}
    assert schemas["/can/PlantStatus"]["properties"]["tick"]["type"] == "integer"
    assert schemas["/can/PlantStatus"]["properties"]["mode"]["type"] == ["string", "integer"]
    counts = {}
    for topic, _, _, rec in mcap_messages(path):
        validate(rec, schemas[topic], topic)
        counts[topic] = counts.get(topic, 0) + 1
    assert counts[TOPIC_RAW] == 3000 + len(bad_frames(db)[0])
    # the validator itself catches what it must
    for wrong in ({"U_w": "7", "omega_r": 1, "I_L": 0, "V_L": 0}, {"U_w": 61.0, "omega_r": 1, "I_L": 0, "V_L": 0},
                  {"omega_r": 1, "I_L": 0, "V_L": 0}, {"U_w": 1, "omega_r": 1, "I_L": 0, "V_L": 0, "x": 1}):
        with pytest.raises(AssertionError):
            validate(wrong, schemas["/can/PlantMeas"])


def test_metadata_records_are_present(recorded, db):
    path, _, _, _ = recorded
    with open(path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["bench"] == {"scenario": "gusty-start", "wind": '{"seed": 11, "spec": "kaimal:mean=8,ti=0.25"}',
                             "controller": "table-v2", "theta_version": "7", "project_version": "0.1.0"}
    rec = meta["recorder"]
    assert (rec["chunk_size"], rec["compression"], rec["part"]) == (str(16 * 1024), "zstd", "0")
    assert rec["version.mcap"] and rec["version.cantools"] and len(rec["dbc_sha256"]) == 64
    assert meta["recorder.stats"]["frames"] == str(3000 + len(bad_frames(db)[0]))
    assert mcap_reader.read_metadata(path) == meta
    dbc = mcap_reader.read_dbc(path)  # the attached DBC decodes the log without the source tree
    assert [m.name for m in dbc.messages] == [m.name for m in db.messages]


def test_file_is_chunked_zstd_and_indexed(recorded, db):
    path, recorder, frames, _ = recorded
    assert path.read_bytes()[-8:] == MAGIC
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    n_messages = len(frames) + 3000
    assert summary.statistics.message_count == n_messages
    assert summary.statistics.channel_count == 1 + len(db.messages)
    assert summary.statistics.metadata_count == 3 and summary.statistics.attachment_count == 1
    assert len(summary.chunk_indexes) == recorder.stats.chunks > 5
    for ci in summary.chunk_indexes:
        assert ci.compression == "zstd"
        assert ci.compressed_size < ci.uncompressed_size / 2
        assert ci.message_index_offsets  # message indexes written
    assert len(summary.metadata_indexes) == 3
    assert os.path.getsize(path) == recorder.stats.bytes_on_disk


# --------------------------------------------------------------------------------------------------
# the reader: windows of one message

def test_read_decoded_windows_match_mcap_reader(recorded, db):
    path, _, _, _ = recorded
    everything = mcap_reader.read_decoded(path, "PlantStatus")
    assert len(everything) == 1000
    times = [t for t, _ in everything]
    assert times == sorted(times)
    start, end = times[200], times[700]
    window = mcap_reader.read_decoded([path], "PlantStatus", start_ns=start, end_ns=end)
    assert window == everything[200:700]  # half-open [start, end)
    assert window[0][1]["mode"] in ("STOP", "RUN", "SAFE")
    raw = mcap_reader.read_raw(path, start_ns=start, end_ns=end, ids=[db.get_message_by_name("PlantStatus").frame_id])
    wellformed = [r for _, r in raw if not r["is_remote"] and len(r["data"]) == 4]
    assert len(wellformed) < len(raw)  # the window holds some of the bad frames too
    assert [db.decode_message(r["id"], r["data"])["tick"] for r in wellformed] == [v["tick"] for _, v in window]
    msg = mcap_reader.to_can_message(raw[0][1])
    assert msg.arbitration_id == 257 and round(msg.timestamp * 1e9) == pytest.approx(raw[0][0], abs=1000)


# --------------------------------------------------------------------------------------------------
# (f) rotation

def test_rotation_by_size_gives_complete_files_whose_union_is_what_was_sent(tmp_path, db):
    path = tmp_path / "run.mcap"
    frames = valid_frames(db, 4000, seed=9)
    recorder, _ = record_virtual(path, db, frames, chunk_size=4096, rotate_bytes=12_000)
    files = recorder.files
    assert len(files) >= 4
    assert files == rotated_files(path) == [rotated_path(path, i) for i in range(len(files))]
    assert files[1].name == "run-001.mcap"
    union, last_end = [], -1
    for i, f in enumerate(files):
        status = mcap_reader.file_status(f)
        assert status.complete and status.error is None
        with open(f, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            topics = {ch.topic for ch in summary.channels.values()}
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert topics == {TOPIC_RAW} | {topic_for(m.name) for m in db.messages}
        assert meta["bench"]["scenario"] == "gusty-start" and meta["recorder"]["part"] == str(i)
        raw = mcap_messages(f, [TOPIC_RAW])
        assert raw[0][1] >= last_end
        last_end = raw[-1][1]
        union += [base64.b64decode(r["data"]) for *_, r in raw]
        if i < len(files) - 1:
            assert os.path.getsize(f) < 12_000 + 4096 + 8192  # overshoot: at most about one chunk
    assert union == [bytes(fr.data) for fr in frames]
    assert [d for _, d in mcap_reader.read_decoded(files, "PlantMeas")] == \
        [d for f in files for _, d in mcap_reader.read_decoded(f, "PlantMeas")]
    assert len(mcap_reader.read_raw(files)) == 4000


def test_rotation_by_seconds_cuts_at_log_time(tmp_path, db):
    path = tmp_path / "t.mcap"
    data = db.get_message_by_name("PlantStatus").encode({"mode": "RUN", "faults": 0, "tick": 1})
    with McapRecorder(path, db, {"scenario": "rotate"}, rotate_seconds=2.0) as rec:
        for i in range(1000):  # 0 .. 9.99 s of log time
            rec.write(can.Message(timestamp=100.0 + i * 0.01, arbitration_id=257, is_extended_id=False, data=data))
    assert len(rec.files) == 5
    for k, f in enumerate(rec.files):
        times = [t for t, _ in mcap_reader.read_raw(f)]
        assert len(times) == 200
        assert 100e9 + 2e9 * k - 1e3 <= times[0] and times[-1] < 100e9 + 2e9 * (k + 1)


def test_flush_seconds_bounds_the_time_a_chunk_spans(tmp_path, db):
    path = tmp_path / "f.mcap"
    data = db.get_message_by_name("PlantStatus").encode({"mode": "RUN", "faults": 0, "tick": 1})
    with McapRecorder(path, db, {}, flush_seconds=0.5) as rec:  # 1 MiB chunks would hold it all
        for i in range(1000):
            rec.write(can.Message(timestamp=10.0 + i * 0.01, arbitration_id=257, is_extended_id=False, data=data))
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) == rec.stats.chunks == 20
    assert all(c.message_end_time - c.message_start_time < 0.5e9 for c in chunks)


# --------------------------------------------------------------------------------------------------
# (g) a recorder killed with SIGKILL

KILL_SCRIPT = """
import sys, time
sys.path.insert(0, {root!r})
import can, cantools
from bench.recorder.recorder import McapRecorder, RecorderListener
db = cantools.database.load_file({dbc!r})
status = db.get_message_by_name("PlantStatus")
tx = can.Bus(interface="virtual", channel="kill")
rx = can.Bus(interface="virtual", channel="kill")
rec = McapRecorder({out!r}, db, {{"scenario": "sigkill"}}, chunk_size=2048)
notifier = can.Notifier(rx, [RecorderListener(rec)], timeout=0.05)
i, shown = 0, -1
while True:
    tx.send(can.Message(arbitration_id=status.frame_id, is_extended_id=False,
                        data=status.encode({{"mode": 1, "faults": 0, "tick": i % 65536}})))
    tx.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=i.to_bytes(8, "little")))
    i += 1
    if i % 25 == 0:
        time.sleep(0.002)
        if rec.stats.frames_on_disk != shown:
            shown = rec.stats.frames_on_disk
            print(shown, rec.stats.frames, flush=True)
"""


def test_sigkilled_recorder_leaves_a_file_readable_to_its_last_chunk(tmp_path, dbc_path):
    out = tmp_path / "killed.mcap"
    script = tmp_path / "kill_me.py"
    script.write_text(KILL_SCRIPT.format(root=str(ROOT), dbc=str(dbc_path), out=str(out)))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL)
    durable = 0
    try:
        deadline = time.monotonic() + 20
        for line in proc.stdout:
            durable = int(line.split()[0])
            if durable >= 3000 or time.monotonic() > deadline:
                break
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    assert durable >= 3000
    data = out.read_bytes()
    assert data[:8] == MAGIC and data[-8:] != MAGIC  # cut short: no footer

    statuses = []
    raw = mcap_reader.read_raw(out, statuses=statuses)  # no exception
    assert not statuses[0].complete
    assert len(raw) >= durable  # every frame of every finished chunk
    db = cantools.database.load_file(str(dbc_path))
    for k, (_, frame) in enumerate(raw):  # exactly the frames sent, in order, no gap
        i = k // 2
        if k % 2:
            assert (frame["id"], frame["data"]) == (0x123, i.to_bytes(8, "little"))
        else:
            assert (frame["id"], db.decode_message(257, frame["data"])["tick"]) == (257, i % 65536)
    decoded = mcap_reader.read_decoded(out, "PlantStatus")
    assert [v["tick"] for _, v in decoded] == list(range(len(decoded)))
    assert len(decoded) >= durable // 2
    meta = mcap_reader.read_metadata(out)
    assert meta["bench"] == {"scenario": "sigkill"} and "recorder.stats" not in meta
    # mcap's linear reader agrees on the complete chunks, then stops at the cut
    with open(out, "rb") as f:
        n, err = 0, None
        try:
            for rec in StreamReader(f, record_size_limit=len(data)).records:
                n += type(rec).__name__ == "Message"
        except Exception as exc:  # noqa: BLE001 - the cut ends the stream somewhere
            err = exc
    assert err is not None and n == len(raw) + len(decoded)


# --------------------------------------------------------------------------------------------------
# (h) unknown IDs, undecodable frames

def test_unknown_and_undecodable_frames_are_counted_and_raw_only(tmp_path, db):
    frames, expected = bad_frames(db)
    recorder, _ = record_virtual(tmp_path / "bad.mcap", db, frames)
    s = recorder.stats
    assert s.frames == len(frames) and s.decoded == 0 and s.write_errors == 0
    assert s.unknown_id == expected["unknown_id"]
    assert s.decode_errors == expected["bad_dlc"] + expected["out_of_range"] + 1  # + the NaN gain
    assert s.reasons["bad_dlc"] == expected["bad_dlc"] and s.reasons["out_of_range"] == expected["out_of_range"] + 1
    assert (s.remote_frames, s.error_frames) == (expected["remote_frames"], expected["error_frames"])
    assert len(mcap_messages(tmp_path / "bad.mcap", [TOPIC_RAW])) == len(frames)
    assert mcap_messages(tmp_path / "bad.mcap", [topic_for(m.name) for m in db.messages]) == []


frame_strategy = st.builds(
    lambda ident, ext, data, remote: can.Message(
        arbitration_id=ident, is_extended_id=ext or ident > 0x7FF, data=None if remote else data,
        is_remote_frame=remote, dlc=len(data), timestamp=1.0),
    st.sampled_from([256, 257, 0x19000100, 0x7FF, 0, 0x1FFFFFFF]) | st.integers(0, 0x1FFFFFFF),
    st.booleans(), st.binary(min_size=0, max_size=8), st.booleans(),
)


@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames=st.lists(frame_strategy, min_size=1, max_size=40))
def test_any_frame_is_recorded_counted_and_never_crashes(db, frames):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzz.mcap"
        with McapRecorder(path, db, {"scenario": "fuzz"}, chunk_size=512) as rec:
            for f in frames:
                rec.write(f)
        s = rec.stats
        assert s.frames == len(frames)
        assert s.decoded + s.unknown_id + s.decode_errors + s.remote_frames + s.error_frames == len(frames)
        schemas = {topic_for(m.name): message_schema(m) for m in db.messages}
        schemas[TOPIC_RAW] = raw_frame_schema()
        got = mcap_messages(path)
        assert sum(t == TOPIC_RAW for t, *_ in got) == len(frames)
        for topic, _, _, rec_ in got:
            validate(rec_, schemas[topic], topic)
        want = [e for f in frames if (e := expected_decoded(db, f)) is not None]
        have = [(t, v) for t, _, _, v in got if t != TOPIC_RAW]
        assert [t for t, _ in have] == [topic_for(n) for n, _ in want]
        assert all(same_values(v, w) for (_, v), (_, w) in zip(have, want))


# --------------------------------------------------------------------------------------------------
# lifetime: finish() on every exit; record_bus as a thread

def test_context_manager_finishes_the_file_on_an_exception(tmp_path, db):
    path = tmp_path / "crash.mcap"
    with pytest.raises(RuntimeError):
        with McapRecorder(path, db, {"scenario": "crash"}) as rec:
            for f in valid_frames(db, 10, seed=1):
                f.timestamp = 5.0
                rec.write(f)
            raise RuntimeError("node died")
    assert path.read_bytes()[-8:] == MAGIC
    assert mcap_reader.file_status(path).complete
    assert len(mcap_reader.read_raw(path)) == 10
    with pytest.raises(ValueError):
        rec.write(valid_frames(db, 1, seed=1)[0])
    rec.close()  # idempotent


def test_record_bus_runs_in_its_own_thread_until_stopped(tmp_path, dbc_path, db):
    channel = f"rb-{uuid.uuid4().hex}"
    stop, ready, result = threading.Event(), threading.Event(), {}
    path = tmp_path / "bus.mcap"
    thread = threading.Thread(target=lambda: result.update(stats=record_bus(
        {"interface": "virtual", "channel": channel}, path, str(dbc_path), METADATA, stop,
        ready_event=ready, chunk_size=8192)))
    thread.start()
    assert ready.wait(5)
    frames = valid_frames(db, 600, seed=3)
    with can.Bus(interface="virtual", channel=channel) as sender:
        for f in frames:
            sender.send(f)
        time.sleep(0.3)
    stop.set()
    thread.join(10)
    assert not thread.is_alive()
    stats = result["stats"]
    assert (stats.frames, stats.decoded, stats.files) == (600, 600, [str(path)])
    assert [r["data"] for _, r in mcap_reader.read_raw(path)] == [bytes(f.data) for f in frames]


PROJECT_DBC = ROOT / "dbc" / "vawt.dbc"


@pytest.mark.skipif(not PROJECT_DBC.exists(), reason="dbc/vawt.dbc not there yet")
def test_project_dbc_schemas_validate_what_it_decodes(tmp_path):
    db = cantools.database.load_file(str(PROJECT_DBC))
    rng = random.Random(2)
    frames = []
    for m in db.messages:
        for _ in range(50):
            frames.append(can.Message(timestamp=1.0, arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame,
                                      data=bytes(rng.randrange(256) for _ in range(m.length))))
    with McapRecorder(tmp_path / "p.mcap", db, {"scenario": "project-dbc"}) as rec:
        for f in frames:
            rec.write(f)
    schemas = {topic_for(m.name): message_schema(m) for m in db.messages}
    schemas[TOPIC_RAW] = raw_frame_schema()
    for topic, _, _, value in mcap_messages(tmp_path / "p.mcap"):
        validate(value, schemas[topic], topic)
    assert rec.stats.frames == len(frames) and rec.stats.unknown_id == 0
