"""ExactGeometry against an independent, slow brute-force reference (loop over triangles)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from actsense.primitives.geometry import ExactGeometry, MeshGeometry

MESHES = Path(__file__).resolve().parents[1] / "tasks" / "meshes"


def closest_point_on_triangle(p, a, b, c):
    """Ericson, Real-Time Collision Detection 5.1.5, one point and one triangle (floats)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0 and d2 <= 0:
        return a
    bp = p - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        return a + d1 / (d1 - d3) * ab
    cp = p - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        return a + d2 / (d2 - d6) * ac
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        return b + (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b)
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


def brute_nearest(mesh, p):
    """(distance, per-face distances) of one point by looping over every triangle."""
    tris = mesh.triangles
    dists = np.array([np.linalg.norm(p - closest_point_on_triangle(p, *t)) for t in tris])
    return dists.min(), dists


def brute_signed(mesh, pts):
    """Signed distance (negative inside) by brute force; the sign from ray tests (trimesh)."""
    d = np.array([brute_nearest(mesh, p)[0] for p in pts])
    inside = mesh.contains(pts)
    return np.where(inside, -d, d)


def box_points(mesh, n, rng, dilate=0.2):
    lo, hi = mesh.bounds
    c, e = (lo + hi) / 2, (hi - lo) * (1 + dilate)
    return c + (rng.random((n, 3)) - 0.5) * e


@pytest.fixture(scope="module", params=["v_block", "notched_cube", "solid_rectangle"])
def mesh(request):
    return trimesh.load(MESHES / f"{request.param}.stl")


def test_is_a_mesh_geometry(mesh):
    assert isinstance(ExactGeometry(mesh), MeshGeometry)


def test_nearest_matches_brute_force(mesh):
    rng = np.random.default_rng(1)
    pts = box_points(mesh, 150, rng)
    geo = ExactGeometry(mesh)
    res = geo.nearest(pts)
    assert res.distance.shape == (150,) and res.point.shape == (150, 3)
    assert res.face.dtype == np.int64
    for i, p in enumerate(pts):
        dmin, per_face = brute_nearest(mesh, p)
        assert res.distance[i] == pytest.approx(dmin, abs=1e-9)
        # the returned face is a nearest one (ties at edges allowed) ...
        assert per_face[res.face[i]] == pytest.approx(dmin, abs=1e-9)
        # ... the point lies on it, at the returned distance
        q = closest_point_on_triangle(p, *mesh.triangles[res.face[i]])
        assert np.linalg.norm(res.point[i] - q) < 1e-8
    np.testing.assert_allclose(res.normal, mesh.face_normals[res.face], atol=1e-12)


def test_signed_distance_negative_inside(mesh):
    rng = np.random.default_rng(2)
    pts = box_points(mesh, 300, rng)
    geo = ExactGeometry(mesh)
    ref = brute_signed(mesh, pts[:100])
    sd = geo.signed_distance(pts)
    np.testing.assert_allclose(sd[:100], ref, atol=1e-9)
    # the sign agrees with an independent inside test on many points
    inside = mesh.contains(pts)
    assert np.array_equal(sd < 0, inside)
    res = geo.nearest(pts)
    np.testing.assert_allclose(res.signed, sd)


def test_sign_near_edges_and_vertices():
    """Points just off vertices and edges of the notched cube (concave corner included)."""
    mesh = trimesh.load(MESHES / "notched_cube.stl")
    geo = ExactGeometry(mesh)
    rng = np.random.default_rng(3)
    v = mesh.vertices[rng.integers(0, len(mesh.vertices), 400)]
    e = mesh.vertices[mesh.edges_unique[rng.integers(0, len(mesh.edges_unique), 400)]]
    pts = np.concatenate([v, e.mean(axis=1)]) + rng.normal(0, 2e-3, (800, 3))
    assert np.array_equal(geo.signed_distance(pts) < 0, mesh.contains(pts))


def dense_sweep(geo, seg, r, samples=1501):
    """Reference: signed distance sampled densely along the segment (no sphere tracing)."""
    ts = np.linspace(0, 1, samples)
    pts = seg[0] + ts[:, None] * (seg[1] - seg[0])
    sd = geo.signed_distance(pts)  # checked against brute force above
    over = sd < r
    length = np.linalg.norm(seg[1] - seg[0])
    if not over.any():
        return False, 1.0, 0.0, (sd - r).min(), ts
    first = ts[np.argmax(over)]
    return True, first, over.mean() * length, (sd - r).min(), ts


def test_sweep_matches_dense_sampling(mesh):
    rng = np.random.default_rng(4)
    n = 60
    a = box_points(mesh, n, rng)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    seg = np.stack([a, a + u * rng.uniform(0.1, 0.3, n)[:, None]], axis=1)
    r = 0.006
    geo = ExactGeometry(mesh)
    res = geo.sweep(seg, r)
    assert res.hit.dtype == bool and res.t_first.shape == (n,)
    for i in range(n):
        hit, first, pen, min_gap, ts = dense_sweep(geo, seg[i], r)
        length = np.linalg.norm(seg[i, 1] - seg[i, 0])
        step = 1.0 / (len(ts) - 1)
        if abs(min_gap) < 1e-4:
            continue  # grazing within the sampling resolution: either answer is right
        assert res.hit[i] == hit, i
        if hit:
            # the dense first sample is at or just after the exact first contact
            assert first - step - 1e-9 <= res.t_first[i] <= first + 1e-9
            assert res.distance[i] == pytest.approx(res.t_first[i] * length)
            # penetration is (last exit - first entry): an upper bound of the overlap length
            assert res.penetration[i] >= pen - 2 * step * length
        else:
            assert res.t_first[i] == 1.0 and res.penetration[i] == 0.0


def test_sweep_into_v_groove_analytic():
    """A probe lowered into the V groove touches both walls at a height known in closed form."""
    mesh = trimesh.load(MESHES / "v_block.stl")
    geo = ExactGeometry(mesh)
    r = 0.01
    seg = np.array([[[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]], [[0.03, 0.0, 0.1], [0.03, 0.0, 0.0]]])
    res = geo.sweep(seg, r)
    # wall from (y, z) = (0, 0.025) to (0.03, 0.05); centre on y = 0 at distance r from it
    z_contact = 0.025 + r * math.hypot(0.03, 0.025) / 0.03
    assert res.hit.all()
    # contact is declared within HIT_TOL (1e-6 m) of the exact distance: ~2e-6 m along z here
    np.testing.assert_allclose(res.t_first, (0.1 - z_contact) / 0.1, atol=3e-5)
    # the sphere never gets out below: the segment ends inside the block
    np.testing.assert_allclose(res.penetration, z_contact, atol=3e-6)


def test_sweep_starting_inside_or_touching():
    mesh = trimesh.load(MESHES / "solid_rectangle.stl")  # 0.15 x 0.15 x 0.1, z in [0, 0.1]
    geo = ExactGeometry(mesh)
    r = 0.005
    seg = np.array(
        [
            [[0.0, 0.0, 0.05], [0.0, 0.0, 0.3]],  # starts deep inside
            [[0.0, 0.0, 0.103], [0.0, 0.0, 0.3]],  # starts within r of the top face
            [[0.0, 0.0, 0.2], [0.0, 0.0, 0.3]],  # moves away: no contact
            [[0.0, 0.0, 0.3], [0.0, 0.0, 0.2]],  # stops short of the top
            [[0.0, 0.0, 0.3], [0.0, 0.0, 0.05]],  # comes down onto the top
            [[5.0, 5.0, 5.0], [5.1, 5.0, 5.0]],  # far away: culled
            [[0.0, 0.0, 0.2], [0.0, 0.0, 0.2]],  # zero length, outside
            [[0.0, 0.0, 0.05], [0.0, 0.0, 0.05]],  # zero length, inside
        ]
    )
    res = geo.sweep(seg, r)
    np.testing.assert_array_equal(res.hit, [True, True, False, False, True, False, False, True])
    assert res.t_first[0] == 0.0 and res.t_first[1] == 0.0
    np.testing.assert_allclose(res.penetration[0], 0.105 - 0.05, atol=1e-6)
    np.testing.assert_allclose(res.t_first[4], (0.3 - 0.105) / 0.25, atol=1e-6)
    np.testing.assert_allclose(res.distance[4], 0.3 - 0.105, atol=1e-6)
    np.testing.assert_allclose(res.penetration[4], 0.105 - 0.05, atol=1e-6)
    np.testing.assert_array_equal(res.t_first[[2, 3, 5, 6]], 1.0)
    np.testing.assert_array_equal(res.penetration[[2, 3, 5, 6]], 0.0)


def test_grazing_segments_settled_exactly():
    """Segments parallel to a face just outside r: sphere tracing stalls, fcl decides."""
    mesh = trimesh.load(MESHES / "solid_rectangle.stl")
    geo = ExactGeometry(mesh, max_iter=8)
    r = 0.005
    z = 0.1 + r + np.array([-2e-4, 2e-4, 5e-5])
    seg = np.stack(
        [np.column_stack([np.full(3, -0.2), np.zeros(3), z]), np.column_stack([np.full(3, 0.2), np.zeros(3), z])],
        axis=1,
    )
    res = geo.sweep(seg, r)
    np.testing.assert_array_equal(res.hit, [True, False, False])
    # first contact: the sphere reaches the top face's edge x = -0.075 minus the horizontal reach
    reach = math.sqrt(r**2 - (r - 2e-4) ** 2)
    np.testing.assert_allclose(res.t_first[0], (0.2 - 0.075 - reach) / 0.4, atol=5e-5)
    assert res.penetration[0] == pytest.approx(0.15 + 2 * reach, abs=1e-4)


def test_empty_and_bad_shapes():
    geo = ExactGeometry(trimesh.load(MESHES / "solid_rectangle.stl"))
    assert geo.nearest(np.zeros((0, 3))).distance.shape == (0,)
    assert geo.sweep(np.zeros((0, 2, 3)), 0.01).hit.shape == (0,)
    with pytest.raises(ValueError):
        geo.nearest(np.zeros((3, 2)))
    with pytest.raises(ValueError):
        geo.sweep(np.zeros((3, 3)), 0.01)


def test_bound_grid_bounds_are_guaranteed(mesh):
    """The coarse grid's (lower, upper) contain the exact signed distance everywhere."""
    geo = ExactGeometry(mesh, bound_resolution=24)
    rng = np.random.default_rng(5)
    pts = np.concatenate([box_points(mesh, 20000, rng), box_points(mesh, 2000, rng, dilate=4.0)])
    lower, upper = geo.bound_grid.bounds(pts)
    sd = geo.signed_distance(pts)
    assert np.all(lower <= sd + 1e-12) and np.all(sd <= upper + 1e-12)


def test_bound_grid_does_not_change_sweeps(mesh):
    rng = np.random.default_rng(6)
    n = 3000
    a = box_points(mesh, n, rng)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    seg = np.stack([a - u * 0.1, a + u * 0.1], axis=1)
    with_grid = ExactGeometry(mesh, bound_resolution=32).sweep(seg, 0.005)
    without = ExactGeometry(mesh, bound_resolution=None).sweep(seg, 0.005)
    np.testing.assert_array_equal(with_grid.hit, without.hit)
    np.testing.assert_allclose(with_grid.distance, without.distance, atol=1e-5)
    np.testing.assert_allclose(with_grid.penetration, without.penetration, atol=1e-5)


def test_open_mesh_signs_by_winding_number():
    closed = trimesh.load(MESHES / "solid_rectangle.stl")
    mesh = trimesh.Trimesh(closed.vertices, closed.faces[:-1], process=False)  # one hole
    geo = ExactGeometry(mesh)
    assert not geo.closed
    pts = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.3], [0.3, 0.0, 0.05]])
    res = geo.nearest(pts)
    assert res.signed is None
    sd = geo.signed_distance(pts)
    assert sd[0] < 0 < sd[1] and sd[2] > 0
    hit = geo.sweep(np.array([[[0.0, 0.0, 0.05], [0.0, 0.0, 0.3]]]), 0.005)
    assert hit.hit[0] and hit.t_first[0] == 0.0


def test_first_hit_only_matches_the_full_sweep():
    import trimesh as _tm

    from actsense.primitives.geometry import ExactGeometry, GridGeometry

    mesh = _tm.load(MESHES / "v_block.stl")
    rng = np.random.default_rng(5)
    a = rng.uniform(-0.15, 0.15, (500, 3))
    b = a + rng.normal(size=(500, 3)) * 0.1
    seg = np.stack([a, b], axis=1)
    for g in (ExactGeometry(mesh), GridGeometry(mesh)):
        full, first = g.sweep(seg, 0.005), g.sweep(seg, 0.005, penetration=False)
        assert first.penetration is None
        np.testing.assert_array_equal(full.hit, first.hit)
        np.testing.assert_allclose(full.t_first, first.t_first)
