"""Theta files: the one reader and checker of {"policy", "theta", "version"} JSON files, and
which trained theta the project ships (controller/data/)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dbc.database import THETA_SIZES
from dbc.errors import SpecError

DATA_DIR = Path(__file__).parent / "data"
SHIPPED_STAGES = ("S3", "S2")  # the last training stage the project ships wins


def load_theta(path: str | Path) -> tuple[np.ndarray, dict]:
    """Read a theta file {"policy": "rbf-paper"|"rbf-rich", "theta": [...], "version": int}."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise SpecError(f"theta file {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise SpecError(f"theta file {path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict) or "theta" not in doc:
        raise SpecError(f"theta file {path}: needs an object with a 'theta' list")
    policy = doc.get("policy", "rbf-paper")
    if policy not in THETA_SIZES:
        raise SpecError(f"theta file {path}: unknown policy '{policy}'")
    try:
        theta = np.array(doc["theta"], dtype=float)
    except (TypeError, ValueError):
        raise SpecError(f"theta file {path}: 'theta' must be a list of numbers") from None
    want = THETA_SIZES[policy]
    if theta.shape != (want,):
        raise SpecError(f"theta file {path}: policy {policy} needs {want} values, got {theta.size}")
    if not np.all(np.isfinite(theta)) or np.any(theta[:6] <= 0):
        raise SpecError(f"theta file {path}: values must be finite with every sigma > 0")
    version = doc.get("version", 0)
    if not isinstance(version, int):
        raise SpecError(f"theta file {path}: 'version' must be an integer")
    return theta, doc


def shipped_stage(available) -> str | None:
    """The stage that ships among ``available`` stage names (theta_S3, else theta_S2)."""
    return next((stage for stage in SHIPPED_STAGES if stage in available), None)


def shipped_theta_path() -> Path:
    """The theta file of the last training stage the project ships (controller/data/)."""
    stage = shipped_stage({p.stem[len("theta_"):] for p in DATA_DIR.glob("theta_S*.json")})
    if stage is not None:
        return DATA_DIR / f"theta_{stage}.json"
    raise SpecError("controller 'rlmcmc': no trained theta is shipped yet (run `bench train`)")
