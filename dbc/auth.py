"""Authentication of the parameter block (docs/bus.md, "Parameter block"): the shared key, the
HMAC-SHA256 tag and the freshness value that only increases.

:func:`load_key` reads a key file (at least :data:`KEY_MIN_BYTES` bytes, named by
``--key-file`` or :data:`KEY_ENV`: :func:`key_file_from`) into a :class:`ParamKey`, which never
shows the key; :func:`block_tag` is the 64-bit tag (HMAC-SHA256 over :data:`TAG_DOMAIN`, the
header fields and the payload, first 8 bytes, little endian); :func:`next_freshness` gives the
pusher's u32 freshness (recorded in ``<key file>.pushed``) and :class:`FreshnessStore` the
controller's highest accepted one (``<key file>.accepted``). An unreadable, short or non-random
key, a key file other users may read or write (ssh's rule), a bad or unwritable freshness file
and a used-up freshness raise SpecError, one line."""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

from dbc.errors import SpecError

KEY_ENV = "BENCH_PARAM_KEY_FILE"
KEY_MIN_BYTES = 32
KEY_MAX_BYTES = 4096  # a key file is a few dozen bytes; anything this large is not one
TAG_DOMAIN = b"VAWT-PARAM-1"
TAG_BYTES = 8
FRESHNESS_MAX = 0xFFFFFFFF  # ParamFresh.BlockFreshness is 32-bit
ACCEPTED_SUFFIX = ".accepted"  # the controller's highest accepted freshness, beside the key file
PUSHED_SUFFIX = ".pushed"      # the pusher's last pushed freshness, beside the key file


def key_file_from(arg: str | None) -> str | None:
    """The key file a command uses: ``--key-file``, else $BENCH_PARAM_KEY_FILE, else None."""
    return arg or os.environ.get(KEY_ENV) or None


@dataclass(frozen=True)
class ParamKey:
    """The shared key of one key file (its bytes are kept out of repr, reports and logs)."""

    path: Path
    key: bytes = field(repr=False)

    def tag(self, version: int, policy: int, n_values: int, crc: int, freshness: int,
            payload: bytes) -> int:
        return block_tag(self.key, version, policy, n_values, crc, freshness, payload)

    def verify(self, tag: int, version: int, policy: int, n_values: int, crc: int,
               freshness: int, payload: bytes) -> bool:
        """Whether ``tag`` is this key's tag of the block (constant-time comparison)."""
        want = self.tag(version, policy, n_values, crc, freshness, payload)
        return hmac.compare_digest(want.to_bytes(TAG_BYTES, "little"),
                                   int(tag).to_bytes(TAG_BYTES, "little"))

    def state_path(self, suffix: str) -> Path:
        return self.path.with_name(self.path.name + suffix)


def load_key(path: str | Path) -> ParamKey:
    """The key of a key file; SpecError (one line) when it is missing, unreadable, short, or open
    to other users (any group or other permission bit, as ssh refuses a private key)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            mode = os.fstat(f.fileno()).st_mode
            key = f.read(KEY_MAX_BYTES + 1)
    except OSError as exc:
        raise SpecError(f"key file {path}: {exc.strerror or exc}") from None
    if len(key) < KEY_MIN_BYTES:
        raise SpecError(f"key file {path}: {len(key)} bytes, a key needs at least "
                        f"{KEY_MIN_BYTES} random bytes (head -c 32 /dev/urandom > {path.name})")
    if len(key) > KEY_MAX_BYTES:
        raise SpecError(f"key file {path}: larger than {KEY_MAX_BYTES} bytes, not a key file")
    if len(set(key)) < 8:
        raise SpecError(f"key file {path}: {len(set(key))} distinct byte values, not random "
                        f"(head -c 32 /dev/urandom > {path.name})")
    if mode & 0o077:  # ssh's rule for a private key: only its owner may read or write it
        others = "readable" if mode & 0o044 else "writable"
        raise SpecError(f"key file {path} has mode {mode & 0o777:04o}: {others} by others; "
                        f"chmod 600 {path}")
    return ParamKey(path, key)


def block_tag(key: bytes, version: int, policy: int, n_values: int, crc: int, freshness: int,
              payload: bytes) -> int:
    """The block's 64-bit tag (module docstring) as ParamAuth.BlockTag."""
    msg = TAG_DOMAIN + struct.pack("<HBBII", version, policy, n_values, crc, freshness) + payload
    return int.from_bytes(hmac.new(key, msg, hashlib.sha256).digest()[:TAG_BYTES], "little")


class CounterFile:
    """One non-negative integer in a small JSON file ``{name: value}``, replaced atomically."""

    def __init__(self, path: Path, name: str):
        self.path, self.name = path, name

    def read(self) -> int:
        """The stored value (0 when the file does not exist); SpecError when it is not one."""
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return 0
        except (OSError, UnicodeDecodeError) as exc:
            raise SpecError(f"freshness file {self.path}: {getattr(exc, 'strerror', None) or exc}"
                            ) from None
        try:
            value = json.loads(text)[self.name]
        except (ValueError, TypeError, KeyError):
            value = None
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= FRESHNESS_MAX:
            raise SpecError(f"freshness file {self.path}: needs {{\"{self.name}\": 0 .. "
                            f"{FRESHNESS_MAX}}}; remove it only if no recorded push may be "
                            "replayed")
        return value

    def check_writable(self) -> None:
        folder = self.path.parent
        if not os.access(folder, os.W_OK | os.X_OK):
            raise SpecError(f"freshness file {self.path}: folder {folder} is not writable")

    def write(self, value: int) -> None:
        """Write ``value`` durably (temporary file, fsync, rename); OSError on failure."""
        tmp = self.path.with_name(f"{self.path.name}.tmp{os.getpid()}")
        with tmp.open("w", encoding="utf-8") as f:
            f.write(json.dumps({self.name: int(value)}) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        try:
            fd = os.open(self.path.parent, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)


class FreshnessStore:
    """The controller's highest accepted freshness, in ``<key file>.accepted`` across restarts."""

    def __init__(self, key: ParamKey):
        self.file = CounterFile(key.state_path(ACCEPTED_SUFFIX), "highest_accepted_freshness")
        self.highest = self.file.read()
        self.file.check_writable()

    def accept(self, freshness: int) -> None:
        """Record ``freshness`` as the highest accepted (before the block is applied); OSError
        when it cannot be written."""
        self.file.write(freshness)
        self.highest = max(self.highest, int(freshness))


@dataclass(frozen=True)
class ControllerAuth:
    """What a controller with a key checks blocks with: the key and its freshness store."""

    key: ParamKey
    store: FreshnessStore


def controller_auth(key_file: str | Path) -> ControllerAuth:
    """Key and freshness store of a controller; SpecError on a bad key or state file."""
    key = load_key(key_file)
    return ControllerAuth(key, FreshnessStore(key))


def controller_key_file(arg: str | None) -> str | None:
    """The key file of a command's controller node (:func:`key_file_from`), checked with
    :func:`controller_auth` before any node starts; None without one."""
    key_file = key_file_from(arg)
    if key_file:
        controller_auth(key_file)
    return key_file


def pushed_file(key: ParamKey) -> CounterFile:
    """The pusher's freshness store ``<key file>.pushed``; its ``read()`` checks the file
    without spending a value (SpecError when it is bad)."""
    return CounterFile(key.state_path(PUSHED_SUFFIX), "last_pushed_freshness")


def next_freshness(key: ParamKey, now: float | None = None) -> int:
    """The pusher's next freshness, max(last pushed + 1, Unix time in s), recorded in
    ``<key file>.pushed`` before it is used (a failed send only skips a value)."""
    pushed = pushed_file(key)
    value = max(pushed.read() + 1, int(time.time() if now is None else now))
    if value > FRESHNESS_MAX:
        raise SpecError(f"freshness file {pushed.path}: the 32-bit freshness is used up "
                        "(a new key file, with freshness files of its own, starts again)")
    try:
        pushed.write(value)
    except OSError as exc:
        raise SpecError(f"freshness file {pushed.path}: cannot record the freshness "
                        f"({exc.strerror or exc})") from None
    return value
