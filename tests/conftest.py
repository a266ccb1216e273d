"""Shared fixtures: nominal plant parameters and cheap scenarios."""

from __future__ import annotations

import numpy as np
import pytest

from controller.kernels import KIND_TABLE
from controller.policies import Policy
from plant_emulator.params import PlantParams


@pytest.fixture
def plant() -> PlantParams:
    return PlantParams()


@pytest.fixture
def quiet_plant() -> PlantParams:
    return PlantParams().without_noise()


def constant_current_policy(i_ref_a: float, i_max_a: float = 10.0) -> Policy:
    """A policy that always asks for the same load current (a one-row feedback table)."""
    prm = np.array([i_max_a, 1.0, 0.0, 100.0, 2.0, i_ref_a, i_ref_a])
    return Policy(f"constant:{i_ref_a}", KIND_TABLE, prm)


@pytest.fixture
def constant_current():
    return constant_current_policy
