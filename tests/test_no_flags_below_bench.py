"""Lower layers name no command-line flag: an error of dbc, plant_emulator, controller or learner
names the setting (its field, in backquotes: "`window_s` must be >= 10 s"), and the CLI writes
the flag the user typed instead (bench.commands.common.with_flags, applied by bench/cli.py)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from bench.commands.common import FLAGS, with_flags

ROOT = Path(__file__).resolve().parents[1]
LOWER = ("dbc", "plant_emulator", "controller", "learner")
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z-]*")
COMMAND = re.compile(r"`bench [^`]*`")  # a command to run, in backquotes, may carry its flags
# the controller's start-up notice (not an error; docs/bus.md quotes it): where the key comes from
NOTICES = {("controller/node.py", "controller: no parameter key (--key-file or ")}


def _strings(path: Path):
    """(line, text) of the string constants of a module but its docstrings."""
    tree = ast.parse(path.read_text())
    docs = {id(node.body[0].value) for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and node.body and isinstance(node.body[0], ast.Expr)
            and isinstance(node.body[0].value, ast.Constant)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            yield node.lineno, node.value


def test_lower_layers_name_no_flag_in_their_messages():
    found = []
    for package in LOWER:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for line, text in _strings(path):
                if re.fullmatch(r"--[a-z][a-z-]*", text) or (rel, text) in NOTICES:
                    continue  # one argv token of a program the module runs (gcc, the C node)
                if FLAG.search(COMMAND.sub("", text)):
                    found.append(f"{rel}:{line}: {text[:80]!r}")
    assert not found, "\n".join(found)


def test_the_cli_writes_each_field_as_its_flag():
    assert with_flags("`window_s` must be >= 10 s") == "--window must be >= 10 s"
    assert with_flags("`plant` only with `twin` nominal (the twin 'x')") == \
        "--plant only with --twin nominal (the twin 'x')"
    assert with_flags("run `bench vcan up` or pass `interface` virtual") == \
        "run `bench vcan up` or pass --interface virtual"
    assert all(flag.startswith("--") for flag in FLAGS.values())
