"""Bad input, second round: every numeric option of every verb of `bench --help` that parses
as it is given, walked with 1e308, -1e308, nan, inf and a 400-digit integer: exit status 2,
exactly one line on stderr naming the option, no traceback (docs/cli.md "Bad input"). In this
process (tests.conftest.run_cli); every case fails before work starts."""

from __future__ import annotations

import argparse

import pytest

from bench.cli import build_parser
from tests.conftest import run_cli

VALUES = ["1e308", "-1e308", "nan", "inf", "1" + "0" * 400]
# a minimal valid command line per verb, the numeric option added to it ({tmp}: a fresh folder)
BASE = {
    "simulate": ["--wind", "step:8", "--controller", "kw2"],
    "run": ["--interface", "virtual", "--wind", "step:8", "--controller", "kw2",
            "--duration", "1"],
    "push": ["--theta", "{tmp}/theta.json"],
    "main": ["--out", "{tmp}/m"],
    "vm": ["--", "true"],
}


def numeric_options() -> list[tuple[str, str]]:
    """(verb, option) of every option with a type (a number) of the verbs in BASE."""
    found = []

    def walk(parser: argparse.ArgumentParser, prefix: list[str]) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, prefix + [name])
            elif action.option_strings and action.type is not None and action.dest != "out":
                found.append((" ".join(prefix), action.option_strings[-1]))

    walk(build_parser(), [])
    return [(verb, option) for verb, option in found if verb in BASE]


def test_the_walk_covers_every_verb_it_has_a_command_line_for():
    verbs = {verb for verb, _ in numeric_options()}
    assert verbs <= set(BASE) and len(numeric_options()) >= 10


@pytest.mark.parametrize("verb, option", numeric_options())
def test_every_numeric_option_refuses_overflowing_values_in_one_line(verb, option, tmp_path,
                                                                     capsys):
    (tmp_path / "theta.json").write_text('{"policy": "rbf-paper", "theta": [1, 1, 1, 1, 1, 1, '
                                         '0, 0, 0, 0, 0, 0], "version": 1}')
    base = [a.format(tmp=tmp_path) for a in BASE[verb]]
    cut = base.index("--") if "--" in base else len(base)
    for value in VALUES:
        argv = verb.split() + base[:cut] + [option, value] + base[cut:]
        status, out, err = run_cli(argv, capsys)
        lines = err.splitlines()
        assert status == 2 and len(lines) == 1, (argv[:6], value[:12], status, err[-300:])
        assert "Traceback" not in err and option.lstrip("-") in lines[0], (value[:12], err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["theta.json"]
