"""Errors shared by every package: a bad spec, file or value a user or a peer supplied, and the
one rule for a path a job will write (:func:`output_problem`)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


class SpecError(ValueError):
    """A user-supplied spec (wind, controller, plant knob, file) is invalid.

    The message is one line that names the offending input and the problem; the CLI prints it
    and exits with status 2.
    """


def _problem(exc: OSError) -> str:
    return (exc.strerror or str(exc)).lower()


def _nearest_existing(path: Path) -> Path:
    while not os.path.lexists(path) and path != path.parent:
        path = path.parent
    return path


def output_problem(path: str | Path, kind: str = "file") -> str | None:
    """Why ``path`` cannot be written as a ``kind`` "file" or "dir" output, or None; creates
    nothing. A file output must not be a directory or another kind of file, and must be writable
    if it exists; a folder output must not be an existing file; the nearest existing ancestor
    (of the file's folder, or of the folder) must be a directory this process can create files
    in (a probe file is created and removed at once)."""
    path = Path(path)
    if kind == "file":
        if path.is_dir():
            return "is a directory"
        if path.exists() and not path.is_file():
            return "not a regular file"
    elif path.exists() and not path.is_dir():
        return "exists and is not a directory"
    folder = _nearest_existing(path if kind == "dir" else path.parent)
    if not folder.is_dir():
        return f"{folder} is not a directory"
    try:
        fd, name = tempfile.mkstemp(prefix=".bench-write-test-", dir=folder)
    except OSError as exc:
        return f"cannot write in {folder} ({_problem(exc)})"
    os.close(fd)
    os.unlink(name)
    if kind == "file" and path.exists():
        try:  # opened for writing and closed at once: the file is not changed
            os.close(os.open(path, os.O_WRONLY | os.O_APPEND))
        except OSError as exc:
            return f"cannot write it ({_problem(exc)})"
    return None
