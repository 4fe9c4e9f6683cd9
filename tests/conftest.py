"""Shared fixtures: bundled meshes and tasks, seeded generators, the suite's own caches.

The suite never touches the user's ``~/.cache/actsense``: the geometry cache and numba's compiled
kernels go to ``.actsense-cache/tests`` in the checkout (git ignores it), set here before anything
imports numba, so subprocesses started by tests inherit it too. The kernels are compiled (or
loaded) once at the start of the session, so no test's duration includes the compilation.
"""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MESHES = ROOT / "tasks" / "meshes"
TASKS = ROOT / "tasks"
TEST_CACHE = ROOT / ".actsense-cache" / "tests"
os.environ["ACTSENSE_CACHE_DIR"] = str(TEST_CACHE / "geometry")
os.environ["NUMBA_CACHE_DIR"] = str(TEST_CACHE / "numba")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Compile (or load from the suite's cache) every numba kernel once, before the first test."""
    from actsense.primitives.geometry import compiled

    compiled.warm_up()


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
