"""Theta files: the one reader and checker of {"policy", "theta", "version"} JSON files, and
which trained theta the project ships (controller/data/)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from controller.policies import theta_problem
from dbc.database import THETA_SIZES
from dbc.errors import SpecError

DATA_DIR = Path(__file__).parent / "data"
SHIPPED_STAGES = ("S4", "S3", "S2")  # the last training stage the project ships wins


THETA_VERSION_MAX = 0xFFFF   # the bus's ParamVersion / BlockVersion are 16-bit: 0 .. 65535
THETA_FILE_MAX_BYTES = 1 << 20  # a theta file is a few kB; anything past 1 MiB is not one


def _no_duplicate_keys(pairs: list) -> dict:
    keys = [key for key, _ in pairs]
    twice = next((key for i, key in enumerate(keys) if key in keys[:i]), None)
    if twice is not None:
        raise ValueError(f"key '{twice}' given twice")
    return dict(pairs)


def read_json_document(path: Path, fail: Callable[[str], SpecError], kind: str,
                       max_bytes: int) -> object:
    """The JSON value of a small UTF-8 file without repeated keys (a theta or an actor file), or
    ``fail(problem)`` (the caller's one-line SpecError naming the file) when it is unreadable,
    larger than ``max_bytes``, not UTF-8 or not such JSON; ``kind``: "a theta file", ..."""
    try:
        with path.open("rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise fail(exc.strerror or str(exc)) from None
    if len(data) > max_bytes:
        raise fail(f"larger than {max_bytes >> 20} MiB, not {kind}")
    return json_document(data, fail, kind)


def json_document(data: bytes | str, fail: Callable[[str], SpecError], kind: str) -> object:
    """The JSON value of ``data`` (UTF-8 bytes or text) without repeated keys, or
    ``fail(problem)`` when it is not UTF-8 or not such JSON (nested too deeply too): the one
    rule of every JSON file the bench reads (theta, actor and TWIN files)."""
    if isinstance(data, bytes):
        try:
            data = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise fail(f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})"
                       ) from None
    try:
        return json.loads(data, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as exc:
        raise fail(f"not JSON ({exc.msg} at line {exc.lineno})") from None
    except ValueError as exc:  # a repeated key
        raise fail(f"not {kind} ({exc})") from None
    except RecursionError:
        raise fail(f"not {kind} (JSON nested too deeply)") from None


def _kind(value: object) -> str:
    """A JSON value's kind, for messages: list, object, string, true/false, null, number."""
    return {list: "a list", dict: "an object", str: "a string", bool: "true/false",
            type(None): "null"}.get(type(value), "a number")


def load_theta(path: str | Path) -> tuple[np.ndarray, dict]:
    """Read and check a theta file {"policy": "rbf-paper"|"rbf-rich", "theta": [...],
    "version": int} (more keys allowed): the one rule every verb uses.

    Required: "policy", one of dbc.database.THETA_SIZES; "theta", a flat list of exactly that
    many JSON numbers whose values pass controller.policies.theta_problem (sigmas within
    SIGMA_RANGE, weights within WEIGHT_MAX); "version", an integer 0 .. THETA_VERSION_MAX.
    The file must be UTF-8 JSON without repeated keys, at most THETA_FILE_MAX_BYTES.
    Anything else: SpecError, one line naming the file and the problem.
    """
    path = Path(path)

    def fail(problem: str) -> SpecError:
        return SpecError(f"theta file {path}: {problem}")

    doc = read_json_document(path, fail, "a theta file", THETA_FILE_MAX_BYTES)
    if not isinstance(doc, dict):
        raise fail(f"needs a JSON object with 'policy', 'theta' and 'version', got {_kind(doc)}")
    missing = [key for key in ("policy", "theta", "version") if key not in doc]
    if missing:
        raise fail(f"missing required key(s) {', '.join(repr(k) for k in missing)} "
                   "(needs 'policy', 'theta' and 'version')")
    policy = doc["policy"]
    if not isinstance(policy, str) or policy not in THETA_SIZES:
        raise fail(f"unknown policy {json.dumps(policy)[:40]} (policies: {', '.join(THETA_SIZES)})")
    values = doc["theta"]
    want = THETA_SIZES[policy]
    if not isinstance(values, list):
        raise fail(f"'theta' must be a list of {want} numbers, got {_kind(values)}")
    for i, value in enumerate(values):
        if _kind(value) != "a number":
            raise fail(f"'theta' must be a flat list of {want} numbers; value {i + 1} is "
                       f"{_kind(value)} ({json.dumps(value)[:40]})")
    if len(values) != want:
        raise fail(f"policy {policy} needs {want} values, got {len(values)}")
    try:
        theta = np.array(values, dtype=float)
    except OverflowError:  # an integer beyond float range
        raise fail("'theta' has a value too large for a float") from None
    problem = theta_problem(theta)
    if problem:
        raise fail(problem)
    version = doc["version"]
    if isinstance(version, bool) or not isinstance(version, int):
        raise fail(f"'version' must be an integer 0 .. {THETA_VERSION_MAX}, got "
                   f"{json.dumps(version)[:40]}")
    if not 0 <= version <= THETA_VERSION_MAX:
        raise fail(f"'version' {version} is outside 0 .. {THETA_VERSION_MAX} (the bus's 16-bit "
                   "ParamVersion)")
    return theta, doc


def shipped_stage(available) -> str | None:
    """The stage that ships among ``available`` stage names (theta_S4, else S3, else S2)."""
    return next((stage for stage in SHIPPED_STAGES if stage in available), None)


def shipped_theta_path() -> Path:
    """The theta file of the last training stage the project ships (controller/data/)."""
    stage = shipped_stage({p.stem[len("theta_"):] for p in DATA_DIR.glob("theta_S*.json")})
    if stage is not None:
        return DATA_DIR / f"theta_{stage}.json"
    raise SpecError("controller 'rlmcmc': no trained theta is shipped yet (run `bench train`)")
