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
