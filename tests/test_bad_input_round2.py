"""Bad input, second round (docs/cli.md "Bad input"): two processes never corrupt one output,
and a resumed sweep never reads a table it cannot parse as its own."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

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
