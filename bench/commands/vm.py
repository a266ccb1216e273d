"""`bench vm -- COMMAND...`: run COMMAND inside a qemu guest whose Debian kernel has SocketCAN.

For hosts whose kernel has no CAN (containers, CI runners): the guest has vcan0 and vcan1 up, the
host's file system read-only (writes go to a throw-away overlay), the repository as the working
directory and the project's venv first on PATH; COMMAND's output streams to stdout and its exit
status is bench vm's. A guest still running at --timeout is killed: exit status 124.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.commands.common import Output, after_dashes, check_outputs, wait_seconds
from bench.guest import guest
from dbc.errors import SpecError
from plant_emulator.params import mem_total_mb

EXAMPLE = "bench vm -- .venv/bin/python -m pytest -m vcan tests/vcan -q"


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register `bench vm`."""
    parser = subparsers.add_parser(
        "vm", help="run a command inside a qemu guest with real SocketCAN (vcan0, vcan1)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"example: {EXAMPLE}",
    )
    parser.add_argument("--timeout", type=wait_seconds, default=guest.DEFAULT_TIMEOUT_S, metavar="S",
                        help="kill the guest after S seconds, boot included (default %(default)g)")
    parser.add_argument("--mem", type=int, default=guest.DEFAULT_MEM_MB, metavar="M",
                        help="guest memory in MiB (default %(default)d)")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="writable host folder, mounted at the same path in the guest "
                             "($BENCH_VM_OUT); default: a temporary one")
    parser.add_argument("--prewarm", action="append", default=[], metavar="CMD",
                        help="run CMD on the host first with the guest's numba cache settings, "
                             "so @njit(cache=True) kernels load in the guest without compiling "
                             "(repeatable)")
    parser.add_argument("command", nargs=argparse.REMAINDER, metavar="-- COMMAND...",
                        help="the command to run as root in the repository")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check the arguments, then boot the guest."""
    command = after_dashes(args.command)
    if not command:
        raise SpecError(f"give the command to run after --, e.g. {EXAMPLE}")
    if args.mem < 256:
        raise SpecError(f"--mem is in MiB and needs at least 256, not {args.mem}")
    total = mem_total_mb()
    if args.mem > total:
        raise SpecError(f"--mem {args.mem} MiB is more than this host has ({total:.0f} MiB "
                        "MemTotal)")
    if args.out is not None:  # a file, a read-only folder: one line before any guest is built
        check_outputs([Output("--out", args.out, "dir")])
    try:
        return guest.run(command, timeout_s=args.timeout, mem_mb=args.mem, out_dir=args.out,
                         prewarm_commands=args.prewarm)
    except guest.GuestUnavailable as exc:
        guest.say(f"error: {exc}")
        return 1
