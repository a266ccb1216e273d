"""Actor files for tests (numpy only, no torch): random weights in the format of
controller/ddpg/actor.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from controller.ddpg.actor import OBS_OFFSET, OBS_SCALE


def random_actor(path: Path, seed: int = 0, n_in: int = 6, hidden: int = 16) -> Path:
    """An actor file of random weights (numpy only), its output mid-range."""
    rng = np.random.default_rng(seed)
    layers = [{"weight": (0.3 * rng.standard_normal((hidden, n_in))).tolist(),
               "bias": (0.1 * rng.standard_normal(hidden)).tolist()},
              {"weight": (0.2 * rng.standard_normal((1, hidden))).tolist(), "bias": [0.0]}]
    path.write_text(json.dumps({"policy": "ddpg-mlp", "version": 1, "layers": layers,
                                "obs_offset": OBS_OFFSET.tolist(),
                                "obs_scale": OBS_SCALE.tolist()}))
    return path
