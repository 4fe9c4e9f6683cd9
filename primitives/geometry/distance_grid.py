"""A regular grid of exact signed distances with trilinear lookup and rigorous bounds.

Nodes hold the exact signed distance s_i (float32) at x_i; the lookup is the trilinear
interpolant s~(p). Because s is 1-Lipschitz, for p in a cell
    |s(p) - s~(p)| <= sum_i w_i |p - x_i| <= sqrt(3) h   (w_i: trilinear weights, h: cell),
so ``bounds`` returns a guaranteed interval for s(p), which the exact kernel uses to skip
exact queries far from the surface. Used by ``GridGeometry`` (fine, as the answer) and by
``ExactGeometry`` (coarse, as a bound).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

#: Corner offsets of a cell in (i, j, k) order 000, 001, 010, 011, 100, 101, 110, 111.
_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
#: Chunk of nodes evaluated at once when building (bounds the build's memory).
BUILD_CHUNK = 131072


def grid_layout(bounds: np.ndarray, resolution: int, margin: float | None) -> tuple[np.ndarray, float, np.ndarray]:
    """origin (3,), cell h, shape (3,) of a grid with ``resolution`` cells along the longest side
    of the bounding box padded by ``margin`` (default 10 % of the longest side + 3 cells)."""
    res = int(resolution)
    if res < 8:
        raise ValueError(f"grid resolution must be at least 8 cells, got {res}")
    lo, hi = np.asarray(bounds, dtype=np.float64)
    longest = float((hi - lo).max())
    if margin is None:
        # margin = 0.1 * longest + 3 h, with h = (longest + 2 margin) / res
        h = 1.2 * longest / (res - 6)
        margin = 0.1 * longest + 3 * h
    else:
        h = (longest + 2 * margin) / res
    origin = lo - margin
    shape = np.ceil((hi - lo + 2 * margin) / h).astype(np.int64) + 1
    return origin, float(h), shape


def grid_nodes(origin: np.ndarray, cell: float, shape: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Positions (M, 3) of the nodes with flat (C-order) indices start..stop-1."""
    flat = np.arange(start, stop)
    i, rem = np.divmod(flat, shape[1] * shape[2])
    j, k = np.divmod(rem, shape[2])
    return origin + cell * np.stack([i, j, k], axis=1)


def build_node_values(
    origin: np.ndarray, cell: float, shape: np.ndarray, evaluate: Callable[[np.ndarray], tuple]
) -> list[np.ndarray]:
    """Evaluate ``evaluate(nodes) -> tuple of (M,) arrays`` chunk by chunk over all nodes.

    Returns the tuple's arrays, each reshaped to ``shape``.
    """
    total = int(np.prod(shape))
    parts: list[list[np.ndarray]] = []
    for start in range(0, total, BUILD_CHUNK):
        vals = evaluate(grid_nodes(origin, cell, shape, start, min(total, start + BUILD_CHUNK)))
        parts.append(list(vals))
    return [np.concatenate([p[j] for p in parts]).reshape(tuple(shape)) for j in range(len(parts[0]))]


class DistanceGrid:
    """Signed distance samples on a regular grid; trilinear lookup, fallback outside the box.

    origin : (3,) metres, node (0, 0, 0); cell : metres; sdf : (nx, ny, nz) float32, metres.
    """

    def __init__(self, origin: np.ndarray, cell: float, sdf: np.ndarray):
        self.origin = np.asarray(origin, dtype=np.float64)
        self.cell = float(cell)
        self.sdf = np.ascontiguousarray(sdf, dtype=np.float32)
        self.shape = np.asarray(self.sdf.shape, dtype=np.int64)
        self._flat = self.sdf.ravel()
        self._sdf64 = self.sdf.astype(np.float64)
        nx, ny, nz = (int(v) for v in self.shape)
        self.strides = np.array([ny * nz, nz, 1], dtype=np.int64)
        self._offsets = _CORNERS @ self.strides  # (8,)
        self._upper = self.shape - 1
        self.box = np.stack([self.origin, self.origin + self.cell * self._upper])
        faces = [self.sdf[[0, -1]], self.sdf[:, [0, -1]], self.sdf[:, :, [0, -1]]]
        self._boundary_min = float(min(np.abs(f).min() for f in faces))
        # float32 rounding of the node values, plus slack, for the rigorous bounds
        self._slack = float(np.abs(self.sdf).max()) * 2e-7 + 1e-9
        self.lipschitz_slack = np.sqrt(3.0) * self.cell + self._slack

    @property
    def nbytes(self) -> int:
        return int(self.sdf.nbytes)

    def lookup(self, p: np.ndarray, gradient: bool = False):
        """Trilinear s~(p) (N,); distance to the grid box (N,) or None when every point is inside
        it; with ``gradient``: the nearest node's flat index (N,) and grad s~ (N, 3)."""
        g = (p - self.origin) * (1.0 / self.cell)
        gc = np.clip(g, 0.0, self._upper)
        i = np.minimum(gc.astype(np.int64), self._upper - 1)
        f = gc - i
        st = self.strides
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

    def outside(self, p: np.ndarray, s: np.ndarray, dbox: np.ndarray | None) -> np.ndarray:
        """Signed distance estimate for the points outside the grid box, (N,) metres.

        With q the nearest point of the box, s(q) its value and g the unit gradient there,
        z = q - s(q) g approximates q's nearest surface point and |p - z| estimates the distance
        (exact while z stays p's nearest point), clamped into the guaranteed interval
        [max(d_box + m, s(q) - d_box), s(q) + d_box] (m: the smallest |s| on the box's boundary).
        """
        if dbox is None:
            return s
        far = np.flatnonzero(dbox > 0)
        if far.size:
            s = s.copy()
            pf = p[far]
            q = np.clip(pf, self.box[0], self.box[1])
            sq, _, _, grad = self.lookup(q, gradient=True)
            sq = sq.astype(np.float64)
            gn = np.sqrt(np.einsum("ij,ij->i", grad, grad))
            unit = np.where(gn[:, None] > 1e-9, grad / np.maximum(gn, 1e-300)[:, None], (pf - q) / dbox[far, None])
            z = q - sq[:, None] * unit
            est = np.sqrt(np.einsum("ij,ij->i", pf - z, pf - z))
            d = dbox[far]
            lower = np.maximum(d + self._boundary_min, sq - d)
            s[far] = np.clip(est, lower, sq + d)
        return s

    def signed(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) approximate signed distance, metres (negative inside)."""
        s, dbox, _, _ = self.lookup(p)
        return self.outside(p, s.astype(np.float64), dbox)

    def signed_in_box(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) -> (N,) trilinear signed distance for points inside the grid box (one
        ``scipy.ndimage.map_coordinates`` call; points outside get the clamped value)."""
        from scipy.ndimage import map_coordinates  # here: only the numpy tracer calls this

        g = (p - self.origin) * (1.0 / self.cell)
        return map_coordinates(self._sdf64, g.T, order=1, mode="nearest", prefilter=False)

    def bounds(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) -> guaranteed (lower, upper) bounds of the exact signed distance, metres."""
        s, dbox, _, _ = self.lookup(p)
        s = s.astype(np.float64)
        lower = s - self.lipschitz_slack
        upper = s + self.lipschitz_slack
        if dbox is not None:
            # 1-Lipschitz from the clamped point q: |s(p) - s(q)| <= d_box
            lower -= dbox
            upper += dbox
            far = dbox > 0
            lower[far] = np.maximum(lower[far], dbox[far] + self._boundary_min - self.lipschitz_slack)
        return lower, upper
