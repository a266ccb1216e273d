"""Bad input, second round (docs/cli.md "Bad input"): two processes never corrupt one output,
and a resumed sweep never reads a table it cannot parse as its own."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest

from dbc.mcap_reader import file_status
from tests.conftest import run_cli

HOLD = ("import sys\n"
        "from bench.commands.output_lock import locked\n"
        "with locked('--out', sys.argv[1]):\n"
        "    print('held', flush=True)\n"
        "    sys.stdin.readline()\n")


@pytest.fixture
def holder():
    """holder(PATH): a second process that holds PATH's output lock until the test ends."""
    procs = []

    def hold(path: Path) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline() == "held\n"
        procs.append(proc)
        return proc

    yield hold
    for proc in procs:
        if proc.poll() is None:
            proc.communicate("\n", timeout=30)


GRID = 'controllers = ["kw2"]\nwinds = ["step:8"]\nseeds = [1]\nduration_s = 1\n'


@pytest.mark.parametrize("verb", ["run", "sweep", "simulate"])
def test_an_output_another_process_writes_is_refused_in_one_line(verb, tmp_path, holder,
                                                                 capsys):
    """`bench run --log same.mcap` twice at once, `bench sweep --out D` twice: the second is
    refused before it starts (one line, exit 2, naming the other process) and touches nothing."""
    grid = tmp_path / "g.toml"
    grid.write_text(GRID)
    target = {"run": tmp_path / "same.mcap", "sweep": tmp_path / "D",
              "simulate": tmp_path / "p.png"}[verb]
    argv = {"run": ["run", "--interface", "virtual", "--wind", "step:8", "--controller", "kw2",
                    "--duration", "0.2", "--log", str(target)],
            "sweep": ["sweep", "--grid", str(grid), "--out", str(target), "--no-progress"],
            "simulate": ["simulate", "--wind", "step:8", "--controller", "kw2", "--duration",
                         "1", "--plot", str(target)]}[verb]
    proc = holder(target)
    status, out, err = run_cli(argv, capsys)
    assert status == 2 and len(err.splitlines()) == 1, err
    assert f"another bench process (pid {proc.pid}) is writing it" in err
    assert not target.exists()


def test_the_lock_goes_with_its_process(tmp_path, holder, capsys):
    log = tmp_path / "x.mcap"
    proc = holder(log)
    proc.communicate("\n", timeout=30)
    status, out, err = run_cli(["run", "--interface", "virtual", "--wind", "step:8",
                                "--controller", "kw2", "--duration", "0.2", "--log", str(log)],
                               capsys)
    assert status == 0, err
    assert log.stat().st_size > 0


def test_a_sweep_table_with_a_second_header_is_one_line_on_resume(tmp_path, capsys):
    """A table.csv two old sweeps wrote at once (two headers, rows twice): the resume says which
    line is not a row, one line, exit 2, and leaves the table as it was."""
    grid = tmp_path / "g.toml"
    grid.write_text(GRID)
    out = tmp_path / "D"
    assert run_cli(["sweep", "--grid", str(grid), "--out", str(out), "--no-progress"],
                   capsys)[0] == 0
    table = out / "table.csv"
    lines = table.read_text().splitlines(keepends=True)
    table.write_text("".join(lines + lines))  # header, row, header, row
    before = table.read_bytes()
    status, _, err = run_cli(["sweep", "--grid", str(grid), "--out", str(out), "--no-progress"],
                             capsys)
    assert status == 2 and len(err.splitlines()) == 1, err
    assert "line 3 is not a row of bench sweep" in err
    assert table.read_bytes() == before


def _sigint_default() -> None:
    """In the child: SIGINT as a terminal gives it, even when this suite runs in the background
    of a non-interactive shell, which starts it with SIGINT ignored (POSIX)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


SIGNAL_PAIRS = [(signal.SIGINT, signal.SIGINT, 0.05), (signal.SIGTERM, signal.SIGTERM, 0.1),
                (signal.SIGTERM, signal.SIGINT, 0.2)]


@pytest.mark.parametrize("first, second, gap_s", SIGNAL_PAIRS)
def test_two_signals_during_bench_run_keep_the_log_and_the_result(tmp_path, plant_ticking,
                                                                  first, second, gap_s):
    """A second signal 50-200 ms after the first (Ctrl-C twice, `timeout` then Ctrl-C) does not
    cut the clean stop short: the MCAP has its summary and footer, the JSON says interrupted."""
    log = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "bench", "run", "--wind", "step:10",
                             "--controller", "kw2", "--duration", "600", "--log", str(log),
                             "--json", "--interface", "virtual"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_default)
    plant_ticking(log, proc)
    proc.send_signal(first)
    time.sleep(gap_s)
    proc.send_signal(second)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == (143 if first == signal.SIGTERM else 130), err
    assert "Traceback" not in err
    doc = json.loads(out)
    assert doc["interrupted"] is True and 0 < doc["ticks"] < 60_000
    assert file_status(log).complete


@pytest.mark.parametrize("first, second, gap_s", SIGNAL_PAIRS[:1] + SIGNAL_PAIRS[2:])
def test_two_signals_during_bench_soak_keep_the_summary(tmp_path, first, second, gap_s):
    out = tmp_path / "soak"
    proc = subprocess.Popen([sys.executable, "-m", "bench", "soak", "--hours", "1",
                             "--controller", "kw2", "--interface", "virtual", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_default)
    chunks: list[str] = []
    reader = threading.Thread(target=lambda: chunks.extend(iter(lambda: proc.stderr.read(1), "")),
                              daemon=True)
    reader.start()
    deadline = time.monotonic() + 300
    while (max(map(int, re.findall(r"\| (\d+)/\d+", "".join(chunks))), default=0) == 0
           and time.monotonic() < deadline and proc.poll() is None):
        time.sleep(0.1)  # the soak's progress bar: simulated seconds have passed on the bus
    proc.send_signal(first)
    time.sleep(gap_s)
    proc.send_signal(second)
    proc.wait(180)
    reader.join(10)
    err = "".join(chunks)
    assert proc.returncode == (143 if first == signal.SIGTERM else 130), err
    assert "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True


def strict_json(path: Path) -> dict:
    """JSON without NaN or Infinity (which json.loads accepts by default)."""
    def refuse(constant: str):
        raise AssertionError(f"{path} holds {constant}")
    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.mark.parametrize("argv", [
    ["soak", "--hours", "0.001", "--interface", "virtual"],
    ["main", "--duration", "3"],
])
def test_a_run_too_short_for_energy_writes_strict_json_and_no_warning(argv, tmp_path, capsys):
    """3.6 s of soak or 3 s of the main job: the rlmcmc rotor is still spinning up, E_elec is 0 J
    on the bus and offline; the bus-vs-offline figure is 0, not NaN, and numpy says nothing."""
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        status, stdout, err = run_cli([*argv, "--out", str(out)], capsys)
    assert status == 0, err
    doc = strict_json(out / "summary.json")
    rels = ([doc["energy_rel_diff_vs_offline"]] if "energy_rel_diff_vs_offline" in doc else
            [r["offline_energy_elec_rel_diff"] for k, r in doc["runs"].items() if "(bus)" in k])
    assert rels and all(r == 0.0 for r in rels)
    assert "RuntimeWarning" not in err and "nan" not in stdout.lower()


@pytest.mark.parametrize("verb", ["fleet", "field"])
def test_a_heldout_too_short_to_score_is_refused_up_front(verb, tmp_path, capsys):
    """`--heldout-duration 5` is all spin-up from rest (the shipped rlmcmc draws no current in
    it): refused before any work, one line, exit 2; nothing written."""
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "a.mcap").write_bytes(b"")
    argv = (["fleet", "relearn", str(tmp_path / "logs"), "--out", str(tmp_path / "out"),
             "--heldout-duration", "5"] if verb == "fleet" else
            ["field", "--plant", "tsr_scale=1.15", "--out", str(tmp_path / "out"),
             "--heldout-duration", "5"])
    status, _, err = run_cli(argv, capsys)
    assert status == 2 and len(err.splitlines()) == 1, err
    assert "--heldout-duration must be >= 10 s" in err
    assert not (tmp_path / "out").exists()


def test_a_gain_against_no_energy_is_null_not_a_skip():
    from bench.fleet.fleet_report import percent
    from plant_emulator.ratios import rel_diff

    assert rel_diff(0.0, 0.0) == 0.0 and rel_diff(5.0, 0.0) is None
    assert rel_diff(1.01, 1.0) == pytest.approx(0.01)
    assert percent(None) == "n/a (0 J reference)" and percent(0.0123) == "+1.23%"


def test_push_onto_a_virtual_channel_nobody_hears_is_refused(tmp_path, capsys):
    """`bench push --interface virtual --channel X` with no node of this process on X: it used to
    send "15 of 15 frames" into the void and spend a freshness value."""
    theta = tmp_path / "t.json"
    theta.write_text(json.dumps({"policy": "rbf-paper", "theta": [1.0] * 12, "version": 3}))
    key = tmp_path / "k"
    key.write_bytes(bytes(range(32)))
    key.chmod(0o600)
    before = sorted(p.name for p in tmp_path.iterdir())
    status, out, err = run_cli(["push", "--theta", str(theta), "--interface", "virtual",
                                "--channel", "nobody-listens", "--key-file", str(key)], capsys)
    assert status == 2 and len(err.splitlines()) == 1, err
    assert "none listens on it" in err and out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no freshness file written
