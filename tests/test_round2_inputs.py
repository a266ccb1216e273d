"""Issue 24's second round, the rules of this file: python-can's own configuration is the user's
input (docs/bus.md), key files readable by others are refused (docs/cli.md), every field of a
DDPG actor file is checked, one chain's R-hat is n/a, progress bars in files stay lines, the C
node builds into the user's cache folder (docs/c-controller.md)."""

from __future__ import annotations

import json

import pytest

from bench.cli import main


def test_one_chain_prints_r_hat_n_a_not_zero(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["train", "--stage", "1", "--iterations", "50", "--chains", "1", "--seed", "3",
                 "--out", str(out), "--duration", "20", "--no-progress"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    diag = json.loads((out / "diagnostics_S1.json").read_text())
    assert diag.get("rhat_max") is None
    assert "R-hat n/a (one chain)" in line and "R-hat max" not in line


def test_r_hat_text_names_a_value_or_why_there_is_none():
    from bench.commands.train import rhat_text

    assert rhat_text({"chains": 2, "rhat_max": 1.0234}) == "R-hat max 1.02"
    assert rhat_text({"chains": 1, "rhat_max": None}) == "R-hat n/a (one chain)"
    assert rhat_text({"chains": 3}) == "R-hat n/a (no chain moved)"


# ---- a DDPG actor file: every field the kernel reads or that describes the net is checked ----

def _actor(tmp_path, **fields):
    from tests.actor_files import random_actor

    path = random_actor(tmp_path / "actor.json")
    doc = json.loads(path.read_text())
    doc.update(fields)
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("fields, needle", [
    ({"hidden_activation": "sigmoid"}, "'hidden_activation' is \"sigmoid\": the actor kernel runs"),
    ({"output_activation": "linear"}, "'output_activation' is \"linear\""),
    ({"inputs": "five"}, "'inputs' is \"five\": it must be \"six\" or \"four\""),
    ({"inputs": 6}, "'inputs' is 6"),
    ({"inputs": "four"}, "'inputs' is \"four\" but obs_scale drops inputs []"),
])
def test_an_actor_field_the_kernel_does_not_run_is_one_line_exit_2(tmp_path, capsys, fields,
                                                                   needle):
    path = _actor(tmp_path, **fields)
    status = main(["simulate", "--wind", "step:8", "--duration", "2",
                   "--controller", f"ddpg:{path}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and needle in err[0], err


def test_actor_fields_that_match_the_kernel_run(tmp_path, capsys):
    from controller.ddpg.actor import DROP_ECHO, OBS_SCALE, SHIPPED_ACTOR, load_actor

    scale = OBS_SCALE.copy()
    scale[list(DROP_ECHO)] = 0.0
    four = _actor(tmp_path, hidden_activation="relu", output_activation="tanh", inputs="four",
                  obs_scale=scale.tolist())
    assert main(["simulate", "--wind", "step:8", "--duration", "2", "--controller",
                 f"ddpg:{four}", "--json"]) == 0
    load_actor(SHIPPED_ACTOR)  # the shipped actor names all three


# ---- a key file other users may read is refused, ssh's rule -------------------------------------

def _verb_args(verb: str, tmp_path) -> list[str]:
    theta = tmp_path / "t.json"
    theta.write_text(json.dumps({"policy": "rbf-paper", "theta": [1.0] * 12, "version": 3}))
    return {"run": ["run", "--wind", "step:9", "--controller", "kw2", "--duration", "1",
                    "--interface", "virtual"],
            "soak": ["soak", "--hours", "0.001", "--controller", "kw2", "--interface", "virtual",
                     "--out", str(tmp_path / "o")],
            "push": ["push", "--theta", str(theta), "--interface", "virtual", "--channel", "k"],
            "field": ["field", "--plant", "tsr_scale=1.1", "--rounds", "1", "--round-minutes",
                      "3", "--out", str(tmp_path / "f")]}[verb]


@pytest.mark.parametrize("how", ["flag", "env"])
@pytest.mark.parametrize("verb", ["run", "soak", "push", "field"])
@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o620])
def test_a_key_file_open_to_others_is_refused_in_one_line(verb, how, mode, tmp_path, capsys,
                                                          monkeypatch):
    from dbc.auth import KEY_ENV

    key = tmp_path / "param.key"
    key.write_bytes(bytes(range(32)))
    key.chmod(mode)
    argv = _verb_args(verb, tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    if how == "flag":
        argv += ["--key-file", str(key)]
    else:
        monkeypatch.setenv(KEY_ENV, str(key))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    others = "readable" if mode & 0o044 else "writable"
    assert err == [f"bench {verb}: error: key file {key} has mode {mode:04o}: {others} by "
                   f"others; chmod 600 {key}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_a_key_file_of_mode_600_or_400_is_accepted(tmp_path):
    from dbc.auth import load_key

    key = tmp_path / "param.key"
    key.write_bytes(bytes(range(32)))
    for mode in (0o600, 0o400):
        key.chmod(mode)
        assert load_key(key).key == bytes(range(32))


# ---- python-can's own configuration is the user's input (docs/bus.md "Which bus") -------------

RUN = ["run", "--wind", "step:9", "--controller", "kw2", "--duration", "1"]


@pytest.fixture
def can_home(tmp_path, monkeypatch):
    """A home of its own with python-can reading only its ~/can.conf and ~/.canrc."""
    import can.util

    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", ["~/can.conf", "~/.canrc"])
    return home


@pytest.mark.parametrize("env, canrc, needle", [
    ({"CAN_INTERFACE": "bogus"}, None,
     "unknown CAN interface 'bogus' in python-can's configuration ($CAN_INTERFACE; python-can "
     "knows: "),
    ({"CAN_CONFIG": '{"interface": "bogus"}'}, None, "'bogus' in python-can's configuration "
                                                     "($CAN_CONFIG;"),
    ({"CAN_CONFIG": "{bad"}, None, "python-can's configuration: $CAN_CONFIG is not JSON"),
    ({"CAN_INTERFACE": "udp_multicast"}, None, "'udp_multicast' is refused"),
    ({}, "[default]\ninterface = nope\n", "'nope' in python-can's configuration ({home}/.canrc;"),
    ({}, "[default]\nbustype = nope\n", "'nope' in python-can's configuration ({home}/.canrc;"),
    ({}, "garbage\n[default]\ninterface = socketcan\n",
     "python-can's configuration file {home}/.canrc: cannot read it (File contains no section "
     "headers."),
    ({}, "[default]\ninterface = virtual\n[default]\n", "{home}/.canrc: cannot read it"),
])
def test_python_can_configuration_errors_are_one_line_exit_2(can_home, monkeypatch, capsys, env,
                                                              canrc, needle):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    if canrc is not None:
        (can_home / ".canrc").write_text(canrc)
    assert main(RUN) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bench run: error: "), err
    assert needle.format(home=can_home) in err[0], err


def test_a_good_python_can_configuration_is_used(can_home, capsys):
    from dbc.bus import resolve_bus

    (can_home / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-canrc\n")
    bus = resolve_bus()
    assert (bus.interface, bus.channel, bus.source) == ("virtual", "from-canrc",
                                                        "python-can config")
    (can_home / ".canrc").write_text("[other]\ninterface = bogus\n")  # no default: not used
    assert resolve_bus().source in ("fallback", "vcan0 present")


def test_bench_run_with_can_interface_bogus_exits_2_in_a_process(tmp_path):
    import os
    import subprocess
    import sys

    env = dict(os.environ, CAN_INTERFACE="bogus", HOME=str(tmp_path))
    done = subprocess.run([sys.executable, "-m", "bench", *RUN], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.count("\n") == 1 and "'bogus'" in done.stderr and "$CAN_INTERFACE" in \
        done.stderr


# ---- progress bars in a file or a pipe are lines, a few (learner/progress.py) -------------------

class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_log_lines_turn_redraws_into_lines_at_most_every_interval():
    import io

    from learner.progress import LogLines

    out, clock = io.StringIO(), _Clock()
    lines = LogLines(out, interval_s=10.0, clock=clock)
    for k in range(120):                      # 120 redraws over 60 s, 2 per second
        clock.t = k * 0.5
        lines.write(f"\rrelearn: {k}/120 " + " " * 3)
    lines.write("\x1b[A")                     # a cursor move of stacked bars: dropped
    lines.write("\rrelearn: 120/120")
    lines.write("\n")
    text = out.getvalue()
    assert "\r" not in text and "\x1b" not in text and text.endswith("relearn: 120/120\n")
    got = text.splitlines()
    assert got[0] == "relearn: 0/120" and len(got) == 6 + 1, got   # at 0, 10, .., 50 s and the end
    lines.write("\rrelearn: 120/120")
    lines.write("\n")
    assert out.getvalue() == text             # the same state is not repeated


def test_a_bar_to_a_terminal_is_tqdms_own(monkeypatch):
    import io

    from learner.progress import progress_bar

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, log = Tty(), io.StringIO()
    with progress_bar(total=3, desc="t", stream=tty) as bar:
        bar.update(3)
    with progress_bar(total=3, desc="l", stream=log) as bar:
        bar.update(3)
    assert "\r" in tty.getvalue() and "\r" not in log.getvalue()
    assert log.getvalue().splitlines()[-1].startswith("l: 100%")


def test_sweep_with_stderr_to_a_file_writes_a_few_lines_and_no_carriage_return(tmp_path):
    import os
    import subprocess
    import sys

    grid = tmp_path / "grid.toml"
    grid.write_text('controllers = ["kw2"]\nwinds = ["step:8"]\nseeds = [1, 2, 3, 4, 5, 6]\n'
                    "duration_s = 5\n")
    err = tmp_path / "stderr.txt"
    with open(err, "w") as f:
        done = subprocess.run([sys.executable, "-m", "bench", "sweep", "--grid", str(grid),
                               "--out", str(tmp_path / "o"), "--workers", "2"], stderr=f,
                              stdout=subprocess.PIPE, timeout=300, env=dict(os.environ))
    assert done.returncode == 0
    text = err.read_text()
    bar = [line for line in text.splitlines() if line.startswith("sweep")]
    assert "\r" not in text and 1 <= len(bar) <= 2 + 300 // 10, text
    assert bar[-1].startswith("sweep: 100%") and "6/6" in bar[-1]


# ---- the C node builds into the user's cache folder, not the checkout ---------------------------

def test_the_cache_folder_is_the_users_and_overridable(monkeypatch, tmp_path):
    from pathlib import Path

    from controller.c.build import ROOT, cache_dir
    from plant_emulator import cache_home

    monkeypatch.delenv("VAWT_CACHE_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "vawt-bench" / "cnode"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_home() == tmp_path / "xdg" / "vawt-bench"
    monkeypatch.setenv("VAWT_CACHE_DIR", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine" / "cnode"
    assert ROOT not in cache_dir().parents and Path(ROOT / ".cache") not in cache_dir().parents


def test_the_c_node_builds_into_vawt_cache_dir(monkeypatch, tmp_path):
    import shutil

    from controller.c.build import ensure_built

    if shutil.which("gcc") is None:
        pytest.skip("no gcc here")
    monkeypatch.setenv("VAWT_CACHE_DIR", str(tmp_path / "cache"))
    build = ensure_built.__wrapped__()          # not the lru_cache of this process's build
    assert build.folder.parent == tmp_path / "cache" / "cnode" and build.node.exists()


def test_an_unwritable_cache_folder_says_so_in_one_line(monkeypatch, tmp_path):
    import shutil

    from controller.c.build import ensure_built

    if shutil.which("gcc") is None:
        pytest.skip("no gcc here")

    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("VAWT_CACHE_DIR", str(blocker / "cache"))  # under a file: no folder
    with pytest.raises(RuntimeError, match="cannot create the cache folder .*VAWT_CACHE_DIR"):
        ensure_built.__wrapped__()


def test_the_guest_finds_the_hosts_c_node_builds(tmp_path, monkeypatch):
    from bench.guest.guest import guest_env
    from controller.c.build import cache_dir

    monkeypatch.setenv("VAWT_CACHE_DIR", str(tmp_path / "c"))
    env = guest_env(tmp_path)
    assert env["VAWT_CACHE_DIR"] == str((tmp_path / "c").resolve())
    assert env["HOME"] == "/root"      # the guest's own home would miss the host's builds
    monkeypatch.setenv("VAWT_CACHE_DIR", env["VAWT_CACHE_DIR"])
    assert cache_dir() == (tmp_path / "c" / "cnode").resolve()
