"""The bench's progress bars (tqdm), made in this one place so that logs stay readable.

:func:`progress_bar` makes every bar of the bench (learner's and bench's alike) on stderr. On a
terminal it is tqdm's own bar, redrawn in place. Anywhere else (a file, a pipe, a CI log) it
writes through :class:`LogLines`: whole lines ending in a newline, no carriage return and no
cursor move, at most one every :data:`LOG_INTERVAL_S` seconds and the bar's last state when it
closes. docs/cli.md "Output streams"."""

from __future__ import annotations

import re
import sys
import threading
import time
from collections.abc import Callable, Iterable
from typing import TextIO

from tqdm import tqdm

LOG_INTERVAL_S = 10.0   # wall seconds between two lines of a bar in a file or a pipe
_CURSOR = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")  # tqdm's cursor moves between stacked bars


class LogLines:
    """A file for tqdm that turns its redraws into lines: each ``\\r``-started redraw replaces
    the pending state, which is written as a line when LOG_INTERVAL_S have passed since the last
    line, and at the bar's end (its ``\\n``). A state equal to the last line is not repeated."""

    def __init__(self, stream: TextIO, interval_s: float = LOG_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic):
        self.stream, self.interval_s, self.clock = stream, interval_s, clock
        self.encoding = getattr(stream, "encoding", "utf-8")
        self._pending = ""
        self._written = ""
        self._last_t: float | None = None
        self._lock = threading.Lock()

    def write(self, text: str) -> int:
        with self._lock:
            for part in re.split(r"([\r\n])", _CURSOR.sub("", text)):
                if part == "\n":
                    self._emit()
                elif part != "\r" and part.strip():
                    self._pending = part.rstrip()
            if self._pending and (self._last_t is None
                                  or self.clock() - self._last_t >= self.interval_s):
                self._emit()
        return len(text)

    def _emit(self) -> None:
        if self._pending and self._pending != self._written:
            self.stream.write(self._pending + "\n")
            self.stream.flush()
            self._written, self._last_t = self._pending, self.clock()
        self._pending = ""

    def flush(self) -> None:
        self.stream.flush()


def is_terminal(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def progress_bar(iterable: Iterable | None = None, *, total: float | None = None,
                 desc: str | None = None, unit: str = "it", disable: bool = False,
                 stream: TextIO | None = None, **kwargs) -> tqdm:
    """A tqdm bar on ``stream`` (default stderr): tqdm's own on a terminal (``dynamic_ncols``,
    the caller's ``mininterval``), else lines through :class:`LogLines` (ASCII, every
    LOG_INTERVAL_S at most, no stacking positions)."""
    stream = sys.stderr if stream is None else stream
    if disable:
        return tqdm(iterable, total=total, desc=desc, unit=unit, disable=True)
    if is_terminal(stream):
        kwargs.setdefault("dynamic_ncols", True)
        return tqdm(iterable, total=total, desc=desc, unit=unit, file=stream, **kwargs)
    kwargs.pop("dynamic_ncols", None)
    kwargs.update(mininterval=LOG_INTERVAL_S, ascii=True, position=0, ncols=None)
    return tqdm(iterable, total=total, desc=desc, unit=unit, file=LogLines(stream), **kwargs)
