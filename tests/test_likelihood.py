"""The vectorised measurement model (Eqs. 5-17) against a slow, looped, independent reference.

The reference uses trimesh only (per-particle transforms from trimesh.transformations, dense
sampling of the path with trimesh's signed distance, trimesh's closest point), never the
project's kernel or transforms.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from actsense.primitives.actions import GuardedMove, Observation
from actsense.primitives.inference import MeasurementModel

R = 0.005


def _matrix(pose):
    x, y, z, roll, pitch, yaw = pose
    T = trimesh.transformations.euler_matrix(roll, pitch, yaw, "sxyz")
    T[:3, 3] = [x, y, z]
    return T


def _reference_log_free(mesh, path, pose, mm, step=2e-4):
    """Dense sampling of the probe centre along the path: penetration = length within r of the solid."""
    Tinv = np.linalg.inv(_matrix(pose))
    pts = []
    for a, b in zip(path[:-1], path[1:]):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        t = (np.arange(n) + 0.5) / n
        pts.append(a + t[:, None] * (b - a))
    pts = np.vstack(pts)
    lengths = np.concatenate(
        [
            np.full(
                max(int(np.ceil(np.linalg.norm(b - a) / step)), 1),
                np.linalg.norm(b - a) / max(int(np.ceil(np.linalg.norm(b - a) / step)), 1),
            )
            for a, b in zip(path[:-1], path[1:])
        ]
    )
    local = trimesh.transform_points(pts, Tinv)
    sd = -trimesh.proximity.signed_distance(mesh, local)  # trimesh: positive inside; flip
    pen = float(np.sum(lengths[sd < R]))
    if pen == 0.0:
        return np.log1p(-mm.beta), pen
    return float(np.log(mm.alpha_min + (1 - mm.alpha_min) * np.exp(-pen / mm.alpha_length))), pen


def _poses(rng, n, centre=(0.5, 0.0)):
    p = np.zeros((n, 6))
    p[:, 0] = centre[0] + rng.uniform(-0.05, 0.05, n)
    p[:, 1] = centre[1] + rng.uniform(-0.05, 0.05, n)
    p[:, 5] = rng.uniform(-0.5, 0.5, n)
    return p


def test_no_contact_likelihood_matches_dense_reference(solid_rectangle, rng):
    mm = MeasurementModel()
    poses = _poses(rng, 60)
    # approach from above, then a horizontal sweep through the region of the object
    path = np.array([[0.38, 0.1, 0.3], [0.38, 0.1, 0.05], [0.62, 0.1, 0.05]])
    move = GuardedMove(path, np.array([0.25, 0.05]))
    obs = Observation(False, path[-1])
    ll, m2 = mm.log_likelihood(solid_rectangle, "exact", move, obs, poses, R)
    assert m2 is None
    ref = np.array([_reference_log_free(solid_rectangle.mesh, path, p, mm)[0] for p in poses])
    hit = ref < np.log1p(-mm.beta) - 1e-12
    assert hit.any() and (~hit).any(), "the test needs both hits and misses"
    # misses agree exactly; penetrations agree to the reference's sampling step
    assert np.array_equal(ll > np.log1p(-mm.beta) - 1e-12, ~hit)
    # a 0.5 mm error in l moves log alpha(l) by at most 0.5e-3 / alpha_length = 0.1
    np.testing.assert_allclose(ll, ref, atol=0.1)


def test_contact_likelihood_matches_looped_reference(v_block, rng):
    mm = MeasurementModel(sigma_p=0.005, sigma_n=0.1, normal_outlier=0.0)  # Eq. 13 exactly
    poses = _poses(rng, 60)  # each one against the reference: about half touch the part before the stop
    # a touch on the +x side that stopped at x = 0.59
    path = np.array([[0.65, 0.0, 0.3], [0.65, 0.0, 0.03], [0.55, 0.0, 0.03]])
    stop = np.array([0.59, 0.0, 0.03])
    z_p = stop - np.array([R, 0, 0])
    z_n = np.array([1.0, 0.0, 0.0])
    move = GuardedMove(path, np.array([0.25, 0.05]))
    obs = Observation(True, stop, z_p, z_n, travelled=0.27 + 0.06)
    ll, m2 = mm.log_likelihood(v_block, "exact", move, obs, poses, R)
    d, dn = mm.touch_residuals(v_block, "exact", z_p, z_n, poses)
    executed = np.vstack([path[:2], stop])
    mesh = v_block.mesh
    penetrated = 0
    for i, pose in enumerate(poses):
        Tinv = np.linalg.inv(_matrix(pose))
        p_local = trimesh.transform_points(z_p[None], Tinv)
        _, dist, _ = trimesh.proximity.closest_point(mesh, p_local)
        assert d[i] == pytest.approx(dist[0], abs=1e-6)  # Eq. 12's distance to f*
        # Eq. 13 with f* the nearest face (Eq. 16); faces tied for nearest may each be f*
        n_local = Tinv[:3, :3] @ z_n
        per_face = trimesh.triangles.closest_point(mesh.triangles, np.repeat(p_local, len(mesh.faces), axis=0))
        face_d = np.linalg.norm(per_face - p_local, axis=1)
        tied = np.flatnonzero(face_d <= dist[0] + 1e-6)
        options = np.linalg.norm(n_local - mesh.face_normals[tied], axis=1)
        assert np.min(np.abs(options - dn[i])) < 1e-6
        log_free, pen = _reference_log_free(mesh, executed, pose, mm)
        penetrated += pen > 0
        expected = log_free - 0.5 * ((d[i] / mm.sigma_p) ** 2 + (dn[i] / mm.sigma_n) ** 2)
        assert ll[i] == pytest.approx(expected, abs=0.05)
    assert 0 < penetrated < len(poses), "the test needs paths that pass through the part before the stop and clear ones"


def test_residuals_exact_for_particles_on_the_truth(v_block):
    """A particle at the true pose explains a noise-free touch: d = 0, n* = z_n."""
    mm = MeasurementModel()
    pose = np.array([[0.5, 0.0, 0.0, 0.0, 0.0, 0.3]])
    T = _matrix(pose[0])
    # the +x face of the v-block (x = 0.0875), at y = 0, z = 0.02, in the world
    p_world = (T @ [0.0875, 0.0, 0.02, 1.0])[:3]
    n_world = T[:3, :3] @ [1.0, 0.0, 0.0]
    d, dn = mm.touch_residuals(v_block, "exact", p_world, n_world, pose)
    assert d[0] == pytest.approx(0.0, abs=1e-7)
    assert dn[0] == pytest.approx(0.0, abs=1e-7)


def test_normal_outlier_term_bounds_the_cost_of_a_bad_normal():
    mm = MeasurementModel(sigma_n=0.1, normal_outlier=0.01)
    dn = np.array([0.0, 0.1, 2.0])
    got = mm.log_normal_term(dn)
    expected = np.log(0.99 * np.exp(-0.5 * (dn / 0.1) ** 2) + 0.01)
    np.testing.assert_allclose(got, expected)
    assert got[-1] > np.log(0.01) - 1e-9  # a flipped normal costs at most -log(0.01) nats


def test_log_free_where_is_the_where_of_log_alpha_to_the_bit():
    """alpha's exponential and logarithm taken only where a path penetrates: the same values as
    np.where over every element, for none, some and all penetrated, in 1-D and 2-D."""
    mm = MeasurementModel()
    rng = np.random.default_rng(9)
    pen = rng.exponential(0.004, size=(40, 25))
    for share in (0.0, 0.3, 1.0):
        mask = rng.random(pen.shape) < share
        for p, m in ((pen, mask), (pen[:, 0], mask[:, 0])):
            want = np.where(m, mm.log_alpha(p), np.log1p(-mm.beta))
            got = mm.log_free_where(m, p)
            assert got.dtype == want.dtype and np.array_equal(got.view(np.uint64), want.view(np.uint64))
