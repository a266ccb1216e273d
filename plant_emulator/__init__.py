"""The turbine plant: parameters, numba kernels, the stepping object, winds, sensor noise.

Numba's on-disk cache keys a kernel on its own file only, so a kernel that inlines a changed
kernel from another file would be loaded stale, and so would a kernel that compiles in a changed
constant of plant_emulator/params.py (the C_p polynomial and its extension). Unless
NUMBA_CACHE_DIR is set, the cache goes to a folder named for a hash of every project module that
defines kernels and of params.py, before numba is imported, under the project's cache folder
:func:`cache_home` ($VAWT_CACHE_DIR, else $XDG_CACHE_HOME/vawt-bench, else ~/.cache/vawt-bench),
which the C node's builds share.
"""

import hashlib
import os
from pathlib import Path


CACHE_ENV = "VAWT_CACHE_DIR"


def cache_home() -> Path:
    """The project's cache folder, the user's, never the checkout's (as pip's and numba's):
    $VAWT_CACHE_DIR, else $XDG_CACHE_HOME/vawt-bench, else ~/.cache/vawt-bench."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache").expanduser()
    return base / "vawt-bench"


def _kernel_cache_dir(root: Path = Path(__file__).resolve().parent.parent) -> str:
    params = root / "plant_emulator" / "params.py"
    digest = hashlib.sha256()
    for pkg in ("plant_emulator", "controller", "learner", "bench"):
        for path in sorted((root / pkg).rglob("*.py")):
            source = path.read_bytes()
            if b"njit" in source or path == params:
                digest.update(source)
    return str(cache_home() / "numba" / digest.hexdigest()[:16])


os.environ.setdefault("NUMBA_CACHE_DIR", _kernel_cache_dir())
