"""`bench vcan up|test`: the virtual SocketCAN buses the bench and its vcan tests use.

`bench vcan up [CHANNEL...]` (root) creates and brings up vcan0 (or the CHANNELs) on this host's
kernel; a kernel without CAN gets one line saying so, pointing at `bench vm`.
`bench vcan test [-- PYTEST-ARGS...]` runs the tests marked `vcan` where SocketCAN is: on the host
when vcan0 works there, else inside the qemu guest of `bench vm`, else on the host where each is
reported as skipped with the reason.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
from collections.abc import Sequence

from bench import guest
from bench.commands.common import after_dashes

VCAN_TESTS = "tests/vcan"
GUEST_SUGGESTION = ("run SocketCAN work in a qemu guest instead: bench vm -- COMMAND "
                    "(or bench vcan test)")
# The numba kernels the vcan tests' `bench simulate` and `bench run` processes load (plant,
# estimator, policies): compiled on the host with the guest's numba settings first, so the guest
# loads them from the cache instead of compiling them under TCG. stdout is dropped (one metrics
# object each), stderr is kept.
PREWARM_RUNS = (
    "simulate --wind dryden:seed=1 --controller kw2 --duration 1 --json",
    "run --interface virtual --wind dryden:seed=1 --controller kw2 --duration 1 --json",
)


def prewarm_commands() -> list[str]:
    """`bench vm --prewarm` commands (shell lines) for the vcan tests."""
    python = shlex.quote(sys.executable)
    return [shlex.join(["sh", "-c", f"{python} -m bench {args} >/dev/null"])
            for args in PREWARM_RUNS]


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register `bench vcan up` and `bench vcan test`."""
    parser = subparsers.add_parser("vcan", help="create vcan buses; run the SocketCAN tests",
                                   description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    up_parser = actions.add_parser("up", help="create and bring up vcan interfaces (root)")
    up_parser.add_argument("channels", nargs="*", default=["vcan0"], metavar="CHANNEL",
                           help="interfaces to create (default vcan0)")
    up_parser.set_defaults(func=up)
    test_parser = actions.add_parser("test", help="run the vcan tests on the host or in the guest")
    test_parser.add_argument("pytest_args", nargs=argparse.REMAINDER, metavar="-- PYTEST-ARGS",
                             help="passed to pytest (after --)")
    test_parser.set_defaults(func=test)


def _fail(message: str) -> int:
    sys.stderr.write(f"bench vcan: {message}\n")
    return 1


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


def _bring_up(channel: str) -> str | None:
    """Create ``channel`` if absent and set it up; the error line, or None."""
    if not os.path.exists(f"/sys/class/net/{channel}"):
        subprocess.run(["modprobe", "vcan"], capture_output=True)  # may be built in
        added = _ip("link", "add", "dev", channel, "type", "vcan")
        if added.returncode != 0:
            return f"cannot create {channel} ({added.stderr.strip()}); {GUEST_SUGGESTION}"
    raised = _ip("link", "set", "up", channel)
    if raised.returncode != 0:
        return f"cannot bring {channel} up: {raised.stderr.strip()}"
    return None


def up(args: argparse.Namespace) -> int:
    """`bench vcan up`: one line per interface brought up, or one line why not."""
    problem = guest.kernel_can_problem()
    if problem is not None:
        return _fail(f"{problem}; {GUEST_SUGGESTION}")
    if os.geteuid() != 0:
        return _fail("creating vcan interfaces needs root (sudo bench vcan up)")
    for channel in args.channels:
        error = _bring_up(channel)
        if error is not None:
            return _fail(error)
        print(f"{channel} up")
    return 0


def _pytest(args: Sequence[str]) -> list[str]:
    # --confcutdir: only tests/vcan/conftest.py, not the numba-heavy fixtures of tests/conftest.py
    # (importing numba alone takes about a minute under qemu TCG).
    return [sys.executable, "-m", "pytest", "--confcutdir", VCAN_TESTS, "-m", "vcan", VCAN_TESTS,
            *args]


def test(args: argparse.Namespace) -> int:
    """`bench vcan test`: pytest's exit status, wherever the tests could run."""
    extra = after_dashes(args.pytest_args)
    problem = guest.socketcan_problem("vcan0")
    if problem is None:
        return subprocess.run(_pytest(extra), cwd=guest.REPO).returncode
    sys.stderr.write(f"bench vcan: host SocketCAN unusable ({problem}); using the qemu guest\n")
    try:
        return guest.run(_pytest(extra), prewarm_commands=prewarm_commands())
    except guest.GuestUnavailable as exc:
        sys.stderr.write(f"bench vcan: no guest either ({exc}); the vcan tests will skip\n")
        return subprocess.run(_pytest(extra), cwd=guest.REPO).returncode
