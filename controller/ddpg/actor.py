"""DDPG actor files: the one reader and checker, the shipped actor, and the actor as a Policy.

An actor file (docs/ddpg.md "The actor file") is JSON written by ``bench train --algo ddpg``:
``policy`` "ddpg-mlp", ``version``, ``obs_offset`` and ``obs_scale`` (6 each), ``layers``
[{weight, bias}] (6 inputs, ReLU hidden layers, 1 tanh output), the cut-in guard
``cut_in_rad_s`` and ``cut_full_rad_s`` [rad/s] (optional), the optional descriptions
``hidden_activation`` "relu", ``output_activation`` "tanh" and ``inputs`` "six" | "four", and
provenance. :func:`load_actor` reads and checks it against what the kernel runs (anything else
raises SpecError, one line naming the field); :func:`actor_prm` packs it for
controller/ddpg/actor_kernel.py (numba, no torch); :func:`actor_policy` and :func:`layers_policy`
make the Policy (I_L_ref [A]). OBS_OFFSET and OBS_SCALE are the env's normalisation: centre and
half-width of the paper's RBFNN input ranges."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from controller.ddpg.actor_kernel import soft_start_end
from controller.kernels import KIND_ACTOR
from controller.policies import RBF_RANGES, Policy
from controller.thetas import DATA_DIR, THETA_VERSION_MAX, _kind, read_json_document
from dbc.errors import SpecError
from plant_emulator.params import PlantParams

ACTOR_POLICY = "ddpg-mlp"
SHIPPED_ACTOR = DATA_DIR / "ddpg_actor.json"
ACTOR_FILE_MAX_BYTES = 8 << 20   # a 2 x 64 actor is ~100 kB of JSON
N_OBS = 6
WIDTH_MAX = 1024                 # neurons per layer
LAYERS_MAX = 8
VALUE_MAX = 1.0e6                # |weight|, |bias|: far beyond it the sums could overflow
CUT_IN_MAX = PlantParams.omega_trip_rad_s  # rad/s: a guard ends at the nominal overspeed trip
# observation = (estimate - OBS_OFFSET) * OBS_SCALE: each RBFNN input range mapped to -1 .. 1
# (a scale of 0 drops an input: DROP_ECHO, I_L and V_L, the echo of the last command)
OBS_OFFSET = np.array([0.5 * (lo + hi) for lo, hi in RBF_RANGES])
OBS_SCALE = np.array([2.0 / (hi - lo) for lo, hi in RBF_RANGES])
DROP_ECHO = (2, 3)
DESCRIBED = {"hidden_activation": "relu", "output_activation": "tanh"}  # what the kernel runs
INPUTS = {"six": (), "four": DROP_ECHO}   # inputs -> the indexes obs_scale sets to 0


def _matrix(fail, where: str, value, rows: int | None, cols: int | None) -> np.ndarray:
    """A JSON list of lists (or a list, with ``cols`` None) of finite numbers of the given
    shape (None: any size 1 .. WIDTH_MAX), as float64."""
    want = "a list" if cols is None else "a list of lists"
    if not isinstance(value, list) or not value:
        raise fail(f"{where} must be {want} of numbers, got {_kind(value)}")
    items = [value] if cols is None else value
    for r, row in enumerate(items):
        if not isinstance(row, list) or not row:
            raise fail(f"{where} row {r + 1} must be a list of numbers, got {_kind(row)}")
        for x in row:
            if _kind(x) != "a number":
                raise fail(f"{where} holds {_kind(x)} ({json.dumps(x)[:40]}), not a number")
    lengths = {len(row) for row in items}
    if len(lengths) != 1:
        raise fail(f"{where} is ragged (rows of {sorted(lengths)} values)")
    arr = np.array(value, dtype=float)
    shape = (rows, cols) if cols is not None else (rows,)
    got = arr.shape
    for i, (g, w) in enumerate(zip(got, shape)):
        if (w is not None and g != w) or g > WIDTH_MAX:
            raise fail(f"{where} has shape {'x'.join(map(str, got))}, expected "
                       + "x".join("n" if s is None else str(s) for s in shape)
                       + (f" (n <= {WIDTH_MAX})" if w is None else ""))
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > VALUE_MAX):
        raise fail(f"{where} holds a value that is not a finite number within +-{VALUE_MAX:g}")
    return arr


def load_actor(path: str | Path) -> tuple[list[tuple[np.ndarray, np.ndarray]], dict]:
    """Read and check an actor file: ([(W_l, b_l), ...], the document). Anything that is not an
    actor of 6 inputs, ReLU hidden layers and 1 tanh output with finite values: SpecError, one
    line naming the file and the problem."""
    path = Path(path)

    def fail(problem: str) -> SpecError:
        return SpecError(f"actor file {path}: {problem}")

    doc = read_json_document(path, fail, "an actor file", ACTOR_FILE_MAX_BYTES)
    if not isinstance(doc, dict):
        raise fail(f"needs a JSON object with 'policy', 'layers', 'obs_offset', 'obs_scale', "
                   f"got {_kind(doc)}")
    missing = [k for k in ("policy", "layers", "obs_offset", "obs_scale", "version")
               if k not in doc]
    if missing:
        raise fail(f"missing key(s) {', '.join(repr(k) for k in missing)}: not an actor file")
    if doc["policy"] != ACTOR_POLICY:
        raise fail(f"policy {json.dumps(doc['policy'])[:40]} is not {ACTOR_POLICY!r}")
    version = doc["version"]
    if isinstance(version, bool) or not isinstance(version, int) or not (
            0 <= version <= THETA_VERSION_MAX):
        raise fail(f"'version' must be an integer 0 .. {THETA_VERSION_MAX}")
    layers = doc["layers"]
    if not isinstance(layers, list) or not 1 <= len(layers) <= LAYERS_MAX:
        raise fail(f"'layers' must be a list of 1 .. {LAYERS_MAX} layers, got "
                   + (f"{len(layers)}" if isinstance(layers, list) else _kind(layers)))
    out = []
    n_in = N_OBS
    for i, layer in enumerate(layers):
        where = f"layer {i + 1}"
        if not isinstance(layer, dict) or "weight" not in layer or "bias" not in layer:
            raise fail(f"{where} must be an object with 'weight' and 'bias'")
        last = i == len(layers) - 1
        w = _matrix(fail, f"{where} weight", layer["weight"], 1 if last else None, n_in)
        b = _matrix(fail, f"{where} bias", layer["bias"], w.shape[0], None)
        out.append((w, b))
        n_in = w.shape[0]
    _matrix(fail, "obs_offset", doc["obs_offset"], N_OBS, None)  # checked; used as stored
    scale = _matrix(fail, "obs_scale", doc["obs_scale"], N_OBS, None)
    if np.any(scale < 0.0):
        raise fail("obs_scale values must be >= 0 (0 drops that input)")
    _check_described(fail, doc, scale)
    cut_in = doc.get("cut_in_rad_s", 0.0)
    if _kind(cut_in) != "a number" or not 0.0 <= cut_in <= CUT_IN_MAX:
        raise fail(f"'cut_in_rad_s' must be a number 0 .. {CUT_IN_MAX:g} rad/s")
    cut_full = doc.get("cut_full_rad_s", cut_in)
    if _kind(cut_full) != "a number" or not cut_in <= cut_full <= CUT_IN_MAX:
        raise fail(f"'cut_full_rad_s' must be a number from cut_in_rad_s ({cut_in:g}) to "
                   f"{CUT_IN_MAX:g} rad/s")
    return out, doc


def _check_described(fail, doc: dict, scale: np.ndarray) -> None:
    """The fields that describe the network (optional; bench train writes them) must be what the
    kernel runs: ``hidden_activation`` "relu", ``output_activation`` "tanh", ``inputs`` "six"
    (every obs_scale > 0) or "four" (obs_scale 0 at I_L and V_L, DROP_ECHO, only there)."""
    for key, runs in DESCRIBED.items():
        if key in doc and doc[key] != runs:
            raise fail(f"{key!r} is {json.dumps(doc[key])[:40]}: the actor kernel runs "
                       f"{json.dumps(runs)} only")
    if "inputs" not in doc:
        return
    want = INPUTS.get(doc["inputs"]) if isinstance(doc["inputs"], str) else None
    if want is None:
        raise fail(f"'inputs' is {json.dumps(doc['inputs'])[:40]}: it must be "
                   + " or ".join(json.dumps(k) for k in INPUTS))
    dropped = tuple(int(i) for i in np.flatnonzero(scale == 0.0))
    if dropped != want:
        raise fail(f"'inputs' is {json.dumps(doc['inputs'])} but obs_scale drops inputs "
                   f"{[i + 1 for i in dropped]} (expected {[i + 1 for i in want]})")


def actor_guard(doc: dict) -> tuple[float, float]:
    """(cut_in_rad_s, cut_full_rad_s) of a checked actor document (:func:`load_actor`)."""
    cut_in = float(doc.get("cut_in_rad_s", 0.0))
    return cut_in, soft_start_end(cut_in, doc.get("cut_full_rad_s"))


def actor_prm(layers: list[tuple[np.ndarray, np.ndarray]], offset: np.ndarray,
              scale: np.ndarray, i_max_a: float, cut_in_rad_s: float = 0.0,
              cut_full_rad_s: float | None = None) -> np.ndarray:
    """The kernel's parameter array (controller/ddpg/actor_kernel.py layout); ``cut_full_rad_s``
    None: ``cut_in_rad_s`` (the plain step)."""
    sizes = [N_OBS] + [w.shape[0] for w, _ in layers]
    cut_full = soft_start_end(cut_in_rad_s, cut_full_rad_s)
    parts = [np.array([i_max_a, cut_in_rad_s, cut_full, len(layers), *sizes], dtype=float),
             offset, scale]
    for w, b in layers:
        parts += [np.ascontiguousarray(w, dtype=float).ravel(), np.asarray(b, dtype=float)]
    return np.concatenate(parts)


def layers_policy(layers: list[tuple[np.ndarray, np.ndarray]], plant: PlantParams | None = None,
                  offset: np.ndarray = OBS_OFFSET, scale: np.ndarray = OBS_SCALE,
                  name: str = "ddpg", version: int = 0, cut_in_rad_s: float = 0.0,
                  cut_full_rad_s: float | None = None) -> Policy:
    """An actor's layers [(W_l, b_l), ...] as a policy (KIND_ACTOR): I_L_ref = (a + 1) / 2 *
    I_max [A], I_max of ``plant``, 0 below ``cut_in_rad_s``, ramped up to ``cut_full_rad_s``."""
    prm = actor_prm(layers, offset, scale, (plant or PlantParams()).i_max_a, cut_in_rad_s,
                    cut_full_rad_s)
    return Policy(name, KIND_ACTOR, prm, uses_estimator=True, version=version)


def actor_policy(path: str | Path, plant: PlantParams | None = None,
                 name: str = "ddpg") -> Policy:
    """The actor of a file as a policy (:func:`layers_policy`)."""
    layers, doc = load_actor(path)
    return layers_policy(layers, plant, np.asarray(doc["obs_offset"], dtype=float),
                         np.asarray(doc["obs_scale"], dtype=float), name, int(doc["version"]),
                         *actor_guard(doc))


def shipped_actor_path() -> Path:
    """The actor the project ships (controller/data/ddpg_actor.json)."""
    if not SHIPPED_ACTOR.exists():
        raise SpecError("controller 'ddpg': no trained actor is shipped yet "
                        "(run `bench train --algo ddpg --ship`)")
    return SHIPPED_ACTOR
