"""The identified twin (learner.twin.identify's result): the four variation knobs of the plant with
their standard errors and the fit's record, and its TWIN file (docs/learning.md "Identifying the
twin"; the file's format and knobs are :mod:`controller.twin`'s, which ``kw2:twin=`` reads)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path

import numpy as np

from controller.twin import (
    TWIN_FORMAT,
    TWIN_KNOBS,
    TWIN_VERSION,
    finite_number,
    twin_document,
    twin_knobs,
    twin_plant,
)
from dbc.errors import SpecError
from learner.logs.logwindows import LoggedRun
from plant_emulator.params import PlantParams

KNOBS = TWIN_KNOBS       # the fitted knobs, in this order
INTERVAL_SE = 3.0      # Twin.interval: value +- this many standard errors
PINNED_SE = 0.01       # a knob is pinned by its log when its SE is at most this (1 % of nominal)


def library_version() -> str:
    """The installed project's version (pyproject), 'unknown' where it is not installed."""
    try:
        return importlib_metadata.version("vawt-hil-bench")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


@dataclass
class Twin:
    """Identified knobs (docs/plant-model.md names) with their standard errors.

    knobs / se: knob -> value, knob -> standard error (same unit: a factor on the nominal);
    residual_rms_rad_s: RMS of simulated - logged omega_r over the fitted ticks; windows_used;
    provenance: logs, command, library version, time; truth: the knobs the logs' metadata says
    the plant ran with (None when unknown; never used by the fit); fit: the method's numbers
    (segments, ticks, iid and cluster SEs, correlation, nominal residual RMS, wall time, ...).
    """

    knobs: dict[str, float]
    se: dict[str, float]
    residual_rms_rad_s: float
    windows_used: int
    provenance: dict = field(default_factory=dict)
    truth: dict[str, float] | None = None
    fit: dict = field(default_factory=dict)

    # -- use ----------------------------------------------------------------------------------
    def plant_params(self, base: PlantParams | None = None) -> PlantParams:
        """``base`` (default the nominal plant) with the twin's four knobs."""
        return twin_plant(self.knobs, base)

    def plant_text(self) -> str:
        """The twin as ``--plant`` knobs, K=V,... (each value's exact shortest repr)."""
        return ",".join(f"{k}={self.knobs[k]!r}" for k in KNOBS)

    def interval(self, knob: str, k_se: float = INTERVAL_SE) -> tuple[float, float]:
        """value -/+ k_se standard errors of ``knob``."""
        return (self.knobs[knob] - k_se * self.se[knob], self.knobs[knob] + k_se * self.se[knob])

    def log_needed(self, target_se: float = PINNED_SE) -> dict[str, float]:
        """Per knob whose SE is above target_se: about the fitted log [s] that would bring its
        SE to target_se, fitted_s (se / target_se)^2 (an SE falls as 1 / sqrt(the log's length);
        docs/learning.md "How much log brings friction within 2 %" measures how well). Empty for
        a twin whose fit record does not say how much log it fitted."""
        fitted = finite_number(self.fit.get("fitted_s"))
        if fitted is None or fitted <= 0:
            return {}
        return {k: fitted * (self.se[k] / target_se) ** 2 for k in KNOBS
                if self.se[k] > target_se}

    def comparison(self, k_se: float = INTERVAL_SE) -> dict | None:
        """Per knob: truth, identified, SE, relative error and whether +-k_se SE holds the truth
        (None without a truth)."""
        if self.truth is None:
            return None
        out = {}
        for k in KNOBS:
            lo, hi = self.interval(k, k_se)
            t = self.truth[k]
            v, se = self.knobs[k], self.se[k]
            z = (v - t) / se if se > 0 else (0.0 if v == t else math.inf)
            out[k] = {"truth": t, "value": v, "se": se, "rel_error": v / t - 1.0, "z": z,
                      "in_interval": bool(lo <= t <= hi)}
        return out

    # -- the TWIN file ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"format": TWIN_FORMAT, "version": TWIN_VERSION,
                "knobs": {k: {"value": self.knobs[k], "se": self.se[k]} for k in KNOBS},
                "plant": self.plant_text(),
                "residual_rms_rad_s": self.residual_rms_rad_s,
                "windows_used": self.windows_used,
                "provenance": self.provenance, "truth": self.truth, "fit": self.fit}

    def to_json(self) -> str:
        """The TWIN file's text (JSON, one object, newline-terminated)."""
        return json.dumps(self.to_dict(), indent=1, default=_jsonable) + "\n"

    @classmethod
    def from_json(cls, text: str | bytes, source: str = "twin") -> Twin:
        """Parse a TWIN file's text; SpecError (one line naming ``source``) if it is not one.
        The format and the knobs are controller.twin's (the one reader, which kw2:twin uses)."""

        def bad(problem: str) -> SpecError:
            return SpecError(f"twin file {source}: {problem}")

        doc = twin_document(text, source)
        knobs, se = twin_knobs(doc, source)
        rms = finite_number(doc.get("residual_rms_rad_s"))
        windows = doc.get("windows_used")
        if rms is None or rms < 0 or not isinstance(windows, int) or windows < 0:
            raise bad("needs residual_rms_rad_s (a number >= 0) and windows_used (an integer)")
        truth = doc.get("truth")
        if truth is not None and not (isinstance(truth, dict)
                                      and all(finite_number(truth.get(k)) is not None
                                              for k in KNOBS)):
            raise bad("\"truth\" must be null or an object with a number per knob")
        prov, fit = doc.get("provenance", {}), doc.get("fit", {})
        if not isinstance(prov, dict) or not isinstance(fit, dict):
            raise bad("\"provenance\" and \"fit\" must be objects")
        return cls(knobs, se, float(rms), windows, prov,
                   {k: float(truth[k]) for k in KNOBS} if truth is not None else None, fit)

    def save(self, path: str | Path) -> None:
        """Write the TWIN file (to a temporary name, then renamed: never half-written)."""
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp")
        try:
            tmp.write_text(self.to_json())
            tmp.replace(path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise SpecError(f"cannot write twin file {path} ({exc.strerror})") from None

    @classmethod
    def load(cls, path: str | Path) -> Twin:
        """Read a TWIN file; SpecError (one line) if it is missing, unreadable or not one."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise SpecError(f"twin file {path}: cannot read it ({exc.strerror})") from None
        return cls.from_json(data, str(path))


def _jsonable(x: object):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def logged_truth(runs: list[LoggedRun]) -> dict[str, float] | None:
    """The knobs the runs' ``bench`` metadata says the plant had (``plant``, '' = nominal), if
    every run names the same; None when a run has no such record or they differ. For reports
    only: the identification never reads it."""
    texts = {r.metadata.get("plant") for r in runs}
    if len(texts) != 1 or None in texts:
        return None
    try:
        plant = PlantParams().with_knobs(texts.pop())
    except SpecError:
        return None
    return {k: float(getattr(plant, k)) for k in KNOBS}
