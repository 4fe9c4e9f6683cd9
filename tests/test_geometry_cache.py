"""geometry_for: memory cache, disk cache (a second process loads instead of rebuilding)."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import trimesh

from actsense.primitives.geometry import (
    ExactGeometry,
    GridGeometry,
    MeshGeometry,
    NearestResult,
    SweepResult,
    clear_memory_cache,
    geometry_for,
    mesh_hash,
)
from actsense.primitives.geometry import cache

ROOT = Path(__file__).resolve().parents[1]
MESH = ROOT / "tasks" / "meshes" / "notched_cube.stl"


@pytest.fixture(autouse=True)
def fresh_memory():
    clear_memory_cache()
    yield
    clear_memory_cache()


def test_exports():
    assert issubclass(ExactGeometry, MeshGeometry) and issubclass(GridGeometry, MeshGeometry)
    assert NearestResult._fields == ("distance", "face", "point", "normal", "signed")
    assert SweepResult._fields == ("hit", "t_first", "distance", "penetration")


def test_memory_cache_returns_same_object(tmp_path):
    mesh = trimesh.load(MESH)
    a = geometry_for(mesh, "exact", cache_dir=tmp_path)
    assert geometry_for(trimesh.load(MESH), "exact", cache_dir=tmp_path) is a  # same content
    assert isinstance(a, ExactGeometry)
    g = geometry_for(mesh, "grid", resolution=32, cache_dir=tmp_path)
    assert isinstance(g, GridGeometry) and g is not a
    assert geometry_for(mesh, "grid", resolution=32, cache_dir=tmp_path) is g
    assert geometry_for(mesh, "grid", resolution=40, cache_dir=tmp_path) is not g
    assert geometry_for(str(MESH), "grid", resolution=32, cache_dir=tmp_path) is g  # a path works


def test_disk_cache_loads_without_rebuilding(tmp_path, monkeypatch):
    mesh = trimesh.load(MESH)
    g1, source, _ = cache.load_or_build(mesh, "grid", 32, cache_dir=tmp_path)
    assert source == "built"
    assert len(list(tmp_path.glob("*.npz"))) == 1
    clear_memory_cache()  # as in a second process

    def no_build(*args, **kwargs):
        raise AssertionError("rebuilt instead of loading from the disk cache")

    monkeypatch.setattr(GridGeometry, "_build", staticmethod(no_build))
    g2, source, _ = cache.load_or_build(mesh, "grid", 32, cache_dir=tmp_path)
    assert source == "disk" and g2 is not g1
    pts = np.random.default_rng(0).uniform(-0.1, 0.2, (500, 3))
    np.testing.assert_array_equal(g1.signed_distance(pts), g2.signed_distance(pts))
    a, b = g1.nearest(pts), g2.nearest(pts)
    np.testing.assert_array_equal(a.face, b.face)
    seg = np.stack([pts, pts + 0.2], axis=1)
    np.testing.assert_array_equal(g1.sweep(seg, 0.01).t_first, g2.sweep(seg, 0.01).t_first)


def test_env_cache_dir_and_stale_file(tmp_path, monkeypatch):
    monkeypatch.setenv("ACTSENSE_CACHE_DIR", str(tmp_path))
    mesh = trimesh.load(MESH)
    path = cache.grid_cache_path(tmp_path, mesh_hash(mesh), 24)
    path.write_bytes(b"not an npz")  # corrupt: rebuilt and overwritten
    _, source, _ = cache.load_or_build(mesh, "grid", 24)
    assert source == "built"
    clear_memory_cache()
    _, source, _ = cache.load_or_build(mesh, "grid", 24)
    assert source == "disk"


def test_no_disk_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ACTSENSE_CACHE_DIR", str(tmp_path))
    geometry_for(trimesh.load(MESH), "grid", resolution=24, cache_dir=False)
    assert not list(tmp_path.iterdir())


def test_hash_depends_on_content():
    mesh = trimesh.load(MESH)
    moved = mesh.copy()
    moved.vertices[0] += 1e-6
    assert mesh_hash(mesh) == mesh_hash(trimesh.load(MESH)) != mesh_hash(moved)


def test_unknown_kind():
    with pytest.raises(ValueError, match="valid kinds"):
        geometry_for(trimesh.load(MESH), "voxel")


def test_geometry_never_imports_engine():
    for path in (ROOT / "primitives" / "geometry").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                name = ("." * node.level) + (node.module or "")
                assert "engine" not in name, f"{path.name} imports {name}"
            elif isinstance(node, ast.Import):
                assert all("engine" not in a.name for a in node.names), path.name


def test_exact_bound_grid_from_disk(tmp_path, monkeypatch):
    mesh = trimesh.load(MESH)
    e1, source, _ = cache.load_or_build(mesh, "exact", cache_dir=tmp_path)
    assert source == "built" and e1.bound_grid is not None
    clear_memory_cache()
    calls = []
    real = cache.ExactGeometry

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(cache, "ExactGeometry", spy)
    e2, source, _ = cache.load_or_build(mesh, "exact", cache_dir=tmp_path)
    assert source == "disk" and calls and calls[0].get("arrays") is not None
    np.testing.assert_array_equal(e1.bound_grid.sdf, e2.bound_grid.sdf)
    seg = np.random.default_rng(1).uniform(-0.1, 0.2, (200, 2, 3))
    np.testing.assert_array_equal(e1.sweep(seg, 0.01).t_first, e2.sweep(seg, 0.01).t_first)


def test_compiled_kernels_are_cached_beside_the_geometry_cache(tmp_path):
    """Without NUMBA_CACHE_DIR, numba's machine code goes to numba/ in actsense's cache
    directory (a writable place a fresh install finds, beside the compiled-kernels marker);
    NUMBA_CACHE_DIR, when set, wins. In a fresh process, since numba reads it at import."""
    import os
    import subprocess
    import sys

    code = (
        "import os\n"
        "from actsense.primitives.geometry import compiled\n"
        "compiled._loops()\n"
        "from numba.core import config\n"
        "print(os.environ['NUMBA_CACHE_DIR']); print(config.CACHE_DIR)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["ACTSENSE_CACHE_DIR"] = str(tmp_path / "geo")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [str(tmp_path / "geo" / "numba")] * 2
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [str(tmp_path / "mine")] * 2
