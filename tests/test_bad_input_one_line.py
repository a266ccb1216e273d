"""Bad input, second round (docs/cli.md "Bad input"): numbers that overflow, checks before
notices and bars, the verb's name on every argparse error; each one line, exit status 2, no
traceback, nothing written. The verbs run in this process (tests.conftest.run_cli)."""

from __future__ import annotations

import json
import os

import can
import pytest

from controller.policies import THETA_S0
from tests.conftest import run_cli

BIG = "1" + "0" * 400  # an integer of 401 digits: beyond any float

THETA = json.dumps({"policy": "rbf-paper", "theta": list(THETA_S0), "version": 1})


def one_line(argv: list[str], capsys) -> str:
    status, out, err = run_cli(argv, capsys)
    assert status == 2 and len(err.splitlines()) == 1, (status, err)
    assert "Traceback" not in err
    return err


SIM = ["simulate", "--wind", "step:8", "--duration", "1", "--controller"]


@pytest.mark.parametrize("argv, needle", [
    (SIM + ["mpc:horizon=1e308"], "more than 2000 DP stages"),
    (SIM + [f"mpc:stage={BIG}"], "stage must be within 1 .. 1000"),
    (["run", "--interface", "virtual", "--wind", "step:8", "--controller", "kw2", "--duration",
      "1", "--lockstep-timeout", "1e308"], "argument --lockstep-timeout: must be at most 86400 s"),
    (["push", "--theta", "{tmp}/t.json", "--wait", "1e308"], "argument --wait: must be at most"),
    (["vm", "--timeout", "1e308", "--", "true"], "argument --timeout: must be at most"),
    (["relearn", "--log", "{tmp}/x.mcap", "--theta", "rlmcmc", "--out", "{tmp}/o.json",
      "--window", "1e308"], "--window 1e+308 s needs about"),
    (["field", "--plant", "tsr_scale=1.1", "--out", "{tmp}/f", "--round-minutes", "1e308"],
     "argument --round-minutes: a run of 1e+308 min needs more memory"),
    (["fleet", "make", "--turbines", "1", "--out", "{tmp}/f", "--minutes", "1e308"],
     "argument --minutes: a run of 1e+308 min needs more memory"),
    (["soak", "--hours", "1e-9", "--out", "{tmp}/s"], "--hours 1e-09 is shorter than one control"),
    (["perf", "--bogus"], "bench perf: error: unrecognized arguments: --bogus"),
    (["fleet", "make", "--turbines", "1", "--out", "{tmp}/f", "--bogus"],
     "bench fleet make: error: unrecognized arguments: --bogus"),
])
def test_overflowing_and_misplaced_input_is_one_line(argv, needle, tmp_path, capsys):
    (tmp_path / "t.json").write_text(THETA)
    err = one_line([a.format(tmp=tmp_path) for a in argv], capsys)
    assert needle in err, err
    assert " inf" not in err and "seconds" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.json"]


def test_a_bad_pushed_file_is_one_line_before_the_bus_notice(tmp_path, capsys):
    """`bench push` with a bad `<key file>.pushed`: its line, not the virtual-bus notice first."""
    (tmp_path / "t.json").write_text(THETA)
    key = tmp_path / "param.key"
    key.write_bytes(os.urandom(32))
    os.chmod(key, 0o600)
    (tmp_path / "param.key.pushed").write_text("{not json")
    with can.Bus(interface="virtual", channel="g1-push-listener"):  # someone listens
        err = one_line(["push", "--theta", str(tmp_path / "t.json"), "--interface", "virtual",
                        "--channel", "g1-push-listener", "--key-file", str(key)], capsys)
    assert "freshness file" in err and "param.key.pushed" in err
    assert (tmp_path / "param.key.pushed").read_text() == "{not json"
