"""Build the C controller node with gcc at first use (docs/c-controller.md); nothing to run by hand.

:func:`ensure_built` returns the :class:`Build` (the program's path) for the optimised or, with
``sanitize``, the ASan + UBSan build, making it first if needed: ``gen/vawt.h`` and
``gen/vawt.c`` by ``cantools generate_c_source`` of dbc/vawt.dbc (:func:`codec_command`; never
edited, never committed), ``gen/vawt_calib.h`` by ``python -m controller.c.calib`` (the Python
controller's numbers), then gcc. Each build lives in the user's cache folder, :func:`cache_dir`
(``cnode/`` of :func:`plant_emulator.cache_home`: $VAWT_CACHE_DIR, else $XDG_CACHE_HOME/vawt-bench,
never the checkout, which may be read-only or an installed package), in a folder named for a hash
of its inputs (:func:`input_hash`), so a stale build is never used; it is made in a temporary
folder and renamed into place. A failed gcc or calibration raises RuntimeError with
its output. docs/c-controller.md "Build"."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cantools

from dbc.database import DBC_PATH
from plant_emulator import CACHE_ENV, cache_home

SRC = Path(__file__).resolve().parent
ROOT = SRC.parents[1]
# the core (portable C99, no heap), then the POSIX host support
CORE = ("vawt_ctl.c", "vawt_e2e.c", "vawt_sha256.c", "vawt_param.c", "vawt_node.c")
HOST = ("vawt_host.c",)
PROGRAMS = {"node": "main_socketcan.c", "harness": "harness.c"}
# the Python modules the calibration header is written from
CALIB_INPUTS = ("controller/estimator.py", "controller/policies.py", "controller/node.py",
                "plant_emulator/params.py", "dbc/codec.py", "dbc/paramblock.py", "dbc/auth.py",
                "dbc/database.py", "dbc/protocol.py")
WARNINGS = ("-Wall", "-Wextra", "-Werror", "-pedantic")
# -ffp-contract=off: no fused multiply-adds, so the arithmetic is the Python controller's
CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fstack-usage", "-fcallgraph-info=su",
          *WARNINGS)
SANITIZE = ("-std=c99", "-O1", "-g", "-fno-omit-frame-pointer", "-ffp-contract=off",
            "-fsanitize=address,undefined", "-fno-sanitize-recover=all", *WARNINGS)


@dataclass(frozen=True)
class Build:
    """One finished build: its folder, programs and object files."""

    folder: Path

    @property
    def node(self) -> Path:
        return self.folder / "node"

    @property
    def harness(self) -> Path:
        return self.folder / "harness"

    @property
    def objects(self) -> list[Path]:
        return sorted(self.folder.glob("*.o"))

    @property
    def codec(self) -> list[Path]:
        """The generated codec, gen/vawt.h and gen/vawt.c."""
        return [self.folder / "gen" / "vawt.h", self.folder / "gen" / "vawt.c"]


def cache_dir() -> Path:
    """Where the builds live: ``cnode/`` in the project's cache folder (read at each call)."""
    return cache_home() / "cnode"


def codec_command(out_dir: Path) -> list[str]:
    """The cantools command that generates the codec into ``out_dir``."""
    return [sys.executable, "-m", "cantools", "generate_c_source",
            "-o", str(out_dir), str(DBC_PATH)]


def _gcc_version() -> str:
    return subprocess.run(["gcc", "--version"], capture_output=True, text=True,
                          check=True).stdout.splitlines()[0]


def input_hash(flags: tuple[str, ...]) -> str:
    """A hash of everything a build depends on."""
    h = hashlib.sha256()
    files = sorted(SRC.glob("*.[ch]")) + [SRC / "calib.py", SRC / "build.py", DBC_PATH]
    files += [ROOT / rel for rel in CALIB_INPUTS]
    for path in files:
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    h.update(f"{cantools.__version__}\0{_gcc_version()}\0{' '.join(flags)}".encode())
    return h.hexdigest()[:16]


def _run(argv: list[str], cwd: Path) -> None:
    done = subprocess.run(argv, cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"C node build failed: {' '.join(argv)}\n{done.stdout}{done.stderr}")


def _generate(gen: Path) -> None:
    """The generated codec and calibration header into ``gen``."""
    gen.mkdir()
    _run(codec_command(gen), gen)
    env_path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    done = subprocess.run([sys.executable, "-m", "controller.c.calib", str(gen / "vawt_calib.h")],
                          cwd=ROOT, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=env_path))
    if done.returncode != 0:
        raise RuntimeError(f"C node calibration failed:\n{done.stderr}")


def _compile(folder: Path, flags: tuple[str, ...], gen_from: Path | None) -> None:
    """Generate (or copy from ``gen_from``, a build of the same sources) and compile."""
    gen = folder / "gen"
    if gen_from is None:
        _generate(gen)
    else:
        shutil.copytree(gen_from, gen)
    sources = [gen / "vawt.c"] + [SRC / name for name in CORE + HOST + tuple(PROGRAMS.values())]
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:  # one gcc per core
        list(pool.map(lambda source: _run(["gcc", *flags, "-I", str(SRC), "-I", str(gen), "-c",
                                           str(source), "-o", f"{source.stem}.o"], folder),
                      sources))
    common = ["vawt.o"] + [f"{Path(n).stem}.o" for n in CORE + HOST]
    for program, main in PROGRAMS.items():
        _run(["gcc", *flags, "-o", program, f"{Path(main).stem}.o", *common, "-lm"], folder)


@lru_cache(maxsize=2)
def ensure_built(sanitize: bool = False) -> Build:
    """The build for these sources (made now if there is none): plain, or with
    AddressSanitizer and UndefinedBehaviorSanitizer."""
    flags = SANITIZE if sanitize else CFLAGS
    cache = cache_dir()
    folder = cache / f"{'san' if sanitize else 'opt'}-{input_hash(flags)}"
    if (folder / "harness").exists():
        return Build(folder)
    gen_from = ensure_built().folder / "gen" if sanitize else None  # the same generated files
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RuntimeError(f"C node build: cannot create the cache folder {cache} "
                           f"({exc.strerror or exc}; set ${CACHE_ENV})") from None
    tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=cache))
    try:
        _compile(tmp, flags, gen_from)
        try:
            tmp.rename(folder)
        except OSError:  # another process finished the same build first
            if not (folder / "harness").exists():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for old in cache.glob(f"{folder.name.split('-')[0]}-*"):  # builds of older sources
        if old != folder:
            shutil.rmtree(old, ignore_errors=True)
    return Build(folder)


def main() -> int:
    """``python -m controller.c.build``: build (if needed) and print the build folder."""
    print(ensure_built().folder)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
