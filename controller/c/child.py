"""``python -m controller.c.child``: the controller node process of a ``c:`` controller spec.

It speaks the first half of the pipe protocol of bench/orchestration/protocol.py: it reads the
configuration line, checks the spec (``c:kw2``, ``c:rlmcmc``, ``c:rbf:THETA.json``, the theta
file by :func:`controller.thetas.load_theta`) and the key file with its freshness state
(:func:`dbc.auth.controller_auth`), builds the C node if needed (:mod:`controller.c.build`), and
then replaces itself by the C program (``os.execv``), which answers READY, runs and writes the
REPORT line. Bad input is ``ERROR <line>`` and exit status 1, as with the Python node. So the
controller process on the bus is the C node itself, with no Python left in it.
"""

from __future__ import annotations

import json
import os
import sys

from controller.c.build import ensure_built
from controller.specs import c_inner_spec
from controller.thetas import load_theta, shipped_theta_path
from dbc.auth import controller_auth
from dbc.database import POLICY_IDS
from dbc.errors import SpecError
from dbc.protocol import ERROR, STOP


def node_arguments(spec: str, channel: str, key_file: str | None) -> list[str]:
    """The C node's arguments for controller ``spec`` on SocketCAN ``channel``."""
    inner = c_inner_spec(spec)
    args = ["--channel", channel]
    if inner.name != "kw2":
        path = shipped_theta_path() if inner.name == "rlmcmc" else inner.spec[len("rbf:"):]
        theta, doc = load_theta(path)
        name = "rlmcmc" if inner.name == "rlmcmc" else doc["policy"]
        args += ["--policy", "rbf", "--policy-id", str(POLICY_IDS[name]),
                 "--version", str(doc["version"]), "--theta", ",".join(repr(float(v))
                                                                       for v in theta)]
    else:
        args += ["--policy", "kw2"]
    if key_file:
        auth = controller_auth(key_file)
        args += ["--key-file", str(auth.key.path), "--highest", str(auth.store.highest)]
    return args


def read_line() -> str:
    """The configuration line, read without buffering ahead (the C node reads stdin next)."""
    chunks = []
    while (byte := os.read(0, 1)) and byte != b"\n":
        chunks.append(byte)
    return b"".join(chunks).decode()


def main() -> int:
    first = read_line()
    if first.strip() in ("", STOP):  # stopped before it was configured
        return 0
    conf = json.loads(first)
    try:
        if conf["bus"]["interface"] != "socketcan":
            raise SpecError(f"controller '{conf['spec']['controller']}' (the C node) runs on "
                            f"SocketCAN only, not on {conf['bus']['interface']}")
        args = node_arguments(conf["spec"]["controller"], conf["bus"]["channel"],
                              conf["spec"].get("key_file"))
        program = ensure_built().node
    except SpecError as exc:
        return _error(str(exc))
    except (OSError, RuntimeError) as exc:  # no gcc, a failed compile, an unwritable cache
        return _error(f"the C node cannot be built: {str(exc).strip().splitlines()[0]}")
    try:
        os.execv(program, [str(program), *args])  # replaces this process: no return
    except OSError as exc:
        return _error(f"the C node cannot start: {exc}")


def _error(line: str) -> int:
    """The one ERROR line the supervisor turns into bench's one-line error (exit status 2)."""
    sys.stdout.write(f"{ERROR}{line}\n")
    sys.stdout.flush()
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
