"""Swept-sphere queries by sphere tracing the probe centre along segments, batched over N.

The probe centre moves along c(t) = p0 + t (p1 - p0), t in [0, 1]. The sphere of radius r
overlaps the solid where the signed distance of the centre s(c) < r (the solid dilated by r).
Sphere tracing steps t by (d - r) / L: the ball of radius d around c(t) is free of the mesh,
so no contact can occur before travelling d - r. Far segments are culled first by clipping
them to the mesh's bounding box dilated by r (a slab test, a few numpy ops for all N).

Shared by the exact kernel (distance from the libigl AABB) and the grid kernel (trilinear
distance grid, with a minimum step so that the iteration count is bounded).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from actsense.primitives.geometry.base import SweepResult

DistanceFn = Callable[[np.ndarray], np.ndarray]
#: (p0, p1, t_start, t_end, radius) -> (hit, t): first contact on [t_start, t_end]
TraceFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray]]


def as_segments(segments: np.ndarray) -> np.ndarray:
    """Check and convert to a contiguous (N, 2, 3) float64 array."""
    s = np.ascontiguousarray(segments, dtype=np.float64)
    if s.ndim != 3 or s.shape[1:] != (2, 3):
        raise ValueError(f"segments must be shaped (N, 2, 3), got {s.shape}")
    return s


def sweep_segments(
    segments: np.ndarray, radius: float, bounds: np.ndarray, trace: TraceFn, penetration: bool = True
) -> SweepResult:
    """Swept-sphere result for (N, 2, 3) segments given a first-contact tracer.

    bounds : (2, 3) the mesh's bounding box, metres; segments are first clipped to it dilated by
    ``radius`` (culling: a segment that misses it is a miss at no further cost).
    Penetration is (last exit - first entry) * length: the tracer is run a second time from p1
    back to the first contact. Exact when the centre enters the dilated solid once; an UPPER
    BOUND when it enters, leaves and re-enters (e.g. across a groove).
    """
    seg = as_segments(segments)
    r = float(radius)
    p0, p1 = seg[:, 0], seg[:, 1]
    pad = r + 1e-9
    t_in, t_out = clip_to_box(p0, p1, bounds[0] - pad, bounds[1] + pad)
    n = len(seg)
    length = np.sqrt(np.einsum("ij,ij->i", p1 - p0, p1 - p0))
    pen = np.zeros(n)
    hit, t_first = trace(p0, p1, t_in, t_out, r)
    t_first = np.where(hit, t_first, 1.0)
    if not penetration:
        return SweepResult(hit, t_first, t_first * length, None)
    h = np.flatnonzero(hit)
    if h.size:
        s_in = 1.0 - t_out[h]
        s_out = 1.0 - t_first[h]
        bhit, s_last = trace(p1[h], p0[h], s_in, s_out, r)
        t_last = np.where(bhit, 1.0 - s_last, t_first[h])
        pen[h] = np.maximum(t_last - t_first[h], 0.0) * length[h]
    return SweepResult(hit, t_first, t_first * length, pen)


def clip_to_box(p0: np.ndarray, p1: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameter interval of each segment inside an axis-aligned box (slab test).

    p0, p1 : (N, 3) float, metres, segment ends; lo, hi : (3,) box corners, metres.
    Returns t_in, t_out : (N,) float in [0, 1]; t_in > t_out where the segment misses the box.
    """
    d = p1 - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        ta = (lo - p0) * inv
        tb = (hi - p0) * inv
    flat = d == 0.0  # parallel to a slab: inside it for all t, or never
    if flat.any():
        inside = (p0 >= lo) & (p0 <= hi)
        ta = np.where(flat, np.where(inside, -np.inf, np.inf), ta)
        tb = np.where(flat, np.where(inside, np.inf, -np.inf), tb)
    t_in = np.minimum(ta, tb).max(axis=1)
    t_out = np.maximum(ta, tb).min(axis=1)
    np.maximum(t_in, 0.0, out=t_in)
    np.minimum(t_out, 1.0, out=t_out)
    return t_in, t_out


def sphere_trace(
    p0: np.ndarray,
    p1: np.ndarray,
    t_start: np.ndarray,
    t_end: np.ndarray,
    radius: float,
    distance: DistanceFn,
    signed_start: DistanceFn,
    *,
    tol: float,
    min_step: float = 0.0,
    max_iter: int = 64,
    dense_tail: int = 64,
    relax: float = 1.0,
    bounds: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
    bound_switch: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First t in [t_start, t_end] where the centre comes within ``radius`` of the solid.

    p0, p1        : (N, 3) float, metres; the centre moves from p0 (t = 0) to p1 (t = 1)
    t_start, t_end: (N,) float, the interval to search (t_start > t_end: nothing to search)
    radius        : probe radius, metres
    distance      : (M, 3) -> (M,) unsigned distance (or a lower bound of it), metres
    signed_start  : (M, 3) -> (M,) signed distance (negative inside), used once at t_start so that
                    a segment starting inside the solid is a hit at t_start
    tol           : metres; contact when distance - radius <= tol
    min_step      : metres; steps are at least this long (0 for exact tracing). With a positive
                    min_step the crossing is located by linear interpolation of (d - r) between
                    the last two samples, and the iteration count is bounded by L / min_step.
    max_iter      : iteration cap; segments still undecided are reported in ``unresolved``
    dense_tail    : with min_step > 0, once this few segments remain they are finished by
                    sampling every min_step at once (same answer, no long tail of iterations)
    relax         : over-relaxation factor omega in [1, 2) (Keinert et al. 2014, "Enhanced sphere
                    tracing"): step omega * gap, and step back to the plain step on the rare
                    sample whose free ball does not overlap the previous one; the covered part
                    of the segment stays a union of free balls, so the answer is unchanged
                    (exact tracing only: min_step must be 0)
    bounds        : optional (M, 3) -> (lower, upper) guaranteed bounds of the signed distance
                    (``DistanceGrid.bounds``): where lower - r >= bound_switch the step uses
                    lower - r, and at t_start upper < r is a contact, with no exact query

    Returns hit (N,) bool, t (N,) float (t of first contact where hit, else t_end or the current
    t for unresolved ones), unresolved (N,) bool.
    """
    n = len(p0)
    hit = np.zeros(n, dtype=bool)
    t_out = np.where(t_start <= t_end, t_end, 1.0).astype(np.float64)
    unresolved = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(t_start <= t_end)
    if idx.size == 0:
        return hit, t_out, unresolved
    a = p0[idx]
    dv = p1[idx] - a
    length = np.sqrt(np.einsum("ij,ij->i", dv, dv))
    inv_len = 1.0 / np.maximum(length, 1e-300)
    t = t_start[idx].astype(np.float64)
    te = t_end[idx].astype(np.float64)
    t_prev = t.copy()
    gap_prev = np.full(idx.size, np.inf)
    omega = np.full(idx.size, float(relax))
    for k in range(max_iter):
        pts = a + t[:, None] * dv
        fn = signed_start if k == 0 else distance
        if bounds is None:
            gap = fn(pts) - radius
        else:
            # Cheap guaranteed bounds first; the exact query only where they cannot decide.
            lower, upper = bounds(pts)
            gap = lower - radius
            sure = (gap >= bound_switch) | ((upper < radius) if k == 0 else False)
            gap[upper < radius] = -1.0  # only reachable at k == 0 (safe steps never land inside)
            need = np.flatnonzero(~sure)
            if need.size:
                gap[need] = fn(pts[need]) - radius
        contact = gap <= tol
        if relax > 1.0:
            # Over-relaxed step: valid only if the new ball overlaps the previous one (then the
            # segment up to here is covered by free balls); otherwise step back to the plain step.
            decide = gap >= (t - t_prev) / inv_len - gap_prev if k > 0 else np.ones(idx.size, bool)
            contact &= decide
        if contact.any():
            # Crossing between the last two samples (only matters after a forced min step).
            with np.errstate(divide="ignore", invalid="ignore"):
                frac = np.where(np.isfinite(gap_prev) & (gap < 0.0), gap_prev / (gap_prev - gap), 1.0)
            tc = t_prev + (t - t_prev) * np.clip(frac, 0.0, 1.0)
            hit[idx[contact]] = True
            t_out[idx[contact]] = tc[contact]
        # Free until t + gap / L; beyond t_end means no contact on this segment.
        free = gap * inv_len >= te - t
        if relax > 1.0:
            free &= decide
        keep = ~(contact | free)
        keep_idx = np.flatnonzero(keep)
        if keep_idx.size == 0:
            return hit, t_out, unresolved
        if keep_idx.size < idx.size:
            idx, a, dv, inv_len, te = idx[keep_idx], a[keep_idx], dv[keep_idx], inv_len[keep_idx], te[keep_idx]
            t, gap = t[keep_idx], gap[keep_idx]
            if relax > 1.0:
                decide, omega = decide[keep_idx], omega[keep_idx]
                t_prev, gap_prev = t_prev[keep_idx], gap_prev[keep_idx]
        if min_step > 0.0 and idx.size <= dense_tail:
            # The few left (gliding along a surface at under min_step): sample them densely.
            h, th = _dense_finish(a, dv, t, gap, te, inv_len, radius, distance, min_step)
            hit[idx[h]] = True
            t_out[idx[h]] = th[h]
            return hit, t_out, unresolved
        if relax > 1.0:
            back = ~decide
            omega[back] = 1.0
            t_next = np.minimum(t + omega * gap * inv_len, te)
            t_next[back] = t_prev[back] + gap_prev[back] * inv_len[back]
            t_prev = np.where(back, t_prev, t)
            gap_prev = np.where(back, gap_prev, gap)
            t = t_next
        else:
            t_prev, gap_prev = t, gap
            t = np.minimum(t + np.maximum(gap, min_step) * inv_len, te)
    unresolved[idx] = True
    t_out[idx] = t  # free up to here (the last sample plus its safe step)
    return hit, t_out, unresolved


def _dense_finish(a, dv, t, gap, te, inv_len, radius, distance, min_step):
    """First crossing of (d - r) <= 0 sampling each remaining segment every min_step.

    a, dv : (M, 3); t, gap, te, inv_len : (M,). Returns hit (M,) bool, t_hit (M,).
    """
    dt = min_step * inv_len  # (M,) parameter step
    count = int(np.ceil(((te - t) / dt).max())) + 1
    k = np.arange(1, count + 1)
    ts = np.minimum(t[:, None] + dt[:, None] * k[None, :], te[:, None])  # (M, S)
    pts = a[:, None, :] + ts[..., None] * dv[:, None, :]
    g = distance(pts.reshape(-1, 3)).reshape(ts.shape) - radius
    contact = g <= 0.0
    hit = contact.any(axis=1)
    j = np.argmax(contact, axis=1)
    rows = np.arange(len(t))
    t_prev = np.where(j > 0, ts[rows, j - 1], t)
    g_prev = np.where(j > 0, g[rows, np.maximum(j - 1, 0)], gap)
    g_hit = g[rows, j]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(g_hit < 0.0, g_prev / (g_prev - g_hit), 1.0)
    t_hit = t_prev + (ts[rows, j] - t_prev) * np.clip(frac, 0.0, 1.0)
    return hit, t_hit
