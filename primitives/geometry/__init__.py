"""Geometry kernel: batched nearest-face, signed-distance and swept-sphere queries on one mesh.

``ExactGeometry`` (libigl AABB, exact) and ``GridGeometry`` (signed distance grid, approximate,
faster) implement ``MeshGeometry``; ``geometry_for`` builds them once per mesh and caches them
in memory and on disk.
"""
from .base import MeshGeometry, NearestResult, SweepResult
from .exact import ExactGeometry

__all__ = ["MeshGeometry", "NearestResult", "SweepResult", "ExactGeometry"]
