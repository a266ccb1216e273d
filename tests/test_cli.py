"""The command line: --json keys, plots, and every bad-input path (one line, exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

JSON_KEYS = {"duration_s", "energy_star_J", "energy_aero_J", "energy_elec_J", "efficiency_aero",
             "efficiency_elec", "energy_error_J", "ke_end_J", "max_current_A", "max_voltage_V",
             "max_omega_rad_s", "faults"}


def bench(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_simulate_json_and_plot(tmp_path):
    png = tmp_path / "resp.png"
    out = bench("simulate", "--wind", "step:10", "--controller", "kw2", "--noise", "off",
                "--json", "--plot", str(png))
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout)
    assert JSON_KEYS <= set(metrics)
    assert metrics["efficiency_aero"] == pytest.approx(0.971, abs=0.005)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


BAD = [
    (["--wind", "tornado:3", "--controller", "kw2"], "tornado"),
    (["--wind", "step:10", "--controller", "pid"], "pid"),
    (["--wind", "step:10", "--controller", "kw2", "--duration", "-5"], "duration"),
    (["--wind", "step:10", "--controller", "kw2", "--plant", "stiffness=2"], "stiffness"),
    (["--wind", "step:10", "--controller", "kw2", "--plant", "cp_amp=abc"], "cp_amp"),
    (["--wind", "step:10", "--controller", "rbf:/nonexistent/theta.json"], "theta.json"),
    (["--wind", "file:/nonexistent.csv", "--controller", "kw2"], "nonexistent.csv"),
]


@pytest.mark.parametrize("args,needle", BAD)
def test_bad_input_is_one_line_and_exit_2(cli, args, needle):
    status, out, err = cli("simulate", *args)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert needle in lines[0] and "Traceback" not in err
    assert out == ""


def test_malformed_csv_names_file_and_line(tmp_path):
    csv = tmp_path / "gust.csv"
    csv.write_text("t,u\n0,5\n1,6\n1,7\n")
    out = bench("simulate", "--wind", f"file:{csv}", "--controller", "kw2")
    assert out.returncode == 2
    assert str(csv) in out.stderr and "line 4" in out.stderr


def test_bad_theta_file_is_refused(tmp_path):
    theta = tmp_path / "t.json"
    theta.write_text(json.dumps({"policy": "rbf-paper", "theta": [1, 2, 3], "version": 1}))
    out = bench("simulate", "--wind", "step:10", "--controller", f"rbf:{theta}")
    assert out.returncode == 2 and "12" in out.stderr


def test_every_verb_has_help():
    out = bench("--help")
    assert out.returncode == 0
    for verb in ("simulate", "perf"):
        assert verb in out.stdout
        assert bench(verb, "--help").returncode == 0


WITHOUT = ("import sys\n"
           "for name in sys.argv.pop(1).split(','):\n"
           "    sys.modules[name] = None  # `import name` raises ModuleNotFoundError\n"
           "from bench.cli import main\n"
           "sys.exit(main(sys.argv[1:]))\n")


@pytest.mark.parametrize("blocked, args, extra", [
    ("torch,stable_baselines3,gymnasium", ["train", "--algo", "ddpg", "--episodes", "1"], "rl"),
    ("ray", ["train", "--stage", "1", "--engine", "ray"], "fleet"),
    ("ray", ["fleet", "perf"], "fleet"),
])
def test_a_verb_whose_extra_is_missing_says_which_in_one_line(tmp_path, blocked, args, extra):
    """The base install (`make run`'s) lacks the rl and fleet extras: a verb that needs one says
    which, in one line, exit 2, and writes nothing."""
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-c", WITHOUT, blocked, *args, "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1, proc.stderr
    assert f"needs the {extra} extra" in proc.stderr and f"pip install -e '.[{extra}]'" in \
        proc.stderr
    assert not out.exists() or not any(out.iterdir())
