"""GridGeometry against ExactGeometry (itself checked against brute force), within stated bounds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from actsense.primitives.geometry import ExactGeometry, GridGeometry, MeshGeometry

MESHES = Path(__file__).resolve().parents[1] / "tasks" / "meshes"


def box_points(mesh, n, rng, dilate=0.2):
    lo, hi = mesh.bounds
    c, e = (lo + hi) / 2, (hi - lo) * (1 + dilate)
    return c + (rng.random((n, 3)) - 0.5) * e


@pytest.fixture(scope="module", params=["v_block", "notched_cube", "feature_part"])
def pair(request):
    mesh = trimesh.load(MESHES / f"{request.param}.stl")
    exact = ExactGeometry(mesh)
    return mesh, exact, GridGeometry(mesh, resolution=96, exact=exact)


def test_is_a_mesh_geometry(pair):
    assert isinstance(pair[2], MeshGeometry)


def test_signed_distance_error_bounded(pair):
    mesh, exact, grid = pair
    pts = box_points(mesh, 20000, np.random.default_rng(0))
    err = np.abs(grid.signed_distance(pts) - exact.signed_distance(pts))
    h = grid.cell
    # stated bounds: median below h/50, p99 below h/2, never above the cell diagonal
    assert np.median(err) < h / 50
    assert np.percentile(err, 99) < h / 2
    assert err.max() < np.sqrt(3) * h
    # inside/outside agrees away from the surface
    sd = exact.signed_distance(pts)
    far = np.abs(sd) > h
    assert np.array_equal(grid.signed_distance(pts)[far] < 0, sd[far] < 0)


def test_nearest_close_to_exact(pair):
    mesh, exact, grid = pair
    pts = box_points(mesh, 5000, np.random.default_rng(1))
    a, b = exact.nearest(pts), grid.nearest(pts)
    assert b.face.dtype == np.int64 and b.point.shape == (5000, 3)
    np.testing.assert_allclose(b.normal, mesh.face_normals[b.face])
    np.testing.assert_allclose(b.distance, np.abs(b.signed))
    # the face is the exact one or, within about a cell of an edge, a neighbour
    agree = np.einsum("ij,ij->i", a.normal, b.normal) > 0.999
    assert agree.mean() > 0.85
    pe = np.linalg.norm(a.point - b.point, axis=1)
    assert np.median(pe) < grid.cell / 4


def test_far_points_outside_the_grid(pair):
    mesh, exact, grid = pair
    rng = np.random.default_rng(2)
    pts = mesh.bounds.mean(axis=0) + rng.normal(size=(500, 3)) * 3 * mesh.scale
    g, e = grid.signed_distance(pts), exact.signed_distance(pts)
    outside = np.any((pts < grid._box[0]) | (pts > grid._box[1]), axis=1)
    assert outside.sum() > 100
    assert np.all(g[outside] > 0)
    rel = np.abs(g[outside] - e[outside]) / e[outside]
    assert np.median(rel) < 0.01 and rel.max() < 0.3  # correct-ish far away


def test_sweep_close_to_exact(pair):
    mesh, exact, grid = pair
    rng = np.random.default_rng(3)
    n = 4000
    a = box_points(mesh, n, rng)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    seg = np.stack([a, a + u * rng.uniform(0.1, 0.3, n)[:, None]], axis=1)
    r = 0.005
    se, sg = exact.sweep(seg, r), grid.sweep(seg, r)
    assert (se.hit == sg.hit).mean() > 0.995
    both = se.hit & sg.hit
    err = np.abs(se.distance - sg.distance)[both]
    assert np.median(err) < 1e-4
    assert np.percentile(err, 99) < grid.cell
    np.testing.assert_array_equal(sg.t_first[~sg.hit], 1.0)
    np.testing.assert_array_equal(sg.penetration[~sg.hit], 0.0)
    assert np.percentile(np.abs(se.penetration - sg.penetration), 99) < 2 * grid.cell


def test_sweep_starting_inside_and_culled():
    mesh = trimesh.load(MESHES / "solid_rectangle.stl")
    grid = GridGeometry(mesh, resolution=64)
    seg = np.array([[[0, 0, 0.05], [0, 0, 0.3]], [[5, 5, 5], [5.1, 5, 5]], [[0, 0, 0.3], [0, 0, 0]]])
    res = grid.sweep(seg, 0.005)
    np.testing.assert_array_equal(res.hit, [True, False, True])
    assert res.t_first[0] == 0.0 and res.t_first[1] == 1.0
    assert res.distance[2] == pytest.approx(0.3 - 0.105, abs=grid.cell / 4)


def test_arrays_round_trip():
    mesh = trimesh.load(MESHES / "v_block.stl")
    grid = GridGeometry(mesh, resolution=48)
    again = GridGeometry(mesh, arrays=grid.to_arrays())
    pts = box_points(mesh, 100, np.random.default_rng(4))
    np.testing.assert_array_equal(grid.signed_distance(pts), again.signed_distance(pts))


def test_sweep_radius_beyond_the_grid_margin():
    """A probe larger than the grid's margin traces partly outside the grid (lower bound)."""
    mesh = trimesh.load(MESHES / "v_block.stl")
    exact = ExactGeometry(mesh)
    grid = GridGeometry(mesh, resolution=32, exact=exact)
    r = 0.06
    assert grid.bounds[1][0] + r > grid._box[1][0]
    rng = np.random.default_rng(7)
    a = box_points(mesh, 500, rng, dilate=1.0)
    u = rng.normal(size=(500, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    seg = np.stack([a - 0.15 * u, a + 0.15 * u], axis=1)
    se, sg = exact.sweep(seg, r), grid.sweep(seg, r)
    assert (se.hit == sg.hit).mean() > 0.99
    both = se.hit & sg.hit
    assert np.median(np.abs(se.distance - sg.distance)[both]) < grid.cell / 4
