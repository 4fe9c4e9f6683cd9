"""Shared fixtures: bundled meshes and tasks, seeded generators, the suite's own caches.

The suite never touches the user's ``~/.cache/actsense``: the geometry cache and numba's compiled
kernels go to ``.actsense-cache/tests`` in the checkout (git ignores it), set here before anything
imports numba, so subprocesses started by tests inherit it too. The kernels are compiled (or
loaded) once at the start of the session, so no test's duration includes the compilation.
"""

from __future__ import annotations

import contextlib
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
    """Compile (or load from the suite's cache) every numba kernel once, before the first test.

    Under pytest-xdist every worker runs this, and subprocesses the tests start read the same
    cache. The kernels are split into two shares of about equal compile time
    (``compiled.partition``, as a first run's compiling processes split them); each share is
    compiled under a lock file of its own, one worker at a time (the first writes the cache, the
    others wait and load it), and each worker starts with a different share: with an empty
    cache two workers compile the two shares side by side instead of both compiling both.
    """
    from actsense.primitives.geometry import compiled

    shares = compiled.partition(compiled.group_kernels(compiled.GROUPS), 2)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    first = int(worker[2:]) if worker[2:].isdigit() else 0
    for k in range(len(shares)):
        j = (first + k) % len(shares)
        with _locked(TEST_CACHE / f"warm-share{j}.lock"):
            compiled.warm_up(kernels=shares[j])


@contextlib.contextmanager
def _locked(path: Path):
    """An exclusive lock on ``path`` (created) for the block; other processes wait for it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock, each worker compiles what it finds missing
            yield
            return
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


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


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: one of the suite's longest tests; run first, so no worker ends on it long after the others"
    )


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Order and group the tests for pytest-xdist's ``--dist loadgroup``.

    Tests sharing a module-scoped fixture form one group (``xdist_group``), run by one worker,
    so the fixture (a bench, a dask cluster, a pip install) is set up once, not once per worker.
    The ``slow`` tests and the groups holding one come first, then the other groups, then the
    rest (otherwise the order is kept; pyproject.toml turns off xdist's reordering): the workers
    start on the long work and share out the short tests at the end. Runs
    before xdist's own hook, which reads the groups; without xdist the group marks do nothing.
    """
    groups = {}
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        shared = info is not None and any(defs[-1].scope == "module" for defs in info.name2fixturedefs.values() if defs)
        if shared and item.get_closest_marker("xdist_group") is None:
            name = item.module.__name__ if getattr(item, "module", None) else item.nodeid.split("::")[0]
            item.add_marker(pytest.mark.xdist_group(name))
        mark = item.get_closest_marker("xdist_group")
        groups[item] = (mark.args[0] if mark.args else mark.kwargs.get("name")) if mark else None
    slow_groups = {g for item, g in groups.items() if g and item.get_closest_marker("slow")}

    def rank(item) -> int:
        if item.get_closest_marker("slow") or groups[item] in slow_groups:
            return 0
        return 1 if groups[item] else 2  # a group is run by one worker: a long unit, started early

    items.sort(key=rank)
