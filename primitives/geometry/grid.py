"""Approximate geometry kernel: a signed distance grid with trilinear lookup.

Build: the exact signed distance and nearest face (``ExactGeometry``) at every node of a
regular grid of cubic cells over the bounding box padded by ``margin`` (default 10 % of the
longest side plus 3 cells), with ``resolution`` cells along the longest padded side (default
128). Stored as float32 distances and int32 face indices: a few MB, cached on disk as npz.

Queries (all pure numpy gathers, no tree walk):
- signed distance: trilinear interpolation of the node values. The error vs exact is a few
  1e-5 m in the median and below ~h/10 at p99 (h = cell size), worst near sharp edges and
  concave corners, where the distance is not smooth; measured in the benchmark and bounded in
  ``tests/test_geometry_grid.py``. Outside the grid: a lower bound, max(d_box + m, s(q) - d_box),
  with d_box the distance to the grid box, q the nearest point of the box and m the smallest
  distance on the box's boundary.
- nearest face: the exact nearest face of the grid node closest to the point; the normal is that
  face's normal (it can be the neighbouring face's within about a cell of an edge), the point is
  p - s * grad(s)/|grad(s)| (the trilinear gradient), within ~the distance error of the surface.
- sweep: sphere tracing on s with steps of at least min(h/2, r) (and h/10); the crossing is interpolated linearly
  between the last two samples, so t_first is within ~the distance error / (L sin(angle)) of exact;
  a graze closer than the distance error can be reported either way.
"""
from __future__ import annotations

import math

import numpy as np
import trimesh

from .base import MeshGeometry, NearestResult, SweepResult
from .exact import ExactGeometry
from .tracing import sphere_trace, sweep_segments

#: Corner offsets of a cell in (i, j, k) order 000, 001, 010, 011, 100, 101, 110, 111.
_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


class GridGeometry(MeshGeometry):
    """Signed distance grid of one mesh (object frame, metres); see the module docstring.

    mesh       : the object
    resolution : cells along the longest side of the padded box (default 128)
    margin     : padding of the bounding box, metres (default 10 % of the longest side + 3 cells)
    exact      : an ExactGeometry of the same mesh to build from (built if not given)
    arrays     : precomputed arrays (from ``to_arrays``, e.g. the disk cache): skips the build
    """

    kind = "grid"

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        resolution: int | None = None,
        margin: float | None = None,
        exact: ExactGeometry | None = None,
        arrays: dict | None = None,
    ):
        self.mesh = mesh
        self.face_normals = np.ascontiguousarray(mesh.face_normals, dtype=np.float64)
        self.bounds = np.asarray(mesh.bounds, dtype=np.float64)
        self.closed = bool(mesh.is_watertight and mesh.is_winding_consistent)
        if arrays is None:
            arrays = self._build(mesh, resolution, margin, exact)
        self._set_arrays(arrays)

    # ------------------------------------------------------------------ build / arrays
    @staticmethod
    def _build(mesh, resolution, margin, exact) -> dict:
        res = int(resolution or 128)
        if res < 8:
            raise ValueError(f"grid resolution must be at least 8 cells, got {res}")
        lo, hi = np.asarray(mesh.bounds, dtype=np.float64)
        longest = float((hi - lo).max())
        if margin is None:
            # margin = 0.1 * longest + 3 h, with h = (longest + 2 margin) / res
            h = 1.2 * longest / (res - 6)
            margin = 0.1 * longest + 3 * h
        else:
            h = (longest + 2 * margin) / res
        origin = lo - margin
        shape = np.ceil((hi - lo + 2 * margin) / h).astype(np.int64) + 1
        axes = [origin[i] + h * np.arange(shape[i]) for i in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        exact = exact or ExactGeometry(mesh)
        near = exact.nearest(nodes)
        sd = near.signed if near.signed is not None else exact.signed_distance(nodes)
        return {
            "origin": origin,
            "cell": np.float64(h),
            "shape": shape,
            "sdf": sd.astype(np.float32).reshape(shape),
            "face": near.face.astype(np.int32).reshape(shape),
        }

    def _set_arrays(self, arrays: dict) -> None:
        self.origin = np.asarray(arrays["origin"], dtype=np.float64)
        self.cell = float(arrays["cell"])
        self.shape = np.asarray(arrays["shape"], dtype=np.int64)
        self.sdf = np.ascontiguousarray(arrays["sdf"], dtype=np.float32)
        self.face_grid = np.ascontiguousarray(arrays["face"], dtype=np.int32)
        self._flat = self.sdf.ravel()
        self._flat_face = self.face_grid.ravel()
        nx, ny, nz = (int(v) for v in self.shape)
        self._strides = np.array([ny * nz, nz, 1], dtype=np.int64)
        self._offsets = _CORNERS @ self._strides  # (8,)
        self._upper = self.shape - 1  # node index bounds
        self._box = np.stack([self.origin, self.origin + self.cell * self._upper])
        bd = np.concatenate(
            [np.abs(self.sdf[[0, -1]]).ravel(), np.abs(self.sdf[:, [0, -1]]).ravel(),
             np.abs(self.sdf[:, :, [0, -1]]).ravel()]
        )
        self._boundary_min = float(bd.min())

    def to_arrays(self) -> dict:
        """The grid's arrays (numpy), enough to rebuild it with ``GridGeometry(mesh, arrays=...)``."""
        return {
            "origin": self.origin,
            "cell": np.float64(self.cell),
            "shape": self.shape,
            "sdf": self.sdf,
            "face": self.face_grid,
        }

    @property
    def nbytes(self) -> int:
        return int(self.sdf.nbytes + self.face_grid.nbytes)

    # ------------------------------------------------------------------ lookup
    def _lookup(self, p: np.ndarray, gradient: bool = False):
        """Trilinear s(p) (N,), distance to the grid box (N,) or None when all points are inside
        it, and with ``gradient``: the nearest node's flat index (N,) and the gradient (N, 3)."""
        g = (p - self.origin) * (1.0 / self.cell)
        gc = np.clip(g, 0.0, self._upper)
        i = np.minimum(gc.astype(np.int64), self._upper - 1)
        f = gc - i
        st = self._strides
        base = i[:, 0] * st[0] + i[:, 1] * st[1] + i[:, 2]
        c = self._flat[base[:, None] + self._offsets]  # (N, 8) float32
        fx, fy, fz = f[:, 0], f[:, 1:2], f[:, 2:3]
        cz = c[:, 0::2] + (c[:, 1::2] - c[:, 0::2]) * fz  # (N, 4): 00, 01, 10, 11 in (x, y)
        cy = cz[:, 0::2] + (cz[:, 1::2] - cz[:, 0::2]) * fy  # (N, 2): x = 0, 1
        s = cy[:, 0] + (cy[:, 1] - cy[:, 0]) * fx
        out = g - gc
        dbox = None
        if out.any():
            dbox = np.sqrt(np.einsum("ij,ij->i", out, out)) * self.cell
        if not gradient:
            return s, dbox, None, None
        node = np.rint(gc).astype(np.int64) @ st
        gx = cy[:, 1] - cy[:, 0]
        cyz = cz[:, 1::2] - cz[:, 0::2]  # d/dy at x = 0, 1 (per unit fy)
        gy = cyz[:, 0] + (cyz[:, 1] - cyz[:, 0]) * fx
        dz = c[:, 1::2] - c[:, 0::2]  # (N, 4) d/dz at the (x, y) corners
        dzy = dz[:, 0::2] + (dz[:, 1::2] - dz[:, 0::2]) * fy
        gz = dzy[:, 0] + (dzy[:, 1] - dzy[:, 0]) * fx
        return s, dbox, node, np.stack([gx, gy, gz], axis=1) * (1.0 / self.cell)

    def _outside(self, s: np.ndarray, dbox: np.ndarray) -> np.ndarray:
        """Lower-bound fallback for points outside the grid box."""
        if dbox is None:
            return s
        far = dbox > 0
        if far.any():
            s = s.copy()
            s[far] = np.maximum(dbox[far] + self._boundary_min, s[far] - dbox[far])
        return s

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """points : (N, 3) -> (N,) approximate signed distance, metres, negative inside."""
        p = _as_points(points)
        s, dbox, _, _ = self._lookup(p)
        return self._outside(s, dbox)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """points : (N, 3) -> (N,) approximate unsigned distance, metres."""
        return np.abs(self.signed_distance(points))

    def nearest(self, points: np.ndarray) -> NearestResult:
        """points : (N, 3) -> approximate NearestResult (see the module docstring for errors)."""
        p = _as_points(points)
        s, dbox, node, grad = self._lookup(p, gradient=True)
        s = self._outside(s, dbox)
        face = self._flat_face[node].astype(np.int64)
        normal = self.face_normals[face]
        gn = np.sqrt(np.einsum("ij,ij->i", grad, grad))
        # where the gradient vanishes (medial axis) fall back on the face normal
        direction = np.where(gn[:, None] > 1e-6, grad / np.maximum(gn, 1e-300)[:, None], normal)
        point = p - s[:, None] * direction
        return NearestResult(np.abs(s), face, point, normal, s if self.closed else None)

    # ------------------------------------------------------------------ sweeps
    def sweep(self, segments: np.ndarray, radius: float) -> SweepResult:
        """Approximate first contact of a sphere of ``radius`` moving along each segment.

        segments : (N, 2, 3) float, metres, object frame; radius : metres. Same semantics as
        ``ExactGeometry.sweep`` (penetration is an upper bound across re-entries).
        """
        return sweep_segments(segments, radius, self.bounds, self._trace)

    def _trace(self, p0, p1, t_in, t_out, r):
        # at most r (the dilated solid is at least 2r thick), at least h/10 (bounded iterations)
        min_step = max(min(0.5 * self.cell, r), 0.1 * self.cell)
        span = (np.maximum(t_out - t_in, 0.0) * np.linalg.norm(p1 - p0, axis=1)).max(initial=0.0)
        max_iter = int(math.ceil(span / min_step)) + 3
        hit, t, _ = sphere_trace(
            p0, p1, t_in, t_out, r, self.signed_distance, self.signed_distance,
            tol=0.0, min_step=min_step, max_iter=max_iter,
        )
        return hit, t


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be shaped (N, 3), got {p.shape}")
    return p
