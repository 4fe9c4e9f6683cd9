"""The geometry kernel's interface: batched queries against one fixed mesh, in its object frame.

Every caller (particle filter, selectors, simulator) transforms the one measured point or
segment into each particle's object frame and asks the fixed mesh once for all N: the mesh
never moves, so N poses cost one batched query instead of N queries on N moved meshes.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np


class NearestResult(NamedTuple):
    """Nearest-face answer for (N, 3) query points.

    distance : (N,) float, metres, unsigned distance to the nearest face
    face     : (N,) int64, index of the nearest face (Eq. 16's f*)
    point    : (N, 3) float, metres, closest point on the mesh
    normal   : (N, 3) float, unit outward normal of ``face`` (Eq. 13's n*)
    signed   : (N,) float, metres, negative inside the solid; None when the mesh is not closed
    """

    distance: np.ndarray
    face: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    signed: np.ndarray | None


class SweepResult(NamedTuple):
    """Swept-sphere answer for (N, 2, 3) segments (probe centre from p0 to p1) and radius r.

    hit         : (N,) bool, the sphere touches or overlaps the solid somewhere on the segment
    t_first     : (N,) float in [0, 1], fraction of the segment at first contact; 1.0 where no hit
    distance    : (N,) float, metres, t_first * segment length (the travel before contact)
    penetration : (N,) float, metres, length of the segment along which the sphere overlaps the
                  solid (signed distance of the centre < r); 0 where no hit. Used by alpha(l), Eq. 6.
                  None when the caller asked for the first hit only (``penetration=False``).
    """

    hit: np.ndarray
    t_first: np.ndarray
    distance: np.ndarray
    penetration: np.ndarray


class MeshGeometry(ABC):
    """Batched exact or approximate queries on one mesh (object frame, metres).

    Subclasses build their structures once per mesh (cached, see ``geometry_for``).
    """

    kind: str = "abstract"

    @abstractmethod
    def nearest(self, points: np.ndarray) -> NearestResult:
        """points : (N, 3) float, metres, object frame."""

    @abstractmethod
    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """points : (N, 3) -> (N,) metres, negative inside the solid."""

    @abstractmethod
    def sweep(self, segments: np.ndarray, radius: float, penetration: bool = True) -> SweepResult:
        """segments : (N, 2, 3) float, metres, object frame; radius : probe radius, metres.
        penetration : False skips the penetration lengths (the first hit alone is cheaper)."""

    def sweep_path(self, points: np.ndarray, radius: float, penetration: bool = True) -> SweepResult:
        """Every segment of paths: points (N, K+1, 3), metres, object frame -> ``sweep`` of the
        N * K segments points[n, k] -> points[n, k+1], row n * K + k. Kernels may override it to
        read the paths in place instead of stacking the segments."""
        pts = np.asarray(points, dtype=np.float64)
        n, kp1 = pts.shape[:2]
        segs = np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(n * (kp1 - 1), 2, 3)
        return self.sweep(segs, radius, penetration)
