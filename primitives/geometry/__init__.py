"""Geometry kernel: batched nearest-face, signed-distance and swept-sphere queries on one mesh.

``ExactGeometry`` (libigl AABB, exact) and ``GridGeometry`` (signed distance grid, approximate,
faster; its loops compiled with numba, see ``compiled``) implement ``MeshGeometry``;
``geometry_for`` builds them once per mesh and caches them in memory and on disk. ``benchmark`` measures them against trimesh / python-fcl baselines.
"""

from actsense.primitives.geometry.base import MeshGeometry, NearestResult, SweepResult
from actsense.primitives.geometry.cache import clear_memory_cache, default_cache_dir, geometry_for, mesh_hash
from actsense.primitives.geometry.exact import ExactGeometry
from actsense.primitives.geometry.grid import GridGeometry

__all__ = [
    "MeshGeometry",
    "NearestResult",
    "SweepResult",
    "ExactGeometry",
    "GridGeometry",
    "geometry_for",
    "mesh_hash",
    "default_cache_dir",
    "clear_memory_cache",
]
