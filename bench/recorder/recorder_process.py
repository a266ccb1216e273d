"""The recorder on a bus of its own: :func:`record_bus` (a thread or process opens its own Bus
and Notifier and records until stopped) and ``python -m bench.recorder.recorder_process`` (until SIGINT or
SIGTERM), around bench/recorder/recorder.py's McapRecorder."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import can
import cantools

from bench.recorder.recorder import MIB, RECEIVE_BUFFER_BYTES, McapRecorder, RecorderListener
from bench.recorder.recorder_stats import RecorderStats
from dbc.bus import grow_receive_buffer, refuse_interface
from dbc.errors import SpecError

logger = logging.getLogger(__name__)


def _load_db(db: cantools.database.Database | str | Path) -> cantools.database.Database:
    if isinstance(db, (str, Path)):
        return cantools.database.load_file(str(db))
    return db


def record_bus(
    bus_kwargs: Mapping[str, Any],
    path: str | Path,
    db: cantools.database.Database | str | Path,
    metadata: Mapping[str, Any] | None,
    stop_event,
    ready_event=None,
    **recorder_kwargs,
) -> RecorderStats:
    """Open a Bus of its own (``can.Bus(**bus_kwargs)``) and a Notifier, record until
    ``stop_event`` (threading or multiprocessing Event) is set, finish the file(s), return the stats.

    ``db`` may be a path to the DBC (picklable, for a child process). ``ready_event``, if given, is
    set once frames are being received, so a caller can start its traffic without losing frames.
    ``recorder_kwargs`` go to McapRecorder (chunk_size, compression, rotate_bytes, ...).
    """
    refuse_interface(dict(bus_kwargs).get("interface"))
    db = _load_db(db)
    bus = can.Bus(**dict(bus_kwargs))
    grow_receive_buffer(bus, RECEIVE_BUFFER_BYTES)
    try:
        recorder = McapRecorder(path, db, metadata, **recorder_kwargs)
        listener = RecorderListener(recorder)
        notifier = can.Notifier(bus, [listener], timeout=0.1)
        try:
            if ready_event is not None:
                ready_event.set()
            stop_event.wait()
        finally:
            notifier.stop()  # joins the thread, then listener.stop() -> recorder.close()
            recorder.close()
    finally:
        bus.shutdown()
    if listener.error is not None:
        logger.error("recorder: %d frames lost to errors, first: %s",
                     recorder.stats.write_errors, listener.error)
    return recorder.stats


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.recorder.recorder_process``: record a bus until SIGINT/SIGTERM (the recorder as its own OS
    process on SocketCAN or a real adapter; the ``virtual`` bus is per process and needs threads)."""
    p = argparse.ArgumentParser(prog="python -m bench.recorder.recorder_process", description=main.__doc__)
    p.add_argument("--dbc", required=True)
    p.add_argument("--out", required=True, help="first MCAP file, e.g. out/run.mcap")
    p.add_argument("--interface", help="python-can interface (default: python-can's configuration)")
    p.add_argument("--channel")
    p.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--chunk-size", type=int, default=MIB)
    p.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    p.add_argument("--rotate-bytes", type=int)
    p.add_argument("--rotate-seconds", type=float)
    p.add_argument("--flush-seconds", type=float, default=1.0)
    args = p.parse_args(argv)
    try:
        refuse_interface(args.interface)
    except SpecError as exc:
        p.error(str(exc))
    meta = dict(kv.split("=", 1) for kv in args.meta if "=" in kv)
    bus_kwargs = {k: v for k, v in (("interface", args.interface), ("channel", args.channel)) if v}
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stats = record_bus(bus_kwargs, args.out, args.dbc, meta, stop, chunk_size=args.chunk_size,
                       compression=args.compression, rotate_bytes=args.rotate_bytes,
                       rotate_seconds=args.rotate_seconds, flush_seconds=args.flush_seconds)
    print(json.dumps(stats.as_dict()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
