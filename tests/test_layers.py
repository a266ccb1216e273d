"""Dependencies run one way (docs/architecture.md): dbc -> plant_emulator -> controller -> learner
-> bench. A module imports only its own package and the packages to its left, at module top
level (bench/commands/* may import their job inside run(), so `bench --help` stays fast), and no
two modules import each other, directly or around a cycle.

The checker walks the source with ast (nothing is imported), so it also sees imports that never
run; the last tests show it catching a wrong-way import, a function-level import and a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

LAYERS = ("dbc", "plant_emulator", "controller", "learner", "bench")
RANK = {name: i for i, name in enumerate(LAYERS)}
LAZY_ALLOWED = ("bench/commands/",)  # verbs load their job lazily (start-up time of the CLI)
ROOT = Path(__file__).resolve().parents[1]


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(tree: ast.Module, module: str, is_package: bool):
    """(imported module, line, inside a function) for each project import of one module."""
    in_function = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            in_function.update(id(n) for n in ast.walk(node) if n is not node)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import: resolve against this module's package
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            names = [base]
        else:
            continue
        for name in names:
            if name.split(".")[0] in RANK:
                yield name, node.lineno, id(node) in in_function


def check(root: Path) -> list[str]:
    """Every violation of the layer rules under ``root`` (one line each; empty when clean)."""
    problems: list[str] = []
    modules: dict[str, Path] = {}
    for layer in LAYERS:
        for path in sorted((root / layer).rglob("*.py")):
            modules[_module_name(root, path)] = path
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for module, path in modules.items():
        rel = path.relative_to(root).as_posix()
        tree = ast.parse(path.read_text(), filename=rel)
        for name, line, in_function in _imports(tree, module, path.name == "__init__.py"):
            here, there = module.split(".")[0], name.split(".")[0]
            if RANK[there] > RANK[here]:
                problems.append(f"{rel}:{line}: {here} imports {name} (a layer above it)")
            if in_function and not rel.startswith(LAZY_ALLOWED):
                problems.append(f"{rel}:{line}: imports {name} inside a function")
            if not in_function:
                target = name
                while target and target not in modules:  # `from pkg import module` -> pkg
                    target = target.rpartition(".")[0]
                if target and target != module:
                    graph[module].add(target)
    problems += [f"import cycle: {' -> '.join(c)}" for c in _cycles(graph)]
    return problems


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component) + [min(component)])

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_project_keeps_its_layers():
    assert check(ROOT) == []


MAX_MODULE_LINES = 400  # docs/architecture.md: a module over this holds more than one job


def test_no_module_is_over_400_lines():
    long = {str(path.relative_to(ROOT)): n for layer in LAYERS
            for path in sorted((ROOT / layer).rglob("*.py"))
            if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES}
    assert long == {}, f"split along their jobs (docs/architecture.md): {long}"


@pytest.fixture
def tree(tmp_path):
    """A copy of the five packages' layout with one clean module each."""
    for layer in LAYERS:
        (tmp_path / layer).mkdir()
        (tmp_path / layer / "__init__.py").write_text("")
    (tmp_path / "dbc" / "codec.py").write_text("import math\n")
    (tmp_path / "controller" / "node.py").write_text("from dbc.codec import math\n")
    (tmp_path / "bench" / "commands").mkdir()
    (tmp_path / "bench" / "commands" / "run.py").write_text(
        "def run():\n    from learner import x\n")
    return tmp_path


def test_the_checker_passes_a_clean_tree(tree):
    assert check(tree) == []


def test_a_wrong_way_import_fails(tree):
    (tree / "controller" / "node.py").write_text("from bench.commands import run\n")
    assert check(tree) == ["controller/node.py:1: controller imports bench.commands (a layer above it)"]


def test_a_wrong_way_import_inside_a_function_fails_too(tree):
    (tree / "dbc" / "codec.py").write_text("def f():\n    import plant_emulator.plant\n")
    assert check(tree) == [
        "dbc/codec.py:2: dbc imports plant_emulator.plant (a layer above it)",
        "dbc/codec.py:2: imports plant_emulator.plant inside a function",
    ]


def test_an_import_inside_a_function_fails_outside_the_commands(tree):
    (tree / "learner" / "train.py").write_text("def f():\n    from controller import node\n")
    assert check(tree) == ["learner/train.py:2: imports controller inside a function"]


def test_a_cycle_between_modules_fails(tree):
    (tree / "controller" / "policies.py").write_text("from controller.oracle import y\n")
    (tree / "controller" / "oracle.py").write_text("from controller.policies import x\n")
    assert check(tree) == ["import cycle: controller.oracle -> controller.policies -> "
                           "controller.oracle"]
