"""Bad input on the command line never costs data, never shows a traceback, never passes as a
result: one table per verb, each row exit status 2, exactly one line on stderr naming the input,
and nothing written (the output folder does not exist afterwards, every input is unchanged byte
for byte). Then the bus probe, SIGTERM, and the noise that must stay off stderr.

The verbs run in this process (bench.cli.main); every row fails before any work starts, so the
tables take a few seconds. The SIGTERM and ArviZ tests run `bench` as a subprocess.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from controller.policies import THETA_S0
from tests.conftest import run_cli

THETA = json.dumps({"policy": "rbf-paper", "theta": list(THETA_S0), "version": 0})


bench = run_cli  # (status, stdout, stderr) of bench ARGV in this process


def snapshot(root: Path) -> dict[str, str]:
    """Every path under root with its content's digest (folders: "dir")."""
    return {str(p.relative_to(root)): ("dir" if p.is_dir() else
                                       hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(root.rglob("*"))}


@pytest.fixture
def files(tmp_path) -> dict[str, str]:
    """Inputs and obstacles: a plain file, folders named like outputs, theta files, a log."""
    (tmp_path / "file.txt").write_text("a plain file\n")
    (tmp_path / "dir.png").mkdir()
    (tmp_path / "dir.mcap").mkdir()
    (tmp_path / "theta.json").write_text(THETA)
    (tmp_path / "theta.mcap").write_text(THETA)
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "log.mcap").write_bytes(b"\x89MCAP0\r\n" + os.urandom(200_000))
    (tmp_path / "trained").mkdir()
    (tmp_path / "trained" / "theta_S1.json").write_text(THETA)
    names = {p.name.replace(".", "_"): str(p) for p in tmp_path.iterdir()}
    return dict(names, tmp=str(tmp_path), out=str(tmp_path / "out"))


def check_refused(verb: str, argv: list[str], needle: str, files: dict, capsys) -> None:
    root = Path(files["tmp"])
    before = snapshot(root)
    status, out, err = bench([verb, *[a.format(**files) for a in argv]], capsys)
    lines = err.splitlines()
    assert status == 2, err
    assert len(lines) == 1 and lines[0].startswith(f"bench {verb}: error:"), err
    assert needle.format(**files) in lines[0], err
    assert "Traceback" not in err and out == ""
    assert snapshot(root) == before       # nothing written, nothing changed, nothing left behind
    assert not Path(files["out"]).exists()


SIM = ["--wind", "step:10", "--controller", "kw2", "--duration", "1"]


@pytest.mark.parametrize("args, needle", [
    (["--duration", "1e9"], "duration 1e+09 s needs"),
    (["--seed", "-1"], "--seed"),
    (["--seed", "4294967296"], "--seed"),
    (["--plot", "/proc/x.png"], "--plot /proc/x.png: cannot write in /proc"),
    (["--plot", "/proc/missing/x.png"], "cannot write in /proc"),
    (["--plot", "{dir_png}"], "is a directory"),
    (["--plot", "{tmp}"], "no extension"),
    (["--plot", "{tmp}/x.foo"], "unknown extension '.foo'"),
    (["--plot", "{file_txt}/x.png"], "is not a directory"),
    (["--plot", "{out}/x.png", "--wind", "gale:3"], "gale"),
])
def test_simulate(args, needle, files, capsys):
    check_refused("simulate", SIM + args, needle, files, capsys)


RUN = SIM + ["--interface", "virtual"]


@pytest.mark.parametrize("args, needle", [
    (["--duration", "1e9"], "duration 1e+09 s needs"),
    (["--seed", "-1"], "--seed"),
    (["--log", "/proc/x.mcap"], "--log /proc/x.mcap: cannot write in /proc"),
    (["--log", "/proc/missing/x.mcap"], "cannot write in /proc"),
    (["--log", "{dir_mcap}"], "is a directory"),
    (["--log", "{tmp}/x.txt"], "unknown extension '.txt'"),
    (["--log", "{theta_mcap}", "--controller", "rbf:{theta_mcap}"], "is also an input"),
    (["--log", "{out}/x.mcap", "--controller", "kw3"], "kw3"),
    (["--interface", "slcan", "--channel", "/dev/nonexistent"],
     "cannot open CAN bus slcan:/dev/nonexistent"),
    (["--interface", "socketcan", "--channel", "vcanmissing9"],
     "cannot open CAN bus socketcan:vcanmissing9"),
])
def test_run(args, needle, files, capsys):
    check_refused("run", RUN + args, needle, files, capsys)


SOAK = ["--hours", "0.001", "--wind", "step:10", "--controller", "kw2", "--interface",
        "virtual", "--out", "{out}"]


@pytest.mark.parametrize("args, needle", [
    (["--seed", "-1"], "--seed"),
    (["--hours", "1e9"], "--hours 1e+09 needs"),
    (["--wind", "gale:3"], "gale"),
    (["--out", "{file_txt}"], "exists and is not a directory"),
    (["--out", "/proc/x"], "cannot write in /proc"),
    (["--controller", "rbf:{theta_json}", "--out", "{theta_json}"], "is also an input"),
    (["--interface", "socketcan", "--channel", "vcanmissing9"], "cannot open CAN bus"),
])
def test_soak(args, needle, files, capsys):
    check_refused("soak", SOAK + args, needle, files, capsys)


MAIN = ["--out", "{out}", "--duration", "1"]


@pytest.mark.parametrize("args, needle", [
    (["--seed", "-1"], "--seed"),
    (["--duration", "0"], "--duration"),
    (["--duration", "1e9"], "duration 1e+09 s needs"),
    (["--wind", "gale:3"], "gale"),
    (["--out", "{file_txt}"], "exists and is not a directory"),
    (["--out", "/proc/x"], "cannot write in /proc"),
])
def test_main(args, needle, files, capsys):
    check_refused("main", MAIN + args, needle, files, capsys)


TRAIN = ["--stage", "1", "--out", "{out}", "--iterations", "50", "--chains", "1", "--duration",
         "1", "--no-progress"]


@pytest.mark.parametrize("args, needle", [
    (["--iterations", "99999999999"], "--iterations 99999999999 with --chains 1 needs"),
    (["--q", "-1"], "--q must be a finite number > 0"),
    (["--step", "inf"], "--step must be a finite number > 0"),
    (["--chains", "0"], "--chains"),
    (["--seed", "-1"], "--seed"),
    (["--processes", "0"], "--processes"),
    (["--duration", "0"], "--duration"),
    (["--duration", "1e9"], "duration 1e+09 s needs"),
    (["--wind", "gale:3"], "gale"),
    (["--wind", "dryden:seed=3"], "reserved for evaluation"),
    (["--init", "{bad_json}"], "not JSON"),
    (["--out", "{file_txt}"], "exists and is not a directory"),
    (["--out", "/proc/x"], "cannot write in /proc"),
    (["--out", "{trained}", "--init", "{trained}/theta_S1.json"], "is also an input"),
])
def test_train(args, needle, files, capsys):
    check_refused("train", TRAIN + args, needle, files, capsys)


REPRODUCE = ["--out", "{out}", "--quick", "--no-progress"]


@pytest.mark.parametrize("args, needle", [
    (["--extra", "x={tmp}/missing.json"], "missing.json"),
    (["--extra", "x={bad_json}"], "not JSON"),
    (["--extra", "S1={theta_json}"], "is taken"),
    (["--extra", "x"], "expected NAME=THETA.json"),
    (["--thetas", "{tmp}/missing"], "not a directory"),
    (["--processes", "0"], "--processes"),
    (["--out", "{file_txt}"], "exists and is not a directory"),
    (["--out", "/proc/x"], "cannot write in /proc"),
])
def test_reproduce(args, needle, files, capsys):
    check_refused("reproduce", REPRODUCE + args, needle, files, capsys)


RELEARN = ["--log", "{log_mcap}", "--theta", "rlmcmc", "--out", "{out}/new.json", "--window",
           "20", "--no-progress"]


@pytest.mark.parametrize("args, needle", [
    (["--out", "{log_mcap}"], "--out {log_mcap}: is also an input"),    # the 1.77 MB log
    (["--report", "{log_mcap}"], "--report {log_mcap}: is also an input"),
    (["--theta", "{theta_json}", "--out", "{theta_json}"], "is also an input"),
    (["--out", "{tmp}/x.json", "--report", "{tmp}/x.json"], "the same path as --out"),
    (["--q", "-1"], "--q must be a finite number > 0"),                  # train's rule
    (["--seed", "-1"], "--seed"),
    (["--processes", "0"], "--processes"),
    (["--out", "/proc/x.json"], "cannot write in /proc"),
])
def test_relearn(args, needle, files, capsys):
    check_refused("relearn", RELEARN + args, needle, files, capsys)


def test_relative_and_dotted_paths_are_the_same_input(files, capsys, monkeypatch):
    monkeypatch.chdir(files["tmp"])
    check_refused("relearn", ["--log", "log.mcap", "--theta", "rlmcmc", "--out",
                              "trained/../log.mcap"], "is also an input", files, capsys)


def test_the_files_a_spec_reads_are_inputs_no_output_may_overwrite():
    from bench.commands.common import spec_files

    assert spec_files("file:w.csv", "rbf:t.json", "kw2:twin=twin.json", "kw2", "dryden:seed=1",
                      None) == ["w.csv", "t.json", "twin.json"]


def test_a_missing_output_folder_is_fine_and_the_check_creates_nothing(tmp_path):
    """A folder that does not exist yet is created by the verb when it writes (bench run --log
    out/run.mcap on a fresh clone); checking it creates nothing."""
    from bench.commands.common import PLOT_SUFFIXES, Output, check_outputs

    check_outputs([Output("--plot", tmp_path / "new" / "folder" / "x.png", suffixes=PLOT_SUFFIXES),
                   Output("--out", tmp_path / "other" / "dir", "dir", writes=("a.json",))])
    assert list(tmp_path.iterdir()) == []


# ---- the bus: opened once here before any node starts ------------------------------------------

def _children() -> set[int]:
    me = str(os.getpid())
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[1] == me:
            kids.add(int(stat.parent.name))
    return kids


def _no_kernel_can() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return exc.errno == errno.EAFNOSUPPORT
    return False


@pytest.mark.skipif(not _no_kernel_can(), reason="this kernel has CAN")
def test_socketcan_without_kernel_can_is_one_line_and_starts_no_node(files, capsys):
    before = _children()
    check_refused("run", RUN + ["--interface", "socketcan", "--channel", "vcan0"],
                  "cannot open CAN bus socketcan:vcan0: address family not supported (no kernel "
                  "CAN here; try `bench vm -- ...` or leave --interface out)", files, capsys)
    assert _children() <= before


def test_a_node_process_that_cannot_start_leaves_no_process_behind(tmp_path):
    """Past the probe (called here without it): the child answers ERROR, the supervisor kills
    every process it started and raises the child's one line."""
    from bench.orchestration.processes import ProcessSupervisor
    from bench.orchestration.spec import BenchSpec
    from dbc.bus import BusConfig
    from dbc.errors import SpecError

    before = _children()
    sup = ProcessSupervisor(BenchSpec("step:10", "kw2", 1.0), BusConfig(
        "socketcan", "vcanmissing9", "arguments"), str(tmp_path / "x.mcap"), {})
    with pytest.raises(SpecError, match="cannot open CAN bus socketcan:vcanmissing9"):
        sup.run([])
    assert all(proc.poll() is not None for _, proc in sup.procs)
    assert _children() <= before


def test_a_plant_that_fails_on_bad_input_mid_run_is_one_error_line_and_leaves_no_log(
        tmp_path, capsys, monkeypatch):
    """A SpecError inside the plant node (e.g. figures that are not finite) reaches the command
    line as its one error line, exit 2, not as a traceback; the new log's folder goes again."""
    from dbc.errors import SpecError
    from plant_emulator.node import PlantNode

    def fail(self):
        raise SpecError("numerical failure: energy_elec_J is nan")

    monkeypatch.setattr(PlantNode, "result", fail)
    status, out, err = bench(["run", *RUN, "--log", str(tmp_path / "new" / "x.mcap")], capsys)
    assert status == 2 and out == "", err
    assert err.splitlines()[-1] == "bench run: error: numerical failure: energy_elec_J is nan"
    assert "Traceback" not in err and not (tmp_path / "new").exists()


# ---- SIGTERM: as Ctrl-C, exit status 143 -------------------------------------------------------

def test_sigterm_finishes_the_log_and_prints_the_metrics(tmp_path, plant_ticking):
    from dbc.mcap_reader import file_status

    log = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "bench", "run", "--wind", "step:10",
                             "--controller", "kw2", "--duration", "600", "--log", str(log),
                             "--json", "--interface", "virtual"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    plant_ticking(log, proc)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    doc = json.loads(out)
    assert doc["interrupted"] is True and 0 < doc["ticks"] < 60_000
    assert doc["log"] == [str(log)] and file_status(log).complete
    assert "Traceback" not in err


# ---- noise: ArviZ stays quiet, a log cut short is said on the console ---------------------------

def test_diagnostics_of_one_chain_print_no_arviz_warnings(tmp_path):
    """`bench train --chains 1` printed ArviZ's "Shape validation failed" line, and once a day its
    FutureWarning on import (forced here with a fresh cache folder); neither reaches stderr."""
    import matplotlib

    code = ("import numpy as np; from learner.mh.mh import Chain; "
            "from learner.mh.diagnostics import chain_diagnostics; n = 60; "
            "c = Chain(np.ones((n + 1, 12)), np.zeros(n + 1), np.zeros(n), np.zeros(n, bool), "
            "np.ones(n)); d = chain_diagnostics([c]); print(d['chains'], d['rhat_max'])")
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"),
               MPLCONFIGDIR=matplotlib.get_configdir())
    res = subprocess.run([sys.executable, "-W", "default", "-c", code], capture_output=True,
                         text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["1", "None"]
    assert (tmp_path / "cache" / "arviz").is_dir()   # ArviZ did look for its daily warning
    assert res.stderr == "", res.stderr               # ... and none of its noise reached stderr


@pytest.fixture(scope="module")
def cut_log(tmp_path_factory) -> Path:
    """A 60 s lockstep log on the virtual bus, cut short (a recorder killed mid-run). Chunks end
    every second of wall time, so what survives the cut depends on the machine's speed: the
    relearning below asks for one 10 s window of it only."""
    from bench.orchestration.runner import run_bench
    from bench.orchestration.spec import BenchSpec
    from dbc.bus import resolve_bus

    folder = tmp_path_factory.mktemp("cut")
    whole = folder / "whole.mcap"
    run_bench(BenchSpec("dryden:seed=1000", "kw2", 60.0), resolve_bus("virtual"), log=str(whole))
    data = whole.read_bytes()
    cut = folder / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    return cut


def test_relearn_on_a_log_cut_short_says_so_on_the_console(cut_log, tmp_path, capsys):
    status, _, err = bench(["relearn", "--log", str(cut_log), "--theta", "rlmcmc", "--out",
                            str(tmp_path / "new.json"), "--window", "10", "--iterations", "50",
                            "--chains", "1", "--no-progress", "--max-windows", "1"], capsys)
    assert status == 0, err
    lines = [line for line in err.splitlines() if line.startswith("bench relearn:")]
    assert "cut short" in lines[0] and str(cut_log) in lines[0], err
    # the other line: the twin that 42 s of log cannot pin (learner.relearn.relearn._unpinned)
    assert len(lines) == 2 and lines[1].startswith("bench relearn: warning: twin: above 1% SE"), err
    report = json.loads((tmp_path / "new.report" / "report.json").read_text())
    assert report["runs"][0]["complete"] is False
