"""Pose transforms against trimesh's, including the yaw-only fast path."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from actsense.primitives.transforms import pose_matrices, to_object_frame, to_world_frame, vectors_to_object_frame


def _trimesh_matrix(p):
    T = trimesh.transformations.euler_matrix(p[3], p[4], p[5], "sxyz")
    T[:3, 3] = p[:3]
    return T


def test_transforms_match_trimesh(rng):
    for tilt in (True, False):
        poses = rng.normal(size=(40, 6))
        if not tilt:
            poses[:, 3:5] = 0.0
        pts = rng.normal(size=(5, 3))
        ours = pose_matrices(poses)
        for p, T in zip(poses, ours):
            np.testing.assert_allclose(T, _trimesh_matrix(p), atol=1e-12)
        local = to_object_frame(pts, poses)
        back = to_world_frame(local[0], poses[:1])[0]
        np.testing.assert_allclose(back, pts, atol=1e-12)
        for i, p in enumerate(poses):
            Tinv = np.linalg.inv(_trimesh_matrix(p))
            np.testing.assert_allclose(local[i], trimesh.transform_points(pts, Tinv), atol=1e-12)
            np.testing.assert_allclose(vectors_to_object_frame(pts, poses)[i], pts @ Tinv[:3, :3].T, atol=1e-12)


@pytest.mark.parametrize("tilted", [False, True])
@pytest.mark.parametrize("m", [1, 3])
def test_frames_to_world_is_to_world_frame_to_the_bit(tilted, m):
    """A belief's target points come from its kept frames (yaw-only: the cosines and sines,
    without the (N, 3, 3) rotations); the values are ``to_world_frame``'s, bit for bit."""
    from actsense.primitives.transforms import ObjectFrames, frames_to_world, to_world_frame

    rng = np.random.default_rng(7)
    poses = rng.normal(size=(5000, 6))
    poses[:, 5] = rng.uniform(-4.0, 4.0, 5000)
    if not tilted:
        poses[:, 3:5] = 0.0
    pts = rng.normal(scale=0.1, size=(m, 3))
    pts[0, 2] = 0.0  # a point on the table plane
    want = to_world_frame(pts, poses)
    got = frames_to_world(pts, ObjectFrames(poses))
    assert got.shape == want.shape == (5000, m, 3)
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
