"""Bad input, second round (docs/cli.md "Bad input"): files and paths that used to end in a
traceback. A path component over 255 bytes in any path option, a dangling symlink as an output,
a TWIN file nested 100 000 deep or with a 400-digit number, an MCAP log damaged in the middle,
`bench vm --out` onto a file or an unwritable folder and `--mem` beyond the host: one line on
stderr, exit status 2, nothing written."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from bench.cli import main as bench_main
from controller.policies import THETA_S0
from dbc.errors import SpecError
from dbc.mcap_reader import read_decoded
from tests.conftest import run_cli

LONG = "a" * 300  # one path component over the 255 bytes of every Linux file system
THETA = json.dumps({"policy": "rbf-paper", "theta": list(THETA_S0), "version": 1})
SIM = ["simulate", "--wind", "step:8", "--controller", "kw2", "--duration", "1"]
RUN = ["run", "--interface", "virtual", "--wind", "step:8", "--controller", "kw2",
       "--duration", "1"]


def refused(argv: list[str], capsys, tmp: Path) -> str:
    before = sorted(p.name for p in tmp.iterdir())
    status, out, err = run_cli(argv, capsys)
    assert status == 2 and len(err.splitlines()) == 1, (status, err)
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp.iterdir()) == before
    return err


@pytest.mark.parametrize("argv", [
    SIM + ["--plot", "{tmp}/{long}.png"],
    SIM + ["--plot", "{tmp}/{long}/x.png"],
    RUN + ["--log", "{tmp}/{long}.mcap"],
    ["main", "--out", "{tmp}/{long}"],
    ["relearn", "--log", "{tmp}/{long}.mcap", "--theta", "rlmcmc", "--out", "{tmp}/o.json"],
    ["relearn", "--log", "{tmp}/x.mcap", "--theta", "{tmp}/{long}.json", "--out", "{tmp}/o.json"],
    ["simulate", "--wind", "file:{tmp}/{long}.csv", "--controller", "kw2"],
    ["vm", "--out", "{tmp}/{long}", "--", "true"],
])
def test_a_path_component_over_255_bytes_is_one_line(argv, tmp_path, capsys):
    err = refused([a.format(tmp=tmp_path, long=LONG) for a in argv], capsys, tmp_path)
    assert "too long" in err, err


def test_a_dangling_symlink_as_output_is_refused_before_any_node(tmp_path, capsys):
    (tmp_path / "log.mcap").symlink_to(tmp_path / "nowhere" / "x.mcap")
    err = refused(RUN + ["--log", str(tmp_path / "log.mcap")], capsys, tmp_path)
    assert "a symbolic link to" in err and "which does not exist" in err
    assert "nodes run" not in err


KNOBS = ("inertia", "friction", "cp_amp", "tsr_scale")


@pytest.mark.parametrize("text, needle", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    (json.dumps({"format": "vawt-twin", "version": 1, "knobs": {
        k: {"value": 1.0, "se": 0.01} for k in KNOBS}}).replace("0.01", "1" + "0" * 400, 1),
     "needs a finite value"),
])
def test_a_twin_file_nested_deep_or_with_a_huge_number_is_one_line(text, needle, tmp_path,
                                                                   capsys):
    twin = tmp_path / "t.twin.json"
    twin.write_text(text)
    err = refused(["simulate", "--wind", "step:8", "--duration", "1", "--controller",
                   f"kw2:twin={twin}"], capsys, tmp_path)
    assert needle in err and str(twin) in err


@pytest.fixture(scope="module")
def damaged_log(tmp_path_factory) -> Path:
    """A 20 s log with 400 bytes of its second chunk changed (its CRC no longer matches)."""
    from mcap.reader import make_reader

    folder = tmp_path_factory.mktemp("damaged")
    good = folder / "good.mcap"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert bench_main(["run", "--interface", "virtual", "--wind", "step:8", "--controller",
                           "kw2", "--duration", "20", "--log", str(good)]) == 0
    with good.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 2
    data = bytearray(good.read_bytes())
    start = chunks[1].chunk_start_offset + 200
    data[start:start + 400] = bytes(b ^ 0x5A for b in data[start:start + 400])
    bad = folder / "turbine" / "log.mcap"
    bad.parent.mkdir()
    bad.write_bytes(bytes(data))
    return bad


def test_a_log_damaged_in_the_middle_is_one_line_naming_it(damaged_log, tmp_path, capsys):
    err = refused(["relearn", "--log", str(damaged_log), "--theta", "rlmcmc", "--out",
                   str(tmp_path / "o.json"), "--twin", "nominal", "--window", "10",
                   "--iterations", "50", "--chains", "1", "--no-progress"], capsys, tmp_path)
    assert f"log {damaged_log}: damaged" in err
    with pytest.raises(SpecError, match="damaged"):  # the reader every verb uses
        read_decoded(damaged_log, "PlantMeasA")


def test_fleet_relearn_skips_a_turbine_with_a_damaged_log_in_one_line(damaged_log, tmp_path,
                                                                     capsys):
    status, out, err = run_cli(["fleet", "relearn", str(damaged_log.parent), "--out",
                                str(tmp_path / "f"), "--window", "10", "--iterations", "50",
                                "--chains", "1", "--no-progress", "--heldout-duration", "10"],
                               capsys)
    assert status == 1 and "Traceback" not in err  # every turbine skipped: exit 1 (docs/cli.md)
    skipped = [line for line in out.splitlines() if "skipped (" in line]
    assert len(skipped) == 1 and f"log {damaged_log}: damaged" in skipped[0]


@pytest.mark.parametrize("argv, needle", [
    (["vm", "--out", "{tmp}/file.txt", "--", "true"], "exists and is not a directory"),
    (["vm", "--out", "/proc/self/x", "--", "true"], "cannot write in /proc/self"),
    (["vm", "--mem", "99999999", "--", "true"], "more than this host has"),
])
def test_bench_vm_checks_out_and_mem_before_building_a_guest(argv, needle, tmp_path, capsys):
    (tmp_path / "file.txt").write_text("a file\n")
    err = refused([a.format(tmp=tmp_path) for a in argv], capsys, tmp_path)
    assert needle in err and "downloading" not in err
