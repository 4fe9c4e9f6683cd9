"""Approximate geometry kernel: a signed distance grid with trilinear lookup.

Build: the exact signed distance and nearest face (``ExactGeometry``) at every node of a
regular grid of cubic cells over the bounding box padded by ``margin`` (default 10 % of the
longest side plus 3 cells), with ``resolution`` cells along the longest padded side (default
128). Stored as float32 distances and int32 face indices: a few MB, cached on disk as npz.

Queries (no tree walk): compiled loops over rows (numba, ``compiled.py``: one trilinear lookup
per point, one sphere trace per segment, parallel for large batches), or the numpy gathers and
masks below when numba is missing or ``compiled.ENABLED`` is False; the two agree to rounding
(tests/test_geometry_compiled.py states the tolerances). Errors vs ExactGeometry, measured over points
uniform in the bounding box dilated by 20 % (benchmark; bounded in tests/test_geometry_grid.py):
- signed distance: trilinear interpolation of the node values. |error| median ~1e-5 m, p99
  ~h/4 (about 1.0 mm on feature_part, h = 4.4 mm, and on counter_stress, h = 2.9 mm), never more
  than sqrt(3) h; worst near sharp edges, concave corners and the medial axis, where the
  distance is not smooth. Outside the grid box: |p - z| with z = q - s(q) grad(s)(q)/|.|, q the
  nearest point of the box (exact while z stays p's nearest point), clamped into the interval
  the Lipschitz bound guarantees, [max(d_box + m, s(q) - d_box), s(q) + d_box] (d_box: distance
  to the box; m: the smallest |s| on its boundary); see ``DistanceGrid.outside``.
- nearest face: the exact nearest face of the grid node closest to the point; its normal is
  that face's normal (about 90 % agree with exact within 1 degree; the rest are neighbouring
  faces within about a cell of an edge, or coplanar twins); the point is
  p - s * grad(s) / |grad(s)| (trilinear gradient): median error ~0.1 mm, p99 ~h to 4h at
  edges and corners.
- sweep: sphere tracing on s with steps of at least min(h/2, r) (and h/10); the crossing is
  interpolated linearly between the last two samples. First-contact distance: median error
  ~0, p99 ~1 mm; hit/miss agrees with exact on > 99.7 % of segments (the rest graze within the
  distance error); penetration p99 ~1.5 mm.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from actsense.primitives.geometry import compiled
from actsense.primitives.geometry.base import MeshGeometry, NearestResult, SweepResult
from actsense.primitives.geometry.distance_grid import DistanceGrid, build_node_values, grid_layout
from actsense.primitives.geometry.exact import ExactGeometry
from actsense.primitives.geometry.tracing import as_segments, sphere_trace, sweep_segments

if TYPE_CHECKING:
    import trimesh

    from actsense.primitives.geometry.surface import Surface


class GridGeometry(MeshGeometry):
    """Signed distance grid of one mesh (object frame, metres); see the module docstring.

    mesh       : the object
    resolution : cells along the longest side of the padded box (default 128)
    margin     : padding of the bounding box, metres (default 10 % of the longest side + 3 cells)
    exact      : an ExactGeometry of the same mesh to build from (built if not given)
    arrays     : precomputed arrays (from ``to_arrays``, e.g. the disk cache): skips the build
    """

    kind = "grid"
    #: The numpy tracer's dense finish (``sphere_trace``'s dense_tail); 0 traces every segment
    #: to its end as the compiled tracer does (the tests compare the two that way).
    dense_tail = 64

    def __init__(
        self,
        mesh: trimesh.Trimesh | Surface,
        resolution: int | None = None,
        margin: float | None = None,
        exact: ExactGeometry | None = None,
        arrays: dict | None = None,
    ):
        self.mesh = mesh
        # a read-only copy: one argument type for the compiled kernels, whatever the mesh holds
        self.face_normals = np.array(mesh.face_normals, dtype=np.float64, order="C")
        self.face_normals.setflags(write=False)
        self.bounds = np.asarray(mesh.bounds, dtype=np.float64)
        self.closed = bool(mesh.is_watertight and mesh.is_winding_consistent)
        if arrays is None:
            arrays = self._build(mesh, resolution, margin, exact)
        self._set_arrays(arrays)

    # ------------------------------------------------------------------ build / arrays
    @staticmethod
    def _build(mesh, resolution, margin, exact) -> dict:
        origin, h, shape = grid_layout(mesh.bounds, int(resolution or 128), margin)
        exact = exact or ExactGeometry(mesh)

        def evaluate(nodes):
            near = exact.nearest(nodes)
            sd = near.signed if near.signed is not None else exact.signed_distance(nodes)
            return sd.astype(np.float32), near.face.astype(np.int32)

        sdf, face = build_node_values(origin, h, shape, evaluate)
        return {"origin": origin, "cell": np.float64(h), "shape": shape, "sdf": sdf, "face": face}

    def _set_arrays(self, arrays: dict) -> None:
        self.grid = DistanceGrid(arrays["origin"], float(arrays["cell"]), arrays["sdf"])
        self.origin, self.cell, self.shape = self.grid.origin, self.grid.cell, self.grid.shape
        self.sdf = self.grid.sdf
        self.face_grid = np.ascontiguousarray(arrays["face"], dtype=np.int32)
        if self.face_grid.shape != self.sdf.shape:
            raise ValueError("grid arrays disagree in shape")
        self._flat_face = self.face_grid.ravel()
        self._box = self.grid.box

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
    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """points : (N, 3) -> (N,) approximate signed distance, metres, negative inside."""
        p = _as_points(points)
        if compiled.enabled():
            return compiled.grid_signed(self.grid, p)
        return self.grid.signed(p)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """points : (N, 3) -> (N,) approximate unsigned distance, metres."""
        return np.abs(self.signed_distance(points))

    def nearest(self, points: np.ndarray) -> NearestResult:
        """points : (N, 3) -> approximate NearestResult (see the module docstring for errors)."""
        p = _as_points(points)
        if compiled.enabled():
            s, face, point, normal = compiled.grid_nearest(self.grid, p, self._flat_face, self.face_normals)
            return NearestResult(np.abs(s), face, point, normal, s if self.closed else None)
        s, dbox, node, grad = self.grid.lookup(p, gradient=True)
        s = self.grid.outside(p, s.astype(np.float64), dbox)
        face = self._flat_face[node].astype(np.int64)
        normal = self.face_normals[face]
        gn = np.sqrt(np.einsum("ij,ij->i", grad, grad))
        # where the gradient vanishes (medial axis) fall back on the face normal
        direction = np.where(gn[:, None] > 1e-6, grad / np.maximum(gn, 1e-300)[:, None], normal)
        point = p - s[:, None] * direction
        return NearestResult(np.abs(s), face, point, normal, s if self.closed else None)

    # ------------------------------------------------------------------ sweeps
    def sweep(self, segments: np.ndarray, radius: float, penetration: bool = True) -> SweepResult:
        """Approximate first contact of a sphere of ``radius`` moving along each segment.

        segments : (N, 2, 3) float, metres, object frame; radius : metres. Same semantics as
        ``ExactGeometry.sweep`` (penetration is an upper bound across re-entries).
        """
        if compiled.enabled():
            seg = as_segments(segments)
            r = float(radius)
            out = compiled.grid_sweep(self.grid, seg, r, self.bounds, self._min_step(r), not self._traces_in_box(r))
            res = SweepResult(*out)
            return res if penetration else res._replace(penetration=None)
        return sweep_segments(segments, radius, self.bounds, self._trace, penetration)

    def sweep_path(self, points: np.ndarray, radius: float, penetration: bool = True) -> SweepResult:
        """``MeshGeometry.sweep_path``: the compiled loops read the (N, K+1, 3) paths in place."""
        pts = np.asarray(points, dtype=np.float64)
        if not compiled.enabled() or pts.ndim != 3 or pts.shape[1] < 2 or pts.shape[2] != 3:
            return super().sweep_path(points, radius, penetration)
        r = float(radius)
        out = compiled.grid_sweep_path(self.grid, pts, r, self.bounds, self._min_step(r), not self._traces_in_box(r))
        res = SweepResult(*out)
        return res if penetration else res._replace(penetration=None)

    def _min_step(self, r: float) -> float:
        # at most r (the dilated solid is at least 2r thick), at least h/10 (bounded iterations)
        return max(min(0.5 * self.cell, r), 0.1 * self.cell)

    def _traces_in_box(self, r: float) -> bool:
        """True when the mesh's box dilated by r lies in the grid box (tracing never leaves it)."""
        pad = r + 1e-9
        return bool(np.all(self.bounds[0] - pad >= self._box[0]) and np.all(self.bounds[1] + pad <= self._box[1]))

    def _trace(self, p0, p1, t_in, t_out, r):
        """The numpy tracer (``compiled.ENABLED`` False or numba missing)."""
        min_step = self._min_step(r)
        span = (np.maximum(t_out - t_in, 0.0) * np.linalg.norm(p1 - p0, axis=1)).max(initial=0.0)
        max_iter = int(math.ceil(span / min_step)) + 3
        # tracing stays in the box: the plain trilinear value; else the extrapolation outside it
        fn = self.grid.signed_in_box if self._traces_in_box(r) else self._signed_numpy
        hit, t, _ = sphere_trace(
            p0,
            p1,
            t_in,
            t_out,
            r,
            fn,
            fn,
            tol=0.0,
            min_step=min_step,
            max_iter=max_iter,
            dense_tail=self.dense_tail,
        )
        return hit, t

    def _signed_numpy(self, p: np.ndarray) -> np.ndarray:
        return self.grid.signed(p)


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be shaped (N, 3), got {p.shape}")
    return p
