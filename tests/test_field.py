"""`bench field` (docs/cli.md "bench field", bench/field/field.py): one short seeded campaign on the
virtual bus, 2 rounds of 15 simulated seconds on a rotor aged to tsr_scale 1.15, relearning with
the smallest budget (50 iterations, one chain, 10 s windows) and a 20 s held-out wind, with a key:
its report files, its held-out numbers against the offline simulator, the pushes by version, the
live view of every round (--live, a Foxglove client connected throughout); and bad input."""

from __future__ import annotations

import io
import json
import math
import os
import struct
import threading
import time
from contextlib import redirect_stdout
from pathlib import Path

import pytest

from bench.cli import main
from bench.field.field_report import FILES
from controller.thetas import load_theta, shipped_theta_path
from dbc.mcap_reader import read_decoded
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams
from tests.test_live import Client, free_port

PLANT = "tsr_scale=1.15"
ROUNDS = 2
ENERGIES = ("rlmcmc", "kw2", "kw2_twin", "oracle")
SHORT = ["--rounds", str(ROUNDS), "--round-minutes", "0.25", "--window", "10",
         "--iterations", "50", "--chains", "1", "--heldout-duration", "20", "--processes", "1",
         "--seed", "3", "--no-progress"]


def block_values(log: Path) -> list[float]:
    """The theta values of the parameter block in a log (ParamData: 7-byte segments of float64
    little endian values, docs/bus.md "Parameter block")."""
    segs = sorted((s["SegIndex"], int(s["SegData"])) for _, s in read_decoded(log, "ParamData"))
    payload = b"".join(data.to_bytes(7, "little") for _, data in segs)
    (_, header), = read_decoded(log, "ParamHeader")
    n = header["BlockNValues"]
    return list(struct.unpack(f"<{n}d", payload[:8 * n]))


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> dict:
    """The campaign's --json object, its folder and key file."""
    tmp = tmp_path_factory.mktemp("field")
    key_file = tmp / "param.key"
    key_file.write_bytes(os.urandom(32))
    key_file.chmod(0o600)
    out = tmp / "out"
    port, clients = free_port(), []

    def connect() -> None:  # as soon as the live server listens
        deadline = time.monotonic() + 60
        while not clients and time.monotonic() < deadline:
            try:
                clients.append(Client(port))
            except OSError:
                time.sleep(0.05)

    connecting = threading.Thread(target=connect, daemon=True)
    connecting.start()
    stdout = io.StringIO()
    with redirect_stdout(stdout):
        status = main(["field", "--plant", PLANT, "--out", str(out), "--key-file", str(key_file),
                       *SHORT, "--live", f"127.0.0.1:{port}", "--json"])
    assert status == 0
    connecting.join()
    for client in clients:
        client.close()
    return {"report": json.loads(stdout.getvalue()), "out": out, "key_file": key_file,
            "live": clients[0] if clients else None}


def test_the_report_files_hold_one_row_per_round_with_the_four_energies(campaign):
    out, report = campaign["out"], campaign["report"]
    for name in FILES:
        assert (out / name).stat().st_size > 0
    assert (out / "field.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "report.json").read_text()) == report
    rows = report["rounds"]
    assert [r["round"] for r in rows] == list(range(1, ROUNDS + 1))
    md = (out / "report.md").read_text()
    for row in rows:
        assert (out / f"round-{row['round']}.mcap").exists()
        assert row["relearn"]["windows_used"] == row["round"]  # one 10 s window per 15 s log
        h = row["heldout"]
        assert h["kw2"]["energy_elec_J"] > 0 and h["oracle"]["energy_elec_J"] > 0
        for name in ENERGIES:
            assert math.isfinite(h[name]["energy_elec_J"]) and h[name]["energy_elec_J"] >= 0
            assert h[name]["vs_kw2"] == pytest.approx(
                h[name]["energy_elec_J"] / h["kw2"]["energy_elec_J"])
            assert h[name]["vs_oracle"] == pytest.approx(
                (h[name]["energy_elec_J"] + h[name]["ke_end_J"])
                / (h["oracle"]["energy_elec_J"] + h["oracle"]["ke_end_J"]))
        assert h["oracle"]["vs_oracle"] == pytest.approx(1.0)
        assert f"| {row['round']} | {row['ran_version']} |" in md
        twin = row["relearn"]
        assert twin["truth"]["tsr_scale"] == 1.15
        assert abs(twin["knobs"]["tsr_scale"] / 1.15 - 1) < 0.05
        assert all(twin["se"][k] > 0 for k in twin["knobs"])


def test_the_held_out_energies_are_the_offline_simulators_on_the_aged_plant(campaign):
    report, out = campaign["report"], campaign["out"]
    held = report["heldout"]
    scenario = Scenario(held["wind"], held["duration_s"], PlantParams.from_knobs(PLANT),
                        seed=held["noise_seed"])
    last = report["rounds"][-1]
    assert held["wind"] not in [r["wind"] for r in report["rounds"]]
    for name, spec in (("rlmcmc", f"rbf:{out / 'theta-2.json'}"), ("kw2", "kw2"),
                       ("kw2_twin", f"kw2:twin={out / 'theta-2.twin.json'}")):
        assert last["heldout"][name]["energy_elec_J"] == pytest.approx(
            scenario.run(spec).metrics["energy_elec_J"], rel=1e-12)


def test_the_theta_pushed_in_round_k_is_the_one_the_controller_runs_in_round_k_plus_1(campaign):
    report, out = campaign["report"], campaign["out"]
    rows = report["rounds"]
    start_version = load_theta(shipped_theta_path())[1]["version"]
    assert rows[0]["ran_version"] == start_version and rows[0]["started_with"] == "rlmcmc"
    for k, row in enumerate(rows, start=1):
        theta, doc = load_theta(out / f"theta-{k}.json")
        push = row["push"]
        assert push["version"] == doc["version"] == start_version + k
        assert push["authenticated"] and push["frames_sent"] == push["frames"]
        assert push["confirmed"] and push["param_applied_ticks"] == [0]
        assert push["param_rejects"] == {}
        if k < len(rows):  # the next round's log: the block at its start, then the new version
            nxt = rows[k]
            assert nxt["ran_version"] == push["version"]
            assert nxt["started_with"] == ("rlmcmc" if k == 1 else
                                           f"rbf:{out / f'theta-{k - 1}.json'}")
            log = out / f"round-{k + 1}.mcap"
            (_, header), = read_decoded(log, "ParamHeader")
            assert header["BlockVersion"] == push["version"]
            (_, fresh), = read_decoded(log, "ParamFresh")
            assert fresh["BlockFreshness"] == push["freshness"]
            assert block_values(log) == pytest.approx(list(theta), rel=0, abs=0)
            versions = [s["ParamVersion"] for _, s in read_decoded(log, "CtrlStatus")]
            assert versions[-1] == push["version"] and max(versions) == push["version"]
            # the next relearning started from the theta the controller ran
            assert load_theta(out / f"theta-{k + 1}.json")[1]["parent_version"] == push["version"]
        else:
            assert push["ran_in"].startswith("final")
    freshness = [r["push"]["freshness"] for r in rows]
    assert freshness == sorted(set(freshness))


def test_the_live_view_shows_every_round_with_energies_of_its_own(campaign):
    """One server for the whole campaign: the client sees the derived samples of the rounds'
    runs and of the final push run (run 1..ROUNDS + 1); each run's energies start again."""
    client, live = campaign["live"], campaign["report"]["live"]
    assert client is not None and live["runs"] == ROUNDS + 1 and live["frames_sent"] == 0
    derived = [m for _, m in client.on("/live/derived")]
    runs = [m["run"] for m in derived]
    assert runs == sorted(runs) and set(runs) == set(range(1, ROUNDS + 2))
    for run in range(1, ROUNDS + 2):  # each next run's first sample starts at 0 J again
        samples = [m for m in derived if m["run"] == run]
        ticks = [m["tick"] for m in samples]
        assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks), run
        if run > 1:  # (run 1's first sample may precede the client's subscription)
            assert samples[0]["E_elec_J"] == samples[0]["E_star_J"] == 0.0, run
        # the rounds' 15 s runs (the final push run's 1 s may give one sample); not E_elec_J:
        # this short relearning's theta may draw ~0 W, read with sensor noise
        assert run > ROUNDS or samples[-1]["E_star_J"] > 0, run
    assert max(m["tick"] for m in derived if m["run"] == 1) <= round(0.25 * 60 / 0.01)
    assert client.on("/can/PlantStatus") and client.on("/can/CtrlStatus")


@pytest.mark.parametrize("args, words", [
    (["--plant", "tsr_scale=9"], "outside its valid range"),
    (["--plant", "wear=2"], "unknown plant knob"),
    (["--rounds", "0"], "--rounds must be >= 1"),
    (["--key-file", "{tmp}/missing.key"], "key file"),
    (["--out", "{tmp}/a_file/out"], "not a directory"),
    (["--wind", "dryden:seed=7"], "reserved for evaluation"),
    (["--heldout-wind", "dryden:seed=4000"], "not held out"),
    (["--window", "20"], "longer than a round"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, args, words):
    (tmp_path / "a_file").write_text("x")
    out = tmp_path / "out"
    argv = ["field", "--plant", PLANT, "--out", str(out), *SHORT]
    argv += [a.format(tmp=tmp_path) for a in args]  # later options win
    capsys.readouterr()
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and captured.err.startswith("bench field: error:")
    assert words in captured.err, captured.err
    assert captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]
