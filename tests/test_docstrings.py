"""Module docstrings state contracts (docs/architecture.md): every module of the five packages
has a docstring of at most 15 lines saying what it holds, its units and the errors it raises;
history, decisions and measured figures live in docs/ ("Decisions" sections).

The modules are found by walking the package folders, subpackages included, and read with ast
(nothing is imported); the last test shows the checker catching a long and a missing docstring.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGES = ("dbc", "plant_emulator", "controller", "learner", "bench")
MAX_DOCSTRING_LINES = 15  # issue 23: about 10 lines for a module, never over 15
ROOT = Path(__file__).resolve().parents[1]


def modules(root: Path) -> list[Path]:
    """Every .py file under the packages' folders (not in caches or hidden folders)."""
    return sorted(path for package in PACKAGES for path in (root / package).rglob("*.py")
                  if not any(part.startswith((".", "__pycache__"))
                             for part in path.relative_to(root).parts))


def docstring_problems(root: Path) -> dict[str, str]:
    """module path -> what is wrong with its docstring (missing, or how many lines)."""
    problems = {}
    for path in modules(root):
        doc = ast.get_docstring(ast.parse(path.read_text(), str(path)))
        name = str(path.relative_to(root))
        if not doc or not doc.strip():
            problems[name] = "no module docstring"
        elif (n := len(doc.strip().splitlines())) > MAX_DOCSTRING_LINES:
            problems[name] = f"{n} lines"
    return problems


def test_the_walk_finds_the_packages_and_their_subpackages():
    found = {str(path.relative_to(ROOT)) for path in modules(ROOT)}
    assert {f"{package}/__init__.py" for package in PACKAGES} <= found
    assert any("/" in name.split("/", 1)[1] for name in found)  # e.g. bench/commands/run.py


def test_every_module_has_a_docstring_of_at_most_15_lines():
    assert docstring_problems(ROOT) == {}, (
        "state the contract (what, units, errors) in at most "
        f"{MAX_DOCSTRING_LINES} lines; move history, decisions and figures to docs/")


def test_the_checker_catches_a_long_and_a_missing_docstring(tmp_path):
    (tmp_path / "bench" / "sub").mkdir(parents=True)
    for package in PACKAGES:
        (tmp_path / package).mkdir(exist_ok=True)
        (tmp_path / package / "__init__.py").write_text('"""A package."""\n')
    long_doc = "\n".join(f"line {i}" for i in range(MAX_DOCSTRING_LINES + 1))
    (tmp_path / "bench" / "sub" / "long.py").write_text(f'"""{long_doc}"""\n')
    (tmp_path / "learner" / "bare.py").write_text("X = 1\n")
    ok_doc = "\n".join(f"line {i}" for i in range(MAX_DOCSTRING_LINES))
    (tmp_path / "dbc" / "ok.py").write_text(f'"""{ok_doc}\n"""\n')
    assert docstring_problems(tmp_path) == {
        "bench/sub/long.py": f"{MAX_DOCSTRING_LINES + 1} lines",
        "learner/bare.py": "no module docstring",
    }
