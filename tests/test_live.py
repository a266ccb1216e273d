"""`bench run --live`: the Foxglove WebSocket view of a running bench (docs/live.md).

A real client of the protocol (``websockets``, subprotocol ``foxglove.sdk.v1``, the protocol
foxglove.websocket.v1 under the name foxglove-sdk gives it) reads the
server's ``serverInfo`` and ``advertise`` messages, subscribes, and decodes the binary
``messageData`` frames (opcode 1, uint32 subscription id, uint64 log time, JSON payload). Every
server binds 127.0.0.1 only.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from bench.cli import main
from bench.live.live import LiveServer, live_view
from bench.live.live_address import DEFAULT_ADDRESS, check_address
from bench.orchestration.runner import run_bench
from bench.orchestration.spec import BenchSpec
from dbc.bus import resolve_bus
from dbc.mcap_format import topic_for
from dbc.mcap_reader import read_decoded
from plant_emulator.params import p_star_w

# foxglove-sdk's server names the protocol foxglove.sdk.v1 and refuses the older name
# foxglove.websocket.v1; the messages are the same (docs/live.md, "Protocol")
SUBPROTOCOL = "foxglove.sdk.v1"
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"
REPO = Path(__file__).resolve().parents[1]
TICK16 = {"PlantMeasA": "MeasA_Tick16", "PlantMeasB": "MeasB_Tick16", "PlantStatus": "Tick",
          "CtrlCommand": "TickEcho"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """A foxglove.websocket.v1 client in a thread: subscribes to every advertised channel and
    keeps each messageData as (topic, log_time_ns, decoded JSON). ``stalled``: subscribes, then
    never reads again until :meth:`read` is called."""

    def __init__(self, port: int, stalled: bool = False):
        sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.ws = connect(f"ws://127.0.0.1:{port}", sock=sock, subprotocols=[SUBPROTOCOL],
                          open_timeout=10, max_size=None, max_queue=1 if stalled else 16,
                          ping_interval=None, legacy=True)
        self.info: dict = {}
        self.channels: dict[int, dict] = {}
        while not self.channels:  # serverInfo, then the advertise of every channel
            msg = json.loads(self.ws.recv(timeout=10))
            if msg["op"] == "serverInfo":
                self.info = msg
            elif msg["op"] == "advertise":
                self.channels.update({c["id"]: c for c in msg["channels"]})
        self.subs = {i: c["topic"] for i, c in enumerate(self.channels.values(), start=1)}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": c["id"]} for i, c in enumerate(self.channels.values(), 1)]}))
        self.messages: list[tuple[str, int, dict]] = []
        self.thread = None
        if not stalled:
            self.thread = threading.Thread(target=self.read, daemon=True)
            self.thread.start()

    def read(self, timeout: float | None = None) -> None:
        """messageData frames until the connection closes (or ``timeout`` s of silence)."""
        try:
            while True:
                frame = self.ws.recv(timeout=timeout)
                if isinstance(frame, bytes) and frame[0] == 1:
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    self.messages.append((self.subs[sub], log_time, json.loads(frame[13:])))
        except (ConnectionClosed, TimeoutError):
            pass

    def close(self) -> None:
        self.ws.close()
        if self.thread is not None:
            self.thread.join(10)

    def on(self, topic: str) -> list[tuple[int, dict]]:
        return [(t, m) for top, t, m in self.messages if top == topic]


def assert_live_equals_log(client: Client, log: Path) -> int:
    """Every live message of the tick-carrying channels equals the log's record of the same
    tick (and has the log's log_time); returns how many were compared."""
    compared = 0
    for name, tick_key in TICK16.items():
        logged: dict[int, list] = {}  # a tick may have several frames: the DONE status twice,
        for t, rec in read_decoded(str(log), name):  # a holding controller's repeated command
            logged.setdefault(rec[tick_key], []).append((t, rec))
        live = client.on(topic_for(name))
        assert live, name
        for t, rec in live:
            assert (t, rec) in logged[rec[tick_key]], name
            compared += 1
    return compared


def assert_derived_follows_simulated_time(client: Client, log: Path, report: dict,
                                          result: dict) -> None:
    """/live/derived has one sample every ``derived_every_ticks`` ticks of the run whatever the
    host's speed (25 Hz: every 4th tick), and each sample's energies are the trapezoids of the
    log's PlantMeasA/B over the sampled ticks so far."""
    every = report["derived_every_ticks"]
    assert every == 4
    meas_a = {r["MeasA_Tick16"]: r for _, r in read_decoded(str(log), "PlantMeasA")}
    meas_b = {r["MeasB_Tick16"]: r for _, r in read_decoded(str(log), "PlantMeasB")}
    sampled = [k for k in sorted(meas_a.keys() & meas_b.keys()) if k % every == 0]
    assert report["derived_published"] == len(sampled) == result["ticks"] // every
    e_star, e_elec, expected, last = 0.0, 0.0, {}, None
    for k in sampled:
        p_star = float(p_star_w(meas_a[k]["U_w"]))
        p_elec = meas_b[k]["V_L"] * meas_b[k]["I_L"]
        if last is not None:
            e_star += 0.5 * (p_star + last[0]) * every * 0.01
            e_elec += 0.5 * (p_elec + last[1]) * every * 0.01
        expected[k], last = (e_star, e_elec), (p_star, p_elec)
    derived = [m for _, m in client.on("/live/derived")]  # a client may lose some: the backlog
    assert derived and [d["tick"] for d in derived] == sorted({d["tick"] for d in derived})
    for d in derived:
        assert d["tick"] % every == 0 and d["run"] == 1
        assert d["E_star_J"] == pytest.approx(expected[d["tick"]][0], rel=1e-12, abs=1e-9)
        assert d["E_elec_J"] == pytest.approx(expected[d["tick"]][1], rel=1e-12, abs=1e-9)
    final = expected[sampled[-1]]
    assert 0.1 < final[1] / final[0] < 1.0  # 10 s from rest: the spin-up costs
    assert abs(final[1] / final[0] - result["efficiency_elec"]) < 0.02


@pytest.fixture
def bus():
    return resolve_bus("virtual")


def test_a_late_client_gets_the_schemas_and_the_values_of_the_mcap_log(bus, tmp_path):
    """Library call: live view + lockstep run with its MCAP log; a client that connects before
    the run and one whose connection starts after it (late) both get every channel advertised
    with the recorder's schema; the live values are the log's; derived samples are sane; a
    stalled client (subscribed, never reading) loses messages, the run does not wait for it."""
    port = free_port()
    log = tmp_path / "run.mcap"
    spec = BenchSpec("dryden:seed=1", "kw2", 10.0, seed=1)
    with live_view(bus, "127.0.0.1", port, rate_hz=25.0, backlog=64) as live:
        early = Client(port)
        stalled = Client(port, stalled=True)
        result = run_bench(spec, bus, log=str(log))
        late = Client(port)
        time.sleep(0.3)
        early.close()
        late.close()
        stalled.read(timeout=1.0)  # what the server still had queued for it, then silence

    topics = {c["topic"]: c for c in early.channels.values()}
    assert set(topics) == {topic_for(n) for n in (
        "CtrlCommand", "PlantMeasA", "PlantMeasB", "PlantStatus", "CtrlStatus", "ParamHeader",
        "ParamData", "ParamFresh", "ParamAuth")} | {"/live/derived"}
    meas_a = topics["/can/PlantMeasA"]
    assert meas_a["schemaName"] == "PlantMeasA" and meas_a["encoding"] == "json"
    assert json.loads(meas_a["schema"])["properties"]["U_w"]["unit"] == "m/s"
    assert {c["topic"] for c in late.channels.values()} == set(topics)

    # the /can/ channels publish at a wall-clock rate: how many messages a lockstep run gives
    # depends on the host's speed, so only one a channel is asserted
    assert assert_live_equals_log(early, log) >= len(TICK16)
    report = live.report()
    assert_derived_follows_simulated_time(early, log, report, result)

    assert report["frames_sent"] == 0 and report["frames_received"] >= result["frames_sent"]
    assert result["interrupted"] is False


def test_a_stalled_client_loses_messages_and_never_blocks_the_publisher():
    """20 MB published to a client that subscribed and never reads: every log() returns (a
    publisher that waited for the client would hang here until pytest-timeout) and the client
    gets less than half, the rest dropped. Loopback's socket buffers hold megabytes, more than a
    short bench run sends (so the run's own stalled client may lose nothing); this volume is
    more than they hold."""
    server = LiveServer("127.0.0.1", free_port(), backlog=64)
    channel, n = server.derived, 5000
    try:
        stalled = Client(server.port, stalled=True)
        deadline = time.monotonic() + 10
        while not channel.has_sinks() and time.monotonic() < deadline:  # its subscribe
            time.sleep(0.01)
        assert channel.has_sinks()
        payload = json.dumps({"pad": "x" * 4000}).encode()
        for i in range(n):
            channel.log(payload, log_time=i)
    finally:
        server.close()
    stalled.read(timeout=1.0)
    assert len(stalled.messages) < n / 2  # on a loaded host its subscribe may come too late for any


def test_bench_run_live_from_the_command_line(tmp_path):
    """`bench run --interface virtual --live 127.0.0.1:PORT --log X.mcap`: a client connected
    while it runs (realtime, 3 s) gets the log's values."""
    port = free_port()
    log = tmp_path / "x.mcap"
    cmd = [sys.executable, "-m", "bench", "run", "--interface", "virtual", "--wind", "step:9",
           "--controller", "kw2", "--duration", "3", "--mode", "realtime",
           "--live", f"127.0.0.1:{port}", "--log", str(log), "--json"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=dict(os.environ, PYTHONWARNINGS="error"))
    client = connect_while(proc, port)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert client is not None
    client.close()
    result = json.loads(out)
    assert result["live"]["port"] == port and result["live"]["frames_sent"] == 0
    assert assert_live_equals_log(client, log) >= len(TICK16)  # how many: the host's speed
    assert f"live view on ws://127.0.0.1:{port}" in err


def connect_while(proc: subprocess.Popen, port: int) -> Client | None:
    """A client of ``port`` as soon as the server of ``proc`` listens (None if it never did)."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            return Client(port)
        except OSError:
            time.sleep(0.1)
    return None


def test_bench_soak_live(tmp_path):
    """`bench soak --live`: the server is up before the soak's offline reference, a client gets
    the bus, and the live node's report lands in summary.json."""
    port = free_port()
    out = tmp_path / "soak"
    proc = subprocess.Popen([sys.executable, "-m", "bench", "soak", "--hours", "0.002",
                             "--controller", "kw2", "--interface", "virtual", "--out", str(out),
                             "--live", f"127.0.0.1:{port}", "--json"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = connect_while(proc, port)
    stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert client is not None
    client.close()
    live = json.loads((out / "summary.json").read_text())["live"]
    assert live == json.loads(stdout)["live"] and live["frames_sent"] == 0
    assert client.on("/can/PlantStatus") and client.on("/live/derived")


def refused(tmp_path: Path, capsys, *live_argv: str) -> str:
    """`bench run ... --log X.mcap LIVE_ARGV` (in this process) expecting bad input: exit 2,
    one line on stderr, nothing on stdout, no log; returns the line."""
    log = tmp_path / "never.mcap"
    status = main(["run", "--interface", "virtual", "--wind", "step:9", "--controller", "kw2",
                   "--duration", "1", "--log", str(log), *live_argv])
    out, err = capsys.readouterr()
    assert status == 2, err
    assert err.count("\n") == 1 and out == "", err
    assert not log.exists()
    return err


@pytest.mark.parametrize("argv,message", [
    (["--live", "0.0.0.0:8765"], "not a loopback address; pass --live-allow-remote"),
    (["--live", "127.0.0.1"], "expected HOST:PORT"),
    (["--live", "127.0.0.1:99999"], "port must be 1..65535"),
    (["--live", "example.org:8765"], "HOST must be an IP address or localhost"),
])
def test_bad_live_addresses_are_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert message in refused(tmp_path, capsys, *argv)


def test_a_port_in_use_is_one_line_and_exit_2(tmp_path, capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        line = refused(tmp_path, capsys, "--live", f"127.0.0.1:{port}")
    assert f"--live 127.0.0.1:{port}: cannot listen there: address already in use" in line


def test_the_sdk_speaks_the_v1_messages_under_the_name_foxglove_sdk_v1(bus):
    """The server refuses the old subprotocol name and accepts foxglove.sdk.v1, whose first
    messages are the v1 serverInfo and advertise (no run needed: the channels exist at once)."""
    port = free_port()
    with live_view(bus, "127.0.0.1", port):
        with pytest.raises(InvalidStatus):
            connect(f"ws://127.0.0.1:{port}", subprotocols=[LEGACY_SUBPROTOCOL], open_timeout=10,
                    legacy=True)
        client = Client(port)
        assert client.ws.subprotocol == SUBPROTOCOL
        assert client.info["op"] == "serverInfo" and client.info["name"] == "vawt-hil-bench"
        client.close()


def test_the_layout_plots_only_what_the_server_advertises(bus):
    """docs/foxglove-layout.json: every series is TOPIC.FIELD of an advertised channel whose
    schema has FIELD (omega vs omega*, P vs P*, I_L, faults)."""
    layout = json.loads((REPO / "docs" / "foxglove-layout.json").read_text())
    port = free_port()
    with live_view(bus, "127.0.0.1", port):
        client = Client(port)
        client.close()
    schemas = {c["topic"]: json.loads(c["schema"])["properties"] for c in client.channels.values()}
    def panels(node):  # the panel ids at the leaves of the layout tree
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])
    paths = [p["value"] for panel in layout["configById"].values() for p in panel["paths"]]
    for path in paths:
        topic, field = path.split(".")
        assert field in schemas[topic], path
    assert {"/can/PlantMeasA.Omega_r", "/live/derived.omega_star", "/live/derived.P_star_W",
            "/live/derived.P_elec_W", "/can/PlantMeasB.I_L", "/can/PlantStatus.Faults"} <= set(paths)


def test_the_address_rule(capsys):
    assert check_address(DEFAULT_ADDRESS, False, "run") == ("127.0.0.1", 8765)
    assert check_address("localhost:9000", False, "run") == ("localhost", 9000)
    assert check_address("[::1]:9000", False, "run") == ("::1", 9000)
    assert check_address("127.3.4.5:9000", False, "run") == ("127.3.4.5", 9000)
    assert capsys.readouterr().err == ""
    assert check_address("0.0.0.0:9000", True, "run") == ("0.0.0.0", 9000)  # checked, not bound
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning" in err and "not loopback" in err
