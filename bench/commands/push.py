"""`bench push`: a theta file to a running controller as an authenticated parameter block.

The block (ParamHeader, ParamFresh, ParamData segments, ParamAuth; docs/bus.md) carries an
HMAC-SHA256 tag made with the key of --key-file (or $BENCH_PARAM_KEY_FILE) and a freshness value
that only increases, so a recorded push cannot be replayed. The bus is resolved like `bench run`
(dbc/bus.py); python-can's `virtual` bus reaches only nodes of one process, so a separate
`bench push` is for SocketCAN or a real adapter. Prints one line (or --json one object); exit 1
when a frame could not be sent or --version-check saw no confirmation.
"""

from __future__ import annotations

import argparse
import sys

from bench.commands.common import print_metrics, wait_seconds
from bench.commands.options import KEY_FILE_HELP, add_bus_args, add_key_file_arg


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("push", help="send a theta file to a running controller",
                                   description=__doc__)
    parser.add_argument("--theta", required=True, metavar="FILE.json",
                        help='theta file {"policy", "theta", "version"}; version 1 .. 65535, '
                             "above the one the controller runs")
    add_bus_args(parser, "python-can interface (socketcan, pcan, kvaser, slcan, ...)")
    add_key_file_arg(parser, KEY_FILE_HELP + "; none: the block goes unauthenticated")
    parser.add_argument("--version-check", action="store_true",
                        help="wait for CtrlStatus to report the pushed ParamVersion")
    parser.add_argument("--wait", type=wait_seconds, default=2.0, metavar="S",
                        help="--version-check: wall seconds to wait (default 2)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bench.push import check_bus, load_block, push, succeeded, summary_line
    from dbc.auth import KEY_ENV, key_file_from, load_key, pushed_file
    from dbc.bus import resolve_bus

    load_block(args.theta)  # bad input: one line, exit 2, before the bus is touched
    key_file = key_file_from(args.key_file)
    key = load_key(key_file) if key_file else None
    bus = resolve_bus(args.interface, args.channel)
    check_bus(bus, channel_given=bool(args.channel))
    if key is not None:
        pushed_file(key).read()  # a bad .pushed file: its one line comes before any notice
    if key is None:
        sys.stderr.write(f"bench push: no key (--key-file or {KEY_ENV}): the block goes "
                         "unauthenticated; a controller with a key rejects it (bad_tag)\n")
    if bus.interface == "virtual":
        sys.stderr.write("bench push: the 'virtual' bus reaches only nodes of this process\n")
    result = push(args.theta, bus, None, args.version_check, args.wait, key=key)
    if args.json:
        print_metrics(result, True)
    else:
        print(summary_line(result))
    return 0 if succeeded(result) else 1
