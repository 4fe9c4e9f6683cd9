"""Build each mesh's geometry structures once: an in-memory cache and an on-disk npz cache.

Memory: keyed by (mesh content hash, kind, resolution), for the life of the process.
Disk: the grid's arrays (float32 distances, int32 faces), one npz per (hash, resolution), and
the exact kernel's derived arrays (split tree mesh, pseudonormals, coarse bound grid), one npz
per hash, under ``cache_dir`` (default: env
``ACTSENSE_CACHE_DIR``, else ``~/.cache/actsense``), written atomically, so a second process
loads instead of rebuilding. The libigl AABB itself cannot be pickled: it is rebuilt from the
cached arrays on load (``actsense benchmark geometry`` times it; docs/performance.md).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from pathlib import Path

from typing import TYPE_CHECKING

import numpy as np

from actsense.primitives.geometry.base import MeshGeometry
from actsense.primitives.geometry.exact import ExactGeometry
from actsense.primitives.geometry.grid import GridGeometry
from actsense.primitives.geometry.surface import Surface
from actsense.primitives.geometry.paths import default_cache_dir

if TYPE_CHECKING:
    import trimesh

#: Bump when the stored arrays change meaning: a file of another version is rebuilt.
FORMAT_VERSION = 2
KINDS = ("exact", "grid")
GRID_KEYS = ("origin", "cell", "shape", "sdf", "face")
EXACT_KEYS = (
    "closed",
    "tree_v",
    "tree_f",
    "tree_face",
    "face_vertex_n",
    "face_edge_n",
    "bound_origin",
    "bound_cell",
    "bound_sdf",
)

_MEMORY: dict[tuple[str, str, int | None], MeshGeometry] = {}


def mesh_hash(mesh: trimesh.Trimesh | Surface) -> str:
    """sha256 (hex) of the mesh's vertices (float64) and faces (int64), shapes included."""
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    h = hashlib.sha256()
    h.update(np.array([v.shape[0], f.shape[0]], dtype=np.int64).tobytes())
    h.update(v.tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


def clear_memory_cache() -> None:
    """Forget every structure built in this process (the disk cache stays)."""
    _MEMORY.clear()


def _load_mesh(mesh) -> trimesh.Trimesh | Surface:
    """A mesh as given (a ``Surface`` or a ``trimesh.Trimesh``), or the mesh file it names."""
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        return mesh
    import trimesh

    return trimesh.load(Path(mesh), force="mesh")


def grid_cache_path(cache_dir: Path, digest: str, resolution: int | None) -> Path:
    res = "default" if resolution is None else str(int(resolution))
    return Path(cache_dir) / f"grid-v{FORMAT_VERSION}-{digest[:32]}-{res}.npz"


def exact_cache_path(cache_dir: Path, digest: str) -> Path:
    return Path(cache_dir) / f"exact-v{FORMAT_VERSION}-{digest[:32]}.npz"


def load_or_build(
    mesh, kind: str = "exact", resolution: int | None = None, cache_dir=None
) -> tuple[MeshGeometry, str, float]:
    """Like ``geometry_for``, also saying where the structure came from.

    Returns (geometry, source, seconds) with source one of "memory", "disk", "built".
    """
    if kind not in KINDS:
        raise ValueError(f"unknown geometry kind {kind!r}; valid kinds: {', '.join(KINDS)}")
    t0 = time.perf_counter()
    mesh = _load_mesh(mesh)
    digest = mesh_hash(mesh)
    key = (digest, kind, None if resolution is None else int(resolution))
    geo = _MEMORY.get(key)
    if geo is not None:
        return geo, "memory", time.perf_counter() - t0
    source = "built"
    disk = None if cache_dir is False else Path(cache_dir or default_cache_dir())
    if kind == "exact":
        path = exact_cache_path(disk, digest) if disk is not None else None
        arrays = _read_npz(path, EXACT_KEYS) if path is not None else None
        if arrays is not None:
            geo = ExactGeometry(mesh, arrays=arrays)
            source = "disk"
        else:
            geo = ExactGeometry(mesh)
            if path is not None:
                _write_npz(path, geo.to_arrays())
    else:
        path = grid_cache_path(disk, digest, resolution) if disk is not None else None
        arrays = _read_npz(path, GRID_KEYS) if path is not None else None
        if arrays is not None:
            geo = GridGeometry(mesh, arrays=arrays)
            source = "disk"
        else:
            exact = _MEMORY.get((digest, "exact", None))
            geo = GridGeometry(mesh, resolution=resolution, exact=exact)
            if path is not None:
                _write_npz(path, geo.to_arrays())
    _MEMORY[key] = geo
    return geo, source, time.perf_counter() - t0


def geometry_for(mesh, kind: str = "exact", resolution: int | None = None, cache_dir=None) -> MeshGeometry:
    """The geometry kernel of ``mesh`` (a ``Surface``, a trimesh.Trimesh or a mesh file path),
    built once.

    kind       : "exact" (ExactGeometry) or "grid" (GridGeometry)
    resolution : grid cells along the longest side (grid only; None: the default, 128)
    cache_dir  : directory of the on-disk grid cache; None: ``default_cache_dir()``; False: none
    """
    return load_or_build(mesh, kind, resolution, cache_dir)[0]


def _read_npz(path: Path, keys: tuple[str, ...]) -> dict | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if int(z["version"]) != FORMAT_VERSION:
                return None
            return {k: z[k] for k in keys}
    except (OSError, KeyError, ValueError):
        return None  # absent, unreadable or stale: rebuild


def _write_npz(path: Path, arrays: dict) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, version=np.int64(FORMAT_VERSION), **arrays)
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only or full disk only costs a rebuild next time
