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
import sys

from bench.commands.common import after_dashes
from bench.guest import guest
from bench.guest.vcan import GUEST_SUGGESTION, bring_up, run_tests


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


def up(args: argparse.Namespace) -> int:
    """`bench vcan up`: one line per interface brought up, or one line why not."""
    problem = guest.kernel_can_problem()
    if problem is not None:
        return _fail(f"{problem}; {GUEST_SUGGESTION}")
    if os.geteuid() != 0:
        return _fail("creating vcan interfaces needs root (sudo bench vcan up)")
    for channel in args.channels:
        error = bring_up(channel)
        if error is not None:
            return _fail(error)
        print(f"{channel} up")
    return 0


def test(args: argparse.Namespace) -> int:
    """`bench vcan test`: pytest's exit status, wherever the tests could run (bench/guest/vcan.py)."""
    return run_tests(after_dashes(args.pytest_args))
