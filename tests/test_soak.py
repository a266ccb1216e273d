"""`bench soak` on python-can's virtual bus (thread nodes): short seeded soaks with and without
the standard fault profile, the accounting functions on made-up counters, and the CLI's errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time

import pytest

from bench.orchestration.injector import make_tick_watcher
from bench.orchestration.spec import FAULT_ACTIONS
from bench.soak.soak import soak
from bench.soak.soak_faults import command_accounting, fault_plan
from bench.soak.soak_resources import Sample, baseline_s, is_c_node, resource_growth
from controller.c.build import cache_dir
from dbc.bus import resolve_bus

CLI_KEYS = ("sim_hours", "wall_s", "rss_growth_mb", "fd_growth", "commands_lost",
            "commands_double_applied", "energy_rel_diff_vs_offline", "faults_injected",
            "faults_recovered")
HOURS = 0.005  # 18 simulated seconds, 1800 ticks


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", "soak", *args], capture_output=True,
                          text=True, timeout=300)


def test_cli_soak_without_faults_is_exact_and_writes_its_files(tmp_path):
    out = _bench("--hours", str(HOURS), "--out", str(tmp_path), "--json")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 1  # one JSON object, nothing else on stdout
    doc = json.loads(lines[0])
    for key in CLI_KEYS:
        assert key in doc, key
    assert doc["sim_hours"] == pytest.approx(HOURS)
    assert doc["commands_lost"] == 0 and doc["commands_double_applied"] == 0
    assert doc["energy_rel_diff_vs_offline"] == 0.0  # lockstep = offline, bit for bit
    assert doc["energy_elec_J"] == doc["offline_energy_elec_J"]
    assert doc["faults_injected"] == {} and doc["faults_recovered"]["controller_kills"] == 0
    c = doc["commands"]
    assert c["ticks"] == c["commands_applied"] == c["commands_sent"] == 1800
    assert c["command_timeouts"] == 0 and doc["frames_rejected"] == 0
    assert doc["fd_growth"] == 0
    assert isinstance(doc["rss_growth_mb"], float) and doc["wall_s"] > 0
    assert doc["wind"] == "dryden:seed=1" and doc["controller"] == "rlmcmc"
    assert doc["baseline_sim_h"] == pytest.approx(0.1 * HOURS)
    assert list(doc["resources"]) == ["bench"]  # thread nodes: one process
    assert json.loads((tmp_path / "summary.json").read_text()) == doc
    assert "commands_lost" in (tmp_path / "summary.md").read_text()
    with open(tmp_path / "resources.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 101  # every 18 ticks (run / 100) plus the last tick
    assert int(rows[0]["tick"]) == 0 and int(rows[-1]["tick"]) == 1799
    assert all(float(r["rss_mb"]) > 10 and int(r["fds"]) > 0 for r in rows)
    assert (tmp_path / "resources.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "soak" in out.stderr and "sim-s" in out.stderr  # the progress bar


def test_standard_faults_are_injected_rejected_and_recovered_from():
    res = soak(HOURS, resolve_bus("virtual"), faults="standard", lockstep_timeout_s=0.25,
               progress=False)
    inj = res["faults_injected"]
    assert inj == {"corrupt_crc": 3, "bad_dlc": 3, "unknown_id": 3, "out_of_range": 3,
                   "replay": 3, "corrupt_meas": 3, "flood": 20, "param_block": 1,
                   "kill_controller": 1, "restart_controller": 1}
    rec = res["faults_recovered"]
    assert rec["controller_kills"] == rec["controller_kills_recovered"] == inj["kill_controller"]
    assert rec["safe_law_entries"] == rec["safe_law_exits"] == 1
    assert rec["bad_frames_injected"] == rec["bad_frames_rejected"] == 38
    assert rec["theta_blocks_injected"] == rec["theta_blocks_rejected"] == 1
    by_reason = res["frames_rejected_by_reason"]
    assert by_reason["bad_crc"] == 6 and by_reason["bad_dlc"] == 3
    assert by_reason["out_of_range"] == 3 and by_reason["unknown_id"] == 6  # plant + controller
    assert res["commands_double_applied"] == 0
    c = res["commands"]
    assert c["timeouts_during_outages"] >= 10 and c["takeover_ticks_max"] <= 5
    # the only commands lost are the flood's: it resynchronises the plant's alive counter
    assert 1 <= res["commands_lost"] == c["lost_after_floods"] <= 2
    assert c["commands_sent"] - c["commands_applied"] <= 3  # the resync frames, nothing else
    assert res["energy_rel_diff_vs_offline"] != 0.0  # the safe law ran for 1 s
    assert abs(res["energy_rel_diff_vs_offline"]) < 1e-2
    assert len(res["samples"]) == 101 and res["sim_hours"] == pytest.approx(HOURS)


def test_standard_profile_repeats_every_5_simulated_minutes():
    plan = fault_plan("standard", 90000, 0.01)  # 15 min
    kills = [f.tick for f in plan if f.action == "kill_controller"]
    restarts = [f.tick for f in plan if f.action == "restart_controller"]
    assert kills == [18000, 48000, 78000] and restarts == [18100, 48100, 78100]
    assert {f.action for f in plan} == set(FAULT_ACTIONS)
    assert all(0 <= f.tick < 90000 for f in plan)
    assert fault_plan("none", 90000, 0.01) == []


def test_growth_baseline_is_hour_1_for_long_runs_and_10_percent_for_short_ones():
    assert baseline_s(18.0) == pytest.approx(1.8)
    assert baseline_s(900.0) == pytest.approx(90.0)
    assert baseline_s(5400.0) == 1800.0     # 1.5 h: the last hour
    assert baseline_s(7200.0) == 3600.0     # cli.md: hour 1 to the end
    assert baseline_s(36000.0) == 3600.0


def test_resource_growth_per_node_from_baseline_to_end():
    s = [Sample(0, 0.0, 0.0, "plant:10", 10, 100.0, 8),
         Sample(0, 0.0, 0.0, "controller:11", 11, 90.0, 7),
         Sample(50, 0.5, 1.0, "plant:10", 10, 101.0, 8),
         Sample(50, 0.5, 1.0, "controller:11", 11, 95.0, 7),
         Sample(99, 0.99, 2.0, "plant:10", 10, 104.5, 9),
         Sample(99, 0.99, 2.0, "controller:12", 12, 80.0, 7)]
    rows = resource_growth(s, base_tick=40)
    assert rows["plant:10"]["rss_growth_mb"] == 3.5 and rows["plant:10"]["fd_growth"] == 1
    assert rows["plant:10"]["rss_growth_mb_per_h"] == pytest.approx(3.5 * 3600 / 0.49)
    assert rows["controller:11"]["rss_growth_mb"] is None  # killed before the end
    assert rows["controller:12"]["rss_growth_mb"] is None  # started after the baseline
    # a node gone only at the last sample (the C node ends when the plant reports DONE)
    s = [Sample(t, t / 100, t / 50, name, pid, rss, 4) for t in (0, 50, 80, 99)
         for name, pid, rss in (("plant:10", 10, 100.0 + t / 10), ("controller:13", 13, 1.0 + t))
         if not (name == "controller:13" and t == 99)]
    rows = resource_growth(s, base_tick=40)
    assert rows["controller:13"]["rss_growth_mb"] == 30.0      # tick 50 to tick 80
    assert rows["controller:13"]["rss_growth_mb_per_h"] == pytest.approx(30.0 * 3600 / 0.3)
    assert rows["plant:10"]["rss_growth_mb"] == pytest.approx(4.9)


def test_accounting_catches_lost_and_double_applied_commands():
    plan = fault_plan("standard", 1800, 0.01)  # kill at 1080, restart at 1180
    result = {"ticks": 1800, "commands_applied": 1700, "applied_ticks": 1690,
              "command_timeouts": 110, "controller_steps": 1695, "nodes": [
                  {"role": "plant", "timeout_spans": [[300, 4], [1080, 102], [1500, 4]]},
                  {"role": "controller"}, {"role": "controller"}]}
    acc = command_accounting(result, plan)
    assert acc["commands_lost"] == 8 and acc["timeouts_during_outages"] == 102
    assert acc["takeover_ticks_max"] == 2
    # 10 applied to another tick's step + 5 more applied than the controllers sent
    assert acc["commands_double_applied"] == 10 + 5


def test_tick_watcher_calls_the_hook_for_every_plant_status():
    """With node processes the tick hook hears PlantStatus frames (here: two thread nodes)."""
    from dbc.node import Node

    bus = resolve_bus("virtual")
    seen: list[int] = []
    watcher = make_tick_watcher(bus, seen.append)
    sender = Node(bus)
    watcher.start()
    sender.start()
    try:
        for k in range(5):
            sender.send("PlantStatus", {"PlantMode": 1, "Faults": 0, "Tick": k, "TimingMode": 1})
        sender.send("PlantMeasA", {"U_w": 8.0, "Omega_r": 10.0, "MeasA_Tick16": 5})  # not a tick
        deadline = time.monotonic() + 5.0
        while len(seen) < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        sender.close()
        watcher.close()
    assert seen == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("args,needle", [
    (("--hours", "0"), "hours"),
    (("--hours", "-2"), "hours"),
    (("--hours", "abc"), "hours"),
    (("--hours", "1e9"), "gib"),
    (("--hours", "1", "--wind", "gale:3"), "wind"),
    (("--hours", "1", "--faults", "nasty"), "faults"),
    (("--hours", "1", "--controller", "nope"), "controller"),
    (("--hours", "1", "--controller", "c:kw2"), "needs a kernel can bus"),   # thread nodes
    (("--hours", "1", "--controller", "c:nope"), "unknown controller"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path, cli, args, needle):
    status, out, err = cli("soak", *args, "--out", str(tmp_path / "o"))
    assert status == 2
    assert out == "" and len(err.strip().splitlines()) == 1
    assert needle in err.lower()
    assert not (tmp_path / "o").exists()  # refused before anything was created


def test_cli_unwritable_out_is_one_line_exit_2(tmp_path):
    (tmp_path / "file").write_text("")
    out = _bench("--hours", "0.001", "--out", str(tmp_path / "file" / "sub"))
    assert out.returncode == 2 and out.stdout == ""
    assert len(out.stderr.strip().splitlines()) == 1 and "--out" in out.stderr


def test_the_c_node_process_is_told_by_its_program_path():
    """After controller.c.child's execv the C node's argv[0] is the build's program; the
    resource sampler names such a child ``controller:PID`` (bench/soak/soak_resources.py)."""
    cache = cache_dir()  # the user's cache folder, never the checkout's .cache
    assert is_c_node(str(cache / "0123abcd-x" / "node"))
    assert not is_c_node(str(cache / "node")) and not is_c_node(sys.executable)
    assert not is_c_node(str(cache / "0123abcd-x" / "harness"))
