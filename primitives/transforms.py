"""Poses as (N, 6) vectors [x, y, z, roll, pitch, yaw] and as (N, 4, 4) matrices.

Convention: object frame -> world frame, R = Rz(yaw) Ry(pitch) Rx(roll), p_world = R p_obj + t.
"""

from __future__ import annotations

import numpy as np


def rotation_matrices(rpy: np.ndarray) -> np.ndarray:
    """rpy : (N, 3) roll, pitch, yaw in radians -> (N, 3, 3) rotations Rz Ry Rx.

    With roll or pitch, numpy's cosines and sines and then the nine entries' products in one
    compiled pass when the compiled kernels are on (bit for bit ``rotation_matrices_numpy``:
    the same products in the same order; numpy's intermediate (N,) arrays and strided writes
    cost more than the cosines)."""
    rpy = np.atleast_2d(rpy)
    if rpy.ndim == 2 and rpy.shape[0] > 1 and rpy[:, :2].any():
        from actsense.primitives.geometry import compiled  # numba, loaded on first use

        if compiled.enabled():
            return compiled.rotation_fill(np.cos(rpy.T).T, np.sin(rpy.T).T)
    return rotation_matrices_numpy(rpy)


def rotation_matrices_numpy(rpy: np.ndarray) -> np.ndarray:
    """``rotation_matrices`` in numpy (the compiled pass's reference)."""
    rpy = np.atleast_2d(rpy)
    if not rpy[:, :2].any():  # resting on the table: a yaw about z alone
        cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
        R = np.zeros((rpy.shape[0], 3, 3))
        R[:, 0, 0] = cy
        R[:, 0, 1] = -sy
        R[:, 1, 0] = sy
        R[:, 1, 1] = cy
        R[:, 2, 2] = 1.0
        return R
    cr, cp, cy = np.cos(rpy.T)
    sr, sp, sy = np.sin(rpy.T)
    R = np.empty((rpy.shape[0], 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return R


def pose_matrices(poses: np.ndarray) -> np.ndarray:
    """poses : (N, 6) -> (N, 4, 4) homogeneous object-to-world transforms."""
    poses = np.atleast_2d(poses)
    T = np.zeros((poses.shape[0], 4, 4))
    T[:, :3, :3] = rotation_matrices(poses[:, 3:6])
    T[:, :3, 3] = poses[:, :3]
    T[:, 3, 3] = 1.0
    return T


class ObjectFrames:
    """N object frames of (N, 6) poses with what the world -> object transforms need computed
    once: a likelihood moves a path, a contact point, a normal and a direction into the same
    frames, and the cosine and sine of N yaws cost more than the rotations they serve.

    poses : (N, 6) -> t (N, 3) translations; yaw_only (no roll or pitch: a part resting on the
    table); cos, sin (N,) of the yaw when yaw_only, else R (N, 3, 3) (``rotation_matrices``).
    """

    __slots__ = ("rpy", "t", "yaw_only", "cos", "sin", "R", "_zeros")

    def __init__(self, poses: np.ndarray) -> None:
        poses = np.atleast_2d(np.asarray(poses, dtype=float))
        self.rpy = poses[:, 3:6]
        self.t = np.ascontiguousarray(poses[:, :3])
        self.yaw_only = not self.rpy[:, :2].any()
        self.cos = self.sin = self.R = None
        if self.yaw_only:
            self.cos = np.cos(self.rpy[:, 2])
            self.sin = np.sin(self.rpy[:, 2])
        else:
            self.R = rotation_matrices(self.rpy)
        self._zeros = None

    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def zeros(self) -> np.ndarray:
        """(N, 3) zero translations (for directions)."""
        if self._zeros is None:
            self._zeros = np.zeros((len(self), 3))
        return self._zeros


def object_frames(poses: "np.ndarray | ObjectFrames") -> ObjectFrames:
    """``ObjectFrames`` of (N, 6) poses (frames already made are returned as they are)."""
    return poses if isinstance(poses, ObjectFrames) else ObjectFrames(poses)


def _rotate_into(d: np.ndarray, frames: ObjectFrames) -> np.ndarray:
    """Row vectors d (N, M, 3) times each frame's rotation R_n: R^T d, into the object frames.

    Resting on the table (no roll or pitch) the yaw rotation is applied component-wise, a few
    elementwise passes instead of N small matrix products (the same values as ``d @ R`` up to
    rounding, |diff| ~1e-16 m).
    """
    if frames.yaw_only:
        c = frames.cos[:, None]
        s = frames.sin[:, None]
        x, y = d[..., 0], d[..., 1]
        out = np.empty(d.shape)
        out[..., 0] = x * c + y * s
        out[..., 1] = y * c - x * s
        out[..., 2] = d[..., 2]
        return out
    return np.matmul(d, frames.R)  # row vectors: (p - t) R = (R^T (p - t))^T


def _compiled(points: np.ndarray, t: np.ndarray, frames: ObjectFrames, layout: str) -> np.ndarray | None:
    """The transform as one compiled loop (geometry.compiled); None when it does not apply.

    Yaw-only frames: ``compiled.yaw_object_frame``, the same arithmetic as ``_rotate_into``'s
    component-wise path. Frames with roll or pitch: ``compiled.frame_rotate``, used only where
    it reproduces numpy's matmul to the bit on this machine (checked once per row count)."""
    from actsense.primitives.geometry import compiled  # the kernels' switch (numba, loaded on first use)

    if not compiled.enabled():
        return None
    if frames.yaw_only:
        return compiled.yaw_object_frame(points, t, frames.cos, frames.sin)
    if points.ndim != 2 or points.shape[0] == 0:
        return None
    return compiled.frame_rotate(points, t, frames.R, layout)


def to_object_frame(points: np.ndarray, poses: "np.ndarray | ObjectFrames") -> np.ndarray:
    """World points into every particle's object frame.

    points : (M, 3) metres, world; poses : (N, 6) or their ``ObjectFrames`` -> (N, M, 3)
    metres, object frames.
    """
    frames = object_frames(poses)
    pts = np.ascontiguousarray(points, dtype=float)
    out = _compiled(pts, frames.t, frames, "points")
    if out is not None:
        return out
    d = pts[None, :, :] - frames.t[:, None, :]
    return _rotate_into(d, frames)


def vectors_to_object_frame(vectors: np.ndarray, poses: "np.ndarray | ObjectFrames") -> np.ndarray:
    """World directions (M, 3) into every particle's object frame -> (N, M, 3); poses (N, 6)
    or their ``ObjectFrames``."""
    frames = object_frames(poses)
    v = np.ascontiguousarray(vectors, dtype=float)
    out = _compiled(v, frames.zeros, frames, "vectors")
    if out is not None:
        return out
    return _rotate_into(np.broadcast_to(v[None, :, :], (len(frames),) + v.shape), frames)


def to_world_frame(points: np.ndarray, poses: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
    """Object-frame points (M, 3) under every pose (N, 6) -> (N, M, 3) world; R: the poses'
    ``rotation_matrices`` when already made (an ``ObjectFrames``' R)."""
    if R is None:
        R = rotation_matrices(poses[:, 3:6])
    return np.einsum("nij,mj->nmi", R, np.asarray(points, dtype=float)) + poses[:, None, :3]


def frames_to_world(points: np.ndarray, frames: ObjectFrames) -> np.ndarray:
    """Object-frame points (M, 3) under every frame -> (N, M, 3) world: ``to_world_frame`` of
    the frames' poses, the same values. Yaw-only frames from their cosines and sines, the
    rotation's products summed as the matrix product sums them (c x - s y + 0 z, s x + c y +
    0 z, 0 x + 0 y + z), without building the (N, 3, 3) rotations."""
    p = np.asarray(points, dtype=float)
    if not frames.yaw_only:
        return np.einsum("nij,mj->nmi", frames.R, p) + frames.t[:, None, :]
    c, s, t = frames.cos[:, None], frames.sin[:, None], frames.t
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    out = np.empty((len(frames), len(p), 3))
    out[..., 0] = (c * x - s * y + 0.0 * z) + t[:, None, 0]
    out[..., 1] = (s * x + c * y + 0.0 * z) + t[:, None, 1]
    out[..., 2] = ((0.0 * x + 0.0 * y) + z)[None, :] + t[:, None, 2]
    return out


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def rpy_from_matrices(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) roll, pitch, yaw with R = Rz(yaw) Ry(pitch) Rx(roll).

    At pitch = +-pi/2 (a part lying on a side face: roll and yaw turn about the same axis) the
    roll is taken as 0 and the whole turn as yaw, so rotation_matrices gives R back.
    """
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    s = np.clip(-R[:, 2, 0], -1.0, 1.0)
    pitch = np.arcsin(s)
    lock = np.abs(s) > 1.0 - 1e-12
    roll = np.where(lock, 0.0, np.arctan2(R[:, 2, 1], R[:, 2, 2]))
    yaw = np.where(lock, np.arctan2(-R[:, 0, 1], R[:, 1, 1]), np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    return np.stack([roll, pitch, yaw], axis=1)
