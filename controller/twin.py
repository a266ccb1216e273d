"""The TWIN file's plant knobs and the optimal-torque law on a twin (docs/learning.md,
"Identifying the twin" and "Relearning on the twin"; docs/cli.md, controller specs).

A TWIN file (written by :class:`learner.twin.twin.Twin`) is one JSON object with ``"format":
"vawt-twin"``, ``"version": 1`` and ``"knobs"``: each variation knob of docs/plant-model.md
(inertia, friction, cp_amp, tsr_scale) with its ``value`` (a factor on the nominal) and standard
error ``se``. This module is the one reader of that part (:func:`twin_knobs`), so the controller
layer builds ``kw2:twin=FILE.json`` without the learner. :func:`kw2_twin_gain` is K' = K a / s^3
[N m s^2/rad^2] (derivation: docs/learning.md "Relearning on the twin"); :func:`kw2_twin_policy`
subtracts the twin's friction [N m s/rad]. A file that cannot be read, is no TWIN file, or has a
knob missing, unknown, non-finite or out of range raises SpecError, one line."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from controller.kernels import KIND_KW2
from controller.policies import Policy
from controller.thetas import json_document
from dbc.errors import SpecError
from plant_emulator.params import KNOB_RANGES, PlantParams, kw2_gain

TWIN_FORMAT = "vawt-twin"
TWIN_VERSION = 1
TWIN_KNOBS = ("inertia", "friction", "cp_amp", "tsr_scale")   # a twin's knobs, in this order


def finite_number(x: object) -> float | None:
    """``x`` as a float if it is a finite int or float (not a bool), else None."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    try:
        value = float(x)
    except OverflowError:  # an integer of hundreds of digits
        return None
    return value if math.isfinite(value) else None


def twin_document(text: str | bytes, source: str) -> dict:
    """The JSON object of a TWIN file's text, format and version checked; SpecError (one line
    naming ``source``) otherwise."""
    doc = json_document(text, lambda problem: SpecError(f"twin file {source}: {problem}"),
                        "a twin file")
    if not isinstance(doc, dict) or doc.get("format") != TWIN_FORMAT:
        raise SpecError(f"twin file {source}: not a twin file (expected a JSON object with "
                        f"\"format\": \"{TWIN_FORMAT}\")")
    if doc.get("version") != TWIN_VERSION:
        raise SpecError(f"twin file {source}: version {doc.get('version')!r} is not supported "
                        f"(expected {TWIN_VERSION})")
    return doc


def twin_knobs(doc: dict, source: str) -> tuple[dict[str, float], dict[str, float]]:
    """(knob -> value, knob -> standard error) of a TWIN document (:func:`twin_document`): every
    knob of TWIN_KNOBS present once with a finite value inside KNOB_RANGES and a finite se >= 0,
    no other knob; SpecError (one line naming ``source``) otherwise."""
    entries = doc.get("knobs")
    if not isinstance(entries, dict):
        raise SpecError(f"twin file {source}: \"knobs\" must be an object of knob -> "
                        "{value, se}")
    knobs, se = {}, {}
    for k in TWIN_KNOBS:
        entry = entries.get(k)
        if not isinstance(entry, dict):
            raise SpecError(f"twin file {source}: knob '{k}' is missing (knobs: "
                            f"{', '.join(TWIN_KNOBS)})")
        value, err = finite_number(entry.get("value")), finite_number(entry.get("se"))
        if value is None or err is None or err < 0:
            raise SpecError(f"twin file {source}: knob '{k}' needs a finite value and a finite "
                            "se >= 0")
        lo, hi = KNOB_RANGES[k]
        if not lo <= value <= hi:
            raise SpecError(f"twin file {source}: knob '{k}' = {value:g} is outside its valid "
                            f"range {lo:g} .. {hi:.4g}")
        knobs[k], se[k] = value, err
    unknown = set(entries) - set(TWIN_KNOBS)
    if unknown:
        raise SpecError(f"twin file {source}: unknown knob(s) {', '.join(sorted(unknown))} "
                        f"(knobs: {', '.join(TWIN_KNOBS)})")
    return knobs, se


def read_twin_document(path: str | Path) -> dict:
    """The checked JSON object of the TWIN file at ``path``; SpecError (one line) if it is
    missing, unreadable or not a twin file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SpecError(f"twin file {path}: cannot read it ({exc.strerror})") from None
    doc = twin_document(data, str(path))
    twin_knobs(doc, str(path))
    return doc


def twin_plant(knobs: dict[str, float], base: PlantParams | None = None) -> PlantParams:
    """``base`` (default the nominal plant) with a twin's knobs (knob -> factor)."""
    return dataclasses.replace(base or PlantParams(), **{k: knobs[k] for k in TWIN_KNOBS})


def twin_file_plant(path: str | Path, base: PlantParams | None = None) -> PlantParams:
    """The plant of the TWIN file at ``path`` (``base`` with its knobs); SpecError if bad."""
    knobs, _ = twin_knobs(read_twin_document(path), str(path))
    return twin_plant(knobs, base)


def kw2_twin_gain(twin: PlantParams) -> float:
    """Optimal-torque gain on a twin, K a / s^3 [N m s^2/rad^2] (module docstring)."""
    return kw2_gain(PlantParams()) * twin.cp_amp / twin.tsr_scale ** 3


def kw2_twin_policy(twin: PlantParams, plant: PlantParams | None = None) -> Policy:
    """I_L_ref = (K' omega^2 - b_fr' omega) / K_t with K' and b_fr' = b_fr friction of the twin
    (K_t is not a knob: the nominal's); the current limit is the run's plant's."""
    nominal = PlantParams()
    i_max = (plant or nominal).i_max_a
    prm = np.array([i_max, kw2_twin_gain(twin), nominal.b_fr_nms_rad * twin.friction,
                    nominal.k_t_nm_a])
    return Policy("kw2:twin", KIND_KW2, prm)
