"""Exact geometry kernel: libigl AABB tree, pseudonormal signs, sphere tracing on exact distance.

Nearest face and closest point come from ``igl.AABB.squared_distance`` (exact, float64). On
meshes of >= 500 faces with long edges, the tree may be built on a copy whose long triangles
are split (``subdivide_to_size``): the split triangles cover exactly the same surface, so
distances and closest points are unchanged and each sub-triangle maps back to its original
face, but the boxes are tighter; the split is kept only when it cuts the counted work of a
tree search (``tree_visits`` at fixed points: a count, not a timing, so the choice never
depends on the machine's load; low-poly meshes search slower split, so they keep their own
tree). Queries are sorted along a coarse cell key before the tree walk, for cache locality;
the answer is returned in the caller's order. docs/performance.md gives the speed-ups.

Sign (closed meshes): the angle-weighted pseudonormal of the closest feature (face, edge or
vertex; Baerentzen and Aanaes 2005), sign(dot(p - c, n_pseudo)), exact for closed,
consistently wound meshes. Open meshes: the generalized winding number (> 0.5 is inside).
Convention: NEGATIVE inside (trimesh's ``signed_distance`` is the opposite).

Sweeps: sphere tracing of the probe centre (see ``tracing.py``), culled to the bounding box
dilated by r. A coarse grid of exact distances (``DistanceGrid``, 64 cells on the longest side)
gives guaranteed bounds that replace exact queries far from the surface and decide starts
deep inside. Segments that need more than ``max_iter`` steps (grazing a face at a distance
just above r) are settled exactly by python-fcl capsule-vs-mesh collision and bisection.
Most exact queries of a sweep are spent converging onto the contact (the gap shrinks by
(1 - sin angle) per step), which no distance bound can shortcut.
"""

from __future__ import annotations

import math

import fcl
import igl
from typing import TYPE_CHECKING

import numpy as np

from actsense.primitives.geometry.base import MeshGeometry, NearestResult, SweepResult
from actsense.primitives.geometry.distance_grid import DistanceGrid, build_node_values, grid_layout
from actsense.primitives.geometry.tracing import sphere_trace, sweep_segments

if TYPE_CHECKING:
    import trimesh

    from actsense.primitives.geometry.surface import Surface

#: Contact tolerance of the exact sweep, metres: contact when distance - r <= HIT_TOL.
HIT_TOL = 1e-6
#: Precision of the fcl bisection for grazing segments, metres along the segment.
BISECT_TOL = 1e-5


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be shaped (N, 3), got {p.shape}")
    return p


def _halton(n: int, bases=(2, 3, 5)) -> np.ndarray:
    """(n, len(bases)) deterministic low-discrepancy points in [0, 1)."""
    out = np.zeros((n, len(bases)))
    for j, b in enumerate(bases):
        i = np.arange(1, n + 1)
        f, r = np.ones(n), np.zeros(n)
        while np.any(i > 0):
            f /= b
            r += f * (i % b)
            i //= b
        out[:, j] = r
    return out


_HALTON = _halton(4096)


def bvh_node_boxes(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (lo, hi), each (nodes, 3), of every node of a median-split bounding-volume tree
    over the triangles (v, f): a node's triangles are split at the median of their centroids
    along the longest side of the centroids' box, as libigl's AABB does. Built level by level
    (one sort per level over all nodes: no loop over triangles)."""
    tri = v[f]
    tlo, thi, cen = tri.min(axis=1), tri.max(axis=1), tri.mean(axis=1)
    n = len(f)
    order = np.arange(n)
    starts = np.array([0])
    new = np.array([True])
    los, his = [], []
    while True:
        size = np.append(starts[1:], n) - starts
        los.append(np.minimum.reduceat(tlo[order], starts)[new])
        his.append(np.maximum.reduceat(thi[order], starts)[new])
        split = size > 1
        if not split.any():
            break
        extent = np.maximum.reduceat(cen[order], starts) - np.minimum.reduceat(cen[order], starts)
        seg = np.repeat(np.arange(len(starts)), size)
        key = cen[order, np.argmax(extent, axis=1)[seg]]
        order = order[np.lexsort((key, seg))]
        mids = (starts + size // 2)[split]
        children = np.concatenate([starts[split], mids])  # left children start where their parent did
        starts = np.sort(np.concatenate([starts, mids]))
        new = np.isin(starts, children)
    return np.concatenate(los), np.concatenate(his)


def tree_visits(v: np.ndarray, f: np.ndarray, points: np.ndarray, distance: np.ndarray) -> int:
    """The work of nearest queries on a tree over (v, f), counted, not timed: over the query
    points (P, 3) with their true distances (P,), the number of tree nodes whose box lies within
    that distance (the nodes a branch-and-bound search cannot prune)."""
    lo, hi = bvh_node_boxes(v, f)
    total = 0
    for i in range(0, len(points), 32):
        p = points[i : i + 32, None, :]
        q = np.clip(p, lo[None], hi[None])
        d2 = ((q - p) ** 2).sum(axis=2)
        total += int(np.count_nonzero(d2 <= distance[i : i + 32, None] ** 2 * (1.0 + 1e-9) + 1e-18))
    return total


def spatial_order(points: np.ndarray, lo: np.ndarray, cell: float) -> np.ndarray:
    """Permutation sorting (N, 3) points by a coarse lexicographic cell key (cell in metres)."""
    g = np.floor((points - lo) / cell)
    g = np.clip(g, -1024, 1023).astype(np.int64) + 1024
    key = (g[:, 0] << 22) | (g[:, 1] << 11) | g[:, 2]
    return np.argsort(key, kind="stable")


class ExactGeometry(MeshGeometry):
    """Exact batched queries on one triangle mesh (object frame, metres).

    mesh      : the object; its ``face_normals`` give the returned normals
    max_edge  : tree triangles may be split until no edge is longer than this (metres); default
                1/10 of the mesh's scale; 0 disables the split
    max_iter  : sphere-tracing iterations before a sweep falls back to fcl (exact)
    relax     : sphere-tracing over-relaxation (1: plain; see ``tracing.sphere_trace``)
    bound_resolution : cells along the longest side of a coarse exact distance grid whose
                guaranteed bounds (|error| <= sqrt(3) h) let sweeps skip exact queries far from
                the surface and decide deep-inside starts; None/0: no bound grid
    arrays    : from ``to_arrays()`` (the disk cache): skips everything but the AABB build
    """

    kind = "exact"

    def __init__(
        self,
        mesh: trimesh.Trimesh | Surface,
        max_edge: float | None = None,
        max_iter: int = 48,
        relax: float = 1.0,
        bound_resolution: int | None = 64,
        arrays: dict | None = None,
    ):
        if len(mesh.faces) == 0:
            raise ValueError("mesh has no faces")
        self.mesh = mesh
        self.vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        self.face_normals = np.ascontiguousarray(mesh.face_normals, dtype=np.float64)
        self.bounds = np.asarray(mesh.bounds, dtype=np.float64)
        self.scale = float(np.linalg.norm(self.bounds[1] - self.bounds[0]))
        self.max_iter = int(max_iter)
        self.relax = float(relax)
        self._query_cell = self.scale / 24.0
        self._fcl_obj = None  # built lazily: only grazing sweeps and the baseline need it
        if arrays is None:
            arrays = self._derive(mesh, max_edge)
        self._set_arrays(arrays)
        if self.bound_grid is None and bound_resolution and arrays.get("bound_sdf") is None:
            origin, h, shape = grid_layout(self.bounds, bound_resolution, None)
            (sdf,) = build_node_values(origin, h, shape, lambda q: (self.signed_distance(q).astype(np.float32),))
            self.bound_grid = DistanceGrid(origin, h, sdf)

    def _derive(self, mesh: trimesh.Trimesh | Surface, max_edge: float | None) -> dict:
        """Everything but the AABB itself (which libigl cannot serialize): the split tree
        mesh, the closed flag and the pseudonormals (trimesh's edges and angles)."""
        import trimesh

        mesh = getattr(mesh, "trimesh", mesh)  # a Surface's library object
        out: dict = {"closed": np.bool_(mesh.is_watertight and mesh.is_winding_consistent)}
        if max_edge is None:
            max_edge = self.scale / 10.0
        tri = self.vertices[self.faces]
        edge_len = np.sqrt(((tri - np.roll(tri, 1, axis=1)) ** 2).sum(axis=2))
        long_frac = float((edge_len > max_edge).mean())
        # Splitting helps meshes with long slivers among many faces and slows down others (a
        # cube; a 512-sided cylinder, whose split has 18x the faces): keep it when the counted
        # tree work says so (``_split_pays``; the timings: docs/performance.md).
        if max_edge > 0 and len(self.faces) >= 500 and long_frac >= 0.01:
            tv, tf, idx = trimesh.remesh.subdivide_to_size(
                self.vertices, self.faces, max_edge=max_edge, max_iter=20, return_index=True
            )
            tv = np.ascontiguousarray(tv, dtype=np.float64)
            tf = np.ascontiguousarray(tf, dtype=np.int64)
            if self._split_pays(tv, tf):
                out["tree_v"], out["tree_f"], out["tree_face"] = tv, tf, idx
        if out["closed"]:
            out["face_vertex_n"], out["face_edge_n"] = self._pseudonormals(mesh)
        return out

    def _split_pays(self, tv: np.ndarray, tf: np.ndarray) -> bool:
        """Keep the split tree (tv, tf)? Decided by counted work, never by a timing, so the
        choice (stored in the disk cache for good) cannot depend on how busy the machine was:
        ``tree_visits`` over 256 fixed points (the mesh's box + 20 %) on both trees; split
        when the split tree's count is below 1/0.95 of the original's. The 0.95 margin is
        where the count's choice agrees with timed queries on the bundled and test meshes
        (docs/performance.md)."""
        lo, hi = self.bounds
        probe = lo + (hi - lo) * (1.2 * _HALTON[:256, :3] - 0.1)
        tree = igl.AABB()
        tree.init(self.vertices, self.faces)
        d2, _, _ = tree.squared_distance(self.vertices, self.faces, probe)
        d = np.sqrt(np.maximum(d2, 0.0))
        return tree_visits(tv, tf, probe, d) * 0.95 < tree_visits(self.vertices, self.faces, probe, d)

    def _set_arrays(self, arrays: dict) -> None:
        self.closed = bool(arrays["closed"])
        if arrays.get("tree_f") is not None and len(arrays["tree_f"]):
            self._tree_v = np.ascontiguousarray(arrays["tree_v"], dtype=np.float64)
            self._tree_f = np.ascontiguousarray(arrays["tree_f"], dtype=np.int64)
            self._tree_face = np.ascontiguousarray(arrays["tree_face"], dtype=np.int64)
        else:
            self._tree_v, self._tree_f, self._tree_face = self.vertices, self.faces, None
        self._tree = igl.AABB()
        self._tree.init(self._tree_v, self._tree_f)
        if self.closed:
            self._face_vertex_n = np.asarray(arrays["face_vertex_n"], dtype=np.float64)
            self._face_edge_n = np.asarray(arrays["face_edge_n"], dtype=np.float64)
            self._face_dual = self._dual_basis(self.vertices, self.faces)
        self.bound_grid = None
        if arrays.get("bound_sdf") is not None and np.size(arrays["bound_sdf"]):
            self.bound_grid = DistanceGrid(arrays["bound_origin"], float(arrays["bound_cell"]), arrays["bound_sdf"])

    def to_arrays(self) -> dict:
        """Arrays to rebuild this kernel with ``ExactGeometry(mesh, arrays=...)`` (disk cache)."""
        none3 = np.zeros((0, 3))
        out = {
            "closed": np.bool_(self.closed),
            "tree_v": self._tree_v if self._tree_face is not None else none3,
            "tree_f": self._tree_f if self._tree_face is not None else np.zeros((0, 3), np.int64),
            "tree_face": self._tree_face if self._tree_face is not None else np.zeros(0, np.int64),
            "face_vertex_n": self._face_vertex_n if self.closed else np.zeros((0, 3, 3)),
            "face_edge_n": self._face_edge_n if self.closed else np.zeros((0, 3, 3)),
        }
        g = self.bound_grid
        out["bound_origin"] = g.origin if g is not None else np.zeros(3)
        out["bound_cell"] = np.float64(g.cell if g is not None else 0.0)
        out["bound_sdf"] = g.sdf if g is not None else np.zeros((0, 0, 0), np.float32)
        return out

    # ------------------------------------------------------------------ nearest / distance
    @staticmethod
    def _pseudonormals(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
        """Angle-weighted vertex normals and edge normals gathered per face: (F, 3, 3) each,
        [f, k] for vertex k of face f, and for edge k (vertices k, k + 1) of face f."""
        fn = np.asarray(mesh.face_normals, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        angles = mesh.face_angles  # (F, 3)
        vn = np.zeros((len(mesh.vertices), 3))
        np.add.at(vn, faces.ravel(), (angles[:, :, None] * fn[:, None, :]).reshape(-1, 3))
        fue = mesh.faces_unique_edges  # trimesh's order: edge k joins vertices k and k + 1
        en = np.zeros((len(mesh.edges_unique), 3))
        np.add.at(en, fue.ravel(), np.repeat(fn, 3, axis=0))
        return vn[faces], en[fue]

    @staticmethod
    def _dual_basis(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(F, 2, 3): rows g1, g2 with barycentrics b1 = (c - v0) . g1, b2 = (c - v0) . g2."""
        tri = vertices[faces]
        e0, e1 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        a, b, d = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
        det = a * d - b * b
        inv = np.where(det > 0, 1.0 / np.where(det > 0, det, 1.0), 0.0)  # degenerate: vertex 0
        g1 = (d * inv)[:, None] * e0 - (b * inv)[:, None] * e1
        g2 = (a * inv)[:, None] * e1 - (b * inv)[:, None] * e0
        return np.stack([g1, g2], axis=1)

    def _closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) -> squared distance (N,), original face (N,), closest point (N, 3)."""
        if len(p) == 0:
            return np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        if len(p) > 256:
            order = spatial_order(p, self.bounds[0], self._query_cell)
            sq, tri, c = self._tree.squared_distance(self._tree_v, self._tree_f, p[order])
            inv = np.empty_like(order)
            inv[order] = np.arange(len(order))
            sq, tri, c = sq[inv], tri[inv], c[inv]
        else:
            sq, tri, c = self._tree.squared_distance(self._tree_v, self._tree_f, p)
        face = tri if self._tree_face is None else self._tree_face[tri]
        return sq, face, c

    def _sign(self, p: np.ndarray, face: np.ndarray, c: np.ndarray) -> np.ndarray:
        """+1 outside, -1 inside, for (N, 3) points with closest face (N,) and point (N, 3)."""
        if not self.closed:
            w = igl.fast_winding_number(self.vertices, self.faces, p)
            return np.where(w > 0.5, -1.0, 1.0)
        # Barycentric coordinates of c in its triangle, from the per-face dual basis.
        w = c - self.vertices[self.faces[face, 0]]
        b = np.einsum("nij,nj->ni", self._face_dual[face], w)  # (N, 2)
        bary = np.column_stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]])
        small = bary < 1e-7
        nsmall = small.sum(axis=1)
        n = self.face_normals[face].copy()
        # One coordinate ~0: on the edge opposite vertex k, i.e. edge j = (k + 1) % 3.
        e = nsmall == 1
        if e.any():
            k = np.argmax(small[e], axis=1)
            n[e] = self._face_edge_n[face[e], (k + 1) % 3]
        # Two coordinates ~0: at the vertex with the largest coordinate.
        v = nsmall >= 2
        if v.any():
            k = np.argmax(bary[v], axis=1)
            n[v] = self._face_vertex_n[face[v], k]
        s = np.einsum("ij,ij->i", p - c, n)
        return np.where(s < 0.0, -1.0, 1.0)

    def nearest(self, points: np.ndarray) -> NearestResult:
        """points : (N, 3) float, metres, object frame -> NearestResult (exact)."""
        p = _as_points(points)
        sq, face, c = self._closest(p)
        dist = np.sqrt(sq)
        signed = dist * self._sign(p, face, c) if self.closed else None
        return NearestResult(dist, face, c, self.face_normals[face], signed)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """points : (N, 3) -> (N,) unsigned distance to the surface, metres."""
        sq, _, _ = self._closest(_as_points(points))
        return np.sqrt(sq)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """points : (N, 3) -> (N,) signed distance, metres, negative inside the solid."""
        p = _as_points(points)
        sq, face, c = self._closest(p)
        return np.sqrt(sq) * self._sign(p, face, c)

    # ------------------------------------------------------------------ sweeps
    def sweep(self, segments: np.ndarray, radius: float, penetration: bool = True) -> SweepResult:
        """First contact of a sphere of ``radius`` whose centre moves along each segment.

        segments : (N, 2, 3) float, metres, object frame (p0 -> p1); radius : metres.
        Exact up to HIT_TOL (1e-6 m) in distance (BISECT_TOL, 1e-5 m along the segment, for
        the few grazing segments settled by fcl). ``penetration`` is (last exit - first entry)
        of the centre's overlap interval, found by tracing from both ends: exact when the
        segment enters the dilated solid once, an UPPER BOUND when it enters, leaves and
        re-enters (e.g. across a groove). ``penetration=False`` skips the second trace (None).
        """
        return sweep_segments(segments, radius, self.bounds, self._trace, penetration)

    def _trace(self, p0, p1, t_in, t_out, r):
        hit, t, unresolved = sphere_trace(
            p0,
            p1,
            t_in,
            t_out,
            r,
            self.distance,
            self.signed_distance,
            tol=HIT_TOL,
            max_iter=self.max_iter,
            relax=self.relax,
            bounds=None if self.bound_grid is None else self.bound_grid.bounds,
            bound_switch=0.0 if self.bound_grid is None else self.bound_grid.lipschitz_slack,
        )
        u = np.flatnonzero(unresolved)
        if u.size:
            uh, ut = self._fcl_first_hit(p0[u], p1[u], t[u], t_out[u], r)
            hit[u] = uh
            t[u] = np.where(uh, ut, t_out[u])
        return hit, t

    # ------------------------------------------------------------------ fcl fallback
    def _fcl_object(self) -> fcl.CollisionObject:
        if self._fcl_obj is None:
            bvh = fcl.BVHModel()
            bvh.beginModel(len(self.vertices), len(self.faces))
            bvh.addSubModel(self.vertices, self.faces)
            bvh.endModel()
            self._fcl_obj = fcl.CollisionObject(bvh, fcl.Transform())
        return self._fcl_obj

    def capsule_hits(self, a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
        """Capsule (a -> b, radius) vs mesh surface collision, one fcl call per row.

        a, b : (M, 3) metres. Python loop: only for the few segments sphere tracing could not
        settle, and as the benchmark's baseline.
        """
        obj = self._fcl_object()
        req = fcl.CollisionRequest()
        out = np.zeros(len(a), dtype=bool)
        for i in range(len(a)):
            out[i] = fcl.collide(_capsule(a[i], b[i], radius), obj, req, fcl.CollisionResult()) > 0
        return out

    def _fcl_first_hit(self, p0, p1, t0, t1, r, iters: int = 40):
        """Exact first contact on [t0, t1] by capsule collision and bisection (loop, few rows)."""
        obj = self._fcl_object()
        req = fcl.CollisionRequest()
        hit = np.zeros(len(p0), dtype=bool)
        t_hit = t1.copy()
        d = p1 - p0
        for i in range(len(p0)):

            def collides(ta: float, tb: float) -> bool:
                cap = _capsule(p0[i] + ta * d[i], p0[i] + tb * d[i], r + HIT_TOL)
                return fcl.collide(cap, obj, req, fcl.CollisionResult()) > 0

            lo, hi = float(t0[i]), float(t1[i])
            if not collides(lo, hi):
                continue
            hit[i] = True
            length = float(np.linalg.norm(d[i]))
            for _ in range(iters):
                if (hi - lo) * length <= BISECT_TOL:
                    break
                mid = 0.5 * (lo + hi)
                if collides(lo, mid):
                    hi = mid
                else:
                    lo = mid
            t_hit[i] = hi
        return hit, t_hit


def _capsule(a: np.ndarray, b: np.ndarray, radius: float) -> fcl.CollisionObject:
    """fcl capsule with axis a -> b (fcl's capsule is along local z, centred at the origin)."""
    dx, dy, dz = (float(b[0] - a[0]), float(b[1] - a[1]), float(b[2] - a[2]))
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    if length > 0:
        zx, zy, zz = dx / length, dy / length, dz / length
        # x axis: z cross (1,0,0) or z cross (0,1,0), whichever is better conditioned
        if abs(zx) < 0.9:
            xx, xy, xz = 0.0, zz, -zy
        else:
            xx, xy, xz = -zz, 0.0, zx
        nx = math.sqrt(xx * xx + xy * xy + xz * xz)
        xx, xy, xz = xx / nx, xy / nx, xz / nx
        yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
        rot = np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])
    else:
        rot = np.eye(3)
    centre = 0.5 * (np.asarray(a) + np.asarray(b))
    return fcl.CollisionObject(fcl.Capsule(radius, length), fcl.Transform(rot, centre))
