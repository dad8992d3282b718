"""Shared fixtures: parameter sets and arm models (built once per session)."""

from __future__ import annotations

import numpy as np
import pytest

from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import ArmParameters, get_parameters


@pytest.fixture(scope="session")
def default_params() -> ArmParameters:
    return get_parameters("default")


@pytest.fixture(scope="session")
def arm1(default_params: ArmParameters) -> ArmModel:
    """The thesis's control model: default parameters, one flexural mode."""
    return ArmModel(default_params, 1)


@pytest.fixture(scope="session")
def arm3(default_params: ArmParameters) -> ArmModel:
    """Default parameters, three flexural modes."""
    return ArmModel(default_params, 3)


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator (seed recorded here: 20261213)."""
    return np.random.default_rng(20261213)
