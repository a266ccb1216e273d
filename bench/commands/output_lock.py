"""One writer per output: an exclusive, advisory lock (flock) on each path a verb writes, held
for the verb's run, so a second process writing the same output is refused in one line
(SpecError) instead of both corrupting it. The lock files live in the user's runtime folder
(XDG_RUNTIME_DIR, else the temp folder), named for the hash of the resolved path, never beside
the output; the kernel drops a lock when its process ends, however it ends."""

from __future__ import annotations

import fcntl
import hashlib
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from dbc.errors import SpecError


def lock_folder() -> Path:
    """Where the lock files are: one folder per user, mode 700."""
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return Path(base) / f"vawt-bench-locks-{os.getuid()}"


def _lock_file(path: Path) -> Path:
    digest = hashlib.sha256(os.fsencode(path.resolve())).hexdigest()[:32]
    return lock_folder() / f"{digest}.lock"


@contextmanager
def locked(option: str, path: str | Path) -> Iterator[None]:
    """Hold the lock of ``path`` for the block; SpecError naming ``option`` and the holder's pid
    when another process holds it."""
    file = _lock_file(Path(path))
    file.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    fd = os.open(file, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise SpecError(f"{option} {path}: another bench process (pid {holder}) is writing "
                            "it; wait for it to finish") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        os.close(fd)
