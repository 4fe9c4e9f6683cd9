"""Shared fixtures: bundled meshes and tasks, seeded generators."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
MESHES = ROOT / "tasks" / "meshes"
TASKS = ROOT / "tasks"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def v_block():
    from actsense.primitives.object_model import ObjectModel

    return ObjectModel.from_file(MESHES / "v_block.stl")


@pytest.fixture(scope="session")
def solid_rectangle():
    from actsense.primitives.object_model import ObjectModel

    return ObjectModel.from_file(MESHES / "solid_rectangle.stl")
