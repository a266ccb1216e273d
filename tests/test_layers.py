"""Dependencies run one way (docs/architecture.md): dbc -> plant_emulator -> controller -> learner
-> bench. A module imports only its own package and the packages to its left, at module top
level (bench/commands/* may import their job inside run(), so `bench --help` stays fast), and no
two modules import each other, directly or around a cycle.

The checker walks the source with ast (nothing is imported), so it also sees imports that never
run; the last tests show it catching a wrong-way import, a function-level import and a cycle.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from plant_emulator import _kernel_cache_dir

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


# ---- rooms by job (docs/architecture.md): a job of several modules is a subpackage ------------

MAX_TOP_MODULES = 12
VERB_ROOM = "bench/commands"  # one module per verb (VERBS), however many verbs there are
# The one family left at a layer's top: the README promises `dbc.mcap_reader` to log readers.
PROMISED_FAMILIES = {("dbc", "mcap")}


def room_problems(root: Path) -> list[str]:
    """Packages with more than MAX_TOP_MODULES modules at their top level, and prefix families
    (``soak.py``, ``soak_faults.py``) at the top level of a layer (one line each)."""
    problems = []
    for layer in LAYERS:
        for init in sorted((root / layer).rglob("__init__.py")):
            package = init.parent
            rel = package.relative_to(root).as_posix()
            modules = sorted(p.stem for p in package.glob("*.py") if not p.stem.startswith("__"))
            if len(modules) > MAX_TOP_MODULES and rel != VERB_ROOM:
                problems.append(f"{rel}/ holds {len(modules)} modules at its top level")
            if rel != layer:
                continue
            families: dict[str, list[str]] = {}
            for stem in modules:
                families.setdefault(stem.split("_")[0], []).append(stem)
            problems += [f"{rel}/: {', '.join(f + '.py' for f in family)} share a prefix "
                         "outside a room of their own"
                         for prefix, family in sorted(families.items())
                         if len(family) > 1 and (layer, prefix) not in PROMISED_FAMILIES]
    return problems


def test_packages_are_rooms_by_job():
    assert room_problems(ROOT) == []


def test_a_prefix_family_at_a_layer_top_fails(tree):
    for stem in ("soak", "soak_report"):
        (tree / "bench" / f"{stem}.py").write_text("")
    (tree / "bench" / "soak_faults").mkdir()  # a folder without __init__.py is no room
    assert room_problems(tree) == ["bench/: soak.py, soak_report.py share a prefix outside a "
                                   "room of their own"]


def test_a_crowded_package_fails(tree):
    room = tree / "learner" / "twin"
    room.mkdir()
    (room / "__init__.py").write_text("")
    for i in range(MAX_TOP_MODULES + 1):
        (room / f"m{i}.py").write_text("")
    assert room_problems(tree) == [f"learner/twin/ holds {MAX_TOP_MODULES + 1} modules at its "
                                   "top level"]


# ---- the module map of docs/architecture.md names what exists ---------------------------------

CODE = re.compile(r"`([^`]+)`")
DOTTED = re.compile(r"\b(?:%s)(?:\.\w+)+" % "|".join(LAYERS))
PATH = re.compile(r"^[\w./-]+(?:\.(?:py|dbc|json|md)|/)$")


def map_problems(root: Path, doc: str) -> list[str]:
    """Backticked module paths (from the repo, from a layer package, or a bare name somewhere in
    the layers) and dotted names (dbc.node.Node) of ``doc`` that do not exist under ``root``."""
    problems = []
    names = {p.name for layer in LAYERS for p in (root / layer).rglob("*")}
    for code in dict.fromkeys(CODE.findall(doc)):
        if PATH.match(code) and "<" not in code:
            bare = "/" not in code.rstrip("/")
            here = [root / code] + [root / layer / code for layer in LAYERS]
            if not any(p.exists() for p in here) and not (bare and code.rstrip("/") in names):
                problems.append(f"`{code}`: no such file or folder")
        for dotted in DOTTED.findall(code):
            if not _resolves(root, dotted):
                problems.append(f"`{dotted}`: no such module or name")
    return problems


def _resolves(root: Path, dotted: str) -> bool:
    """A module path, or a module path and then names defined at its top level (ast, no import)."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        base = root.joinpath(*parts[:i])
        path = base / "__init__.py" if base.is_dir() else base.with_suffix(".py")
        if path.exists():
            rest = parts[i:]
            if not rest:
                return True
            tree = ast.parse(path.read_text())
            defined = {n.name for n in tree.body
                       if isinstance(n, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))}
            defined |= {t.id for n in tree.body if isinstance(n, ast.Assign)
                        for t in n.targets if isinstance(t, ast.Name)}
            defined |= {a.asname or a.name for n in tree.body if isinstance(n, ast.ImportFrom)
                        for a in n.names}
            return rest[0] in defined
    return False


def test_the_architecture_map_names_what_exists():
    doc = (ROOT / "docs" / "architecture.md").read_text()
    assert map_problems(ROOT, doc) == []


def test_the_map_check_finds_a_moved_module(tree):
    (tree / "learner" / "sim").mkdir()
    (tree / "learner" / "sim" / "__init__.py").write_text("")
    (tree / "learner" / "sim" / "simulator.py").write_text("class Scenario:\n    pass\n")
    doc = ("`learner/sim/simulator.py`, `sim/simulator.py`, `learner.sim.simulator.Scenario`, "
           "`learner/simulator.py`, `learner.simulator.Scenario`, `learner.sim.simulator.Run`")
    assert map_problems(tree, doc) == [
        "`learner/simulator.py`: no such file or folder",
        "`learner.simulator.Scenario`: no such module or name",
        "`learner.sim.simulator.Run`: no such module or name",
    ]


# ---- numba's cache key follows kernels into rooms (plant_emulator/__init__.py) ----------------

def test_the_kernel_cache_key_follows_kernels_into_subpackages(tree):
    room = tree / "controller" / "planning"
    room.mkdir()
    (room / "__init__.py").write_text("")
    (room / "mpc_kernel.py").write_text("from numba import njit\n")
    before = _kernel_cache_dir(tree)
    (room / "mpc_kernel.py").write_text("from numba import njit\n# changed\n")
    changed = _kernel_cache_dir(tree)
    assert changed != before
    (room / "notes.py").write_text("# no kernel here\n")
    assert _kernel_cache_dir(tree) == changed  # a module without kernels changes nothing
