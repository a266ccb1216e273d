"""``python -m controller.c.figures``: the C node's measured figures of docs/c-controller.md, as one
JSON object: execution times of one control step over 1e6 steps (the harness's ``--wcet``) and
the worst stack depth of the node's entry points from gcc's ``-fcallgraph-info=su`` call graphs.

Stack: each function's frame as gcc reports it (``static`` or ``dynamic,bounded`` bytes), summed
along the deepest call path. Calls through the node's three function pointers are followed to the
targets the core gives them (the theta check) or counted as the host's (send, freshness store:
not part of the core, listed under ``external``); so are the C library's functions (exp,
nearbyint, memcpy, memset), whose frames gcc does not know.
"""

from __future__ import annotations

import json
import re
import subprocess
from functools import lru_cache

from controller.c.build import Build, ensure_built
from controller.thetas import load_theta, shipped_theta_path
from dbc.database import POLICY_IDS

WCET_STEPS = 1_000_000
# (name, entry function, functions left out): the control step alone, one frame in (a parameter
# block's last frame is the deepest), the frames of a tick without the parameter block, the cycle
ENTRY_POINTS = (("vawt_ctl_step", "vawt_ctl_step", ()),
                ("vawt_node_rx", "vawt_node_rx", ()),
                ("vawt_node_rx without parameter blocks", "vawt_node_rx",
                 ("vawt_param_header", "vawt_param_fresh", "vawt_param_data", "vawt_param_auth")),
                ("vawt_node_cycle", "vawt_node_cycle", ()))
# indirect calls of the core and the function each one reaches (vawt_node.c gives the theta check)
INDIRECT = {"vawt_param.c:finish": ("theta_check",)}
NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^\\"]+)\\n[^\\"]*(?:\\n(\d+) bytes)?')
EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')


def wcet(build: Build, args: list[str], steps: int = WCET_STEPS) -> dict:
    """The harness's execution times of ``steps`` control steps with policy ``args``."""
    done = subprocess.run([str(build.harness), *args, "--wcet", str(steps)], capture_output=True,
                          text=True, check=True)
    return json.loads(done.stdout)


def rlmcmc_args() -> list[str]:
    """The harness arguments of the shipped theta (what c:rlmcmc runs)."""
    theta, doc = load_theta(shipped_theta_path())
    return ["--policy", "rbf", "--policy-id", str(POLICY_IDS["rlmcmc"]), "--version",
            str(doc["version"]), "--theta", ",".join(repr(float(v)) for v in theta)]


def call_graph(build: Build) -> tuple[dict[str, int], dict[str, set[str]]]:
    """Frame sizes [bytes] by function and the calls between functions, from every .ci file."""
    frames: dict[str, int] = {}
    calls: dict[str, set[str]] = {}
    for ci in sorted(build.folder.glob("*.ci")):
        text = ci.read_text()
        names = {}
        for title, name, size in NODE.findall(text):
            names[title] = name
            if size:
                frames[name] = int(size)
        for source, target in EDGE.findall(text):
            calls.setdefault(names.get(source, source), set()).add(names.get(target, target))
    for source, targets in INDIRECT.items():
        calls.setdefault(source.split(":")[1], set()).update(targets)
    return frames, calls


def worst_stack(build: Build, entry: str, leave_out: tuple[str, ...] = ()) -> dict:
    """The deepest call path from ``entry`` that calls none of ``leave_out``: {bytes, path,
    external (functions reached that have no frame of their own here)}."""
    frames, calls = call_graph(build)
    calls = {fn: {c for c in callees if c not in leave_out} for fn, callees in calls.items()}

    @lru_cache(maxsize=None)
    def deepest(fn: str) -> tuple[int, tuple[str, ...]]:
        best: tuple[int, tuple[str, ...]] = (0, ())
        for callee in sorted(calls.get(fn, ())):
            if callee != fn:
                best = max(best, deepest(callee))
        return frames.get(fn, 0) + best[0], (fn,) + best[1]

    total, path = deepest(entry)
    reached, todo = set(), [entry]
    while todo:
        fn = todo.pop()
        if fn not in reached:
            reached.add(fn)
            todo.extend(calls.get(fn, ()))
    return {"bytes": total, "path": list(path),
            "external": sorted(fn for fn in reached if fn not in frames)}


def figures() -> dict:
    build = ensure_built()
    return {"wcet": {"kw2": wcet(build, ["--policy", "kw2"]), "rlmcmc": wcet(build, rlmcmc_args())},
            "stack": {name: worst_stack(build, entry, leave_out)
                      for name, entry, leave_out in ENTRY_POINTS}}


def main() -> int:
    print(json.dumps(figures(), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
