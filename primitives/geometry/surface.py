"""A placed triangle mesh as arrays: what a run reads of a mesh, without importing trimesh.

``Surface`` holds a mesh's vertices and faces and the values derived from them that the
geometry kernels, the action spaces and the object model read (``DERIVED``: face normals and
areas, triangle centres, bounds, extents, closedness, facets), each as trimesh computes it:
read from the ``trimesh.Trimesh`` the surface was made from, on first use, or given as arrays
stored earlier (``to_arrays`` / ``from_arrays``; an object model's disk cache,
engine/build/mesh_facts.py). Importing trimesh takes longer than the rest of a short run's
imports together, so a run whose surface comes from stored arrays never imports it unless
something asks for the library's object: ``trimesh``, the mesh the surface was made from, or
one rebuilt from the stored arrays (with the stored face normals) on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import trimesh

#: the derived values a surface keeps, each read from trimesh once
DERIVED = (
    "face_normals",
    "area_faces",
    "triangles_center",
    "bounds",
    "extents",
    "is_watertight",
    "is_winding_consistent",
    "facets",
    "facets_normal",
    "facets_area",
)
_FLAGS = ("is_watertight", "is_winding_consistent")


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    if a.flags.writeable:
        a = a.view()
        a.setflags(write=False)
    return a


class Surface:
    """vertices : (V, 3) float64 m, object frame; faces : (F, 3) int64; both read-only. The
    derived values are properties of the same names as trimesh's."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, derived: dict | None = None, mesh=None):
        self.vertices = _read_only(np.ascontiguousarray(vertices, dtype=np.float64))
        self.faces = _read_only(np.ascontiguousarray(faces, dtype=np.int64))
        self._derived = dict(derived or {})
        self._mesh = mesh
        self._triangles = None

    @classmethod
    def of(cls, mesh: trimesh.Trimesh) -> Surface:
        """The surface of a trimesh mesh, which it keeps: its derived values are read from it.
        The face normals are read at once: trimesh turns the normals a mesh already holds when
        the mesh is transformed, which differ in the last bits from normals computed again
        from the turned vertices, so a mesh rebuilt from a pickled or stored surface gets these."""
        surface = cls(mesh.vertices, mesh.faces, mesh=mesh)
        surface._value("face_normals")
        return surface

    # ------------------------------------------------------------------ derived values
    def _value(self, name: str):
        if name not in self._derived:
            value = getattr(self.trimesh, name)
            if name in _FLAGS:
                value = bool(value)
            elif name == "facets":
                value = [_read_only(np.asarray(f, dtype=np.int64)) for f in value]
            else:
                value = _read_only(np.asarray(value))
            self._derived[name] = value
        return self._derived[name]

    @property
    def face_normals(self) -> np.ndarray:
        return self._value("face_normals")

    @property
    def area_faces(self) -> np.ndarray:
        return self._value("area_faces")

    @property
    def triangles_center(self) -> np.ndarray:
        return self._value("triangles_center")

    @property
    def bounds(self) -> np.ndarray:
        return self._value("bounds")

    @property
    def extents(self) -> np.ndarray:
        return self._value("extents")

    @property
    def is_watertight(self) -> bool:
        return self._value("is_watertight")

    @property
    def is_winding_consistent(self) -> bool:
        return self._value("is_winding_consistent")

    @property
    def facets(self) -> list[np.ndarray]:
        return self._value("facets")

    @property
    def facets_normal(self) -> np.ndarray:
        return self._value("facets_normal")

    @property
    def facets_area(self) -> np.ndarray:
        return self._value("facets_area")

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) the faces' corners (trimesh's ``vertices[faces]``), kept in memory."""
        if self._triangles is None:
            self._triangles = _read_only(self.vertices[self.faces])
        return self._triangles

    # ------------------------------------------------------------------ the library's object
    @property
    def trimesh(self) -> trimesh.Trimesh:
        """The ``trimesh.Trimesh`` of this surface (built on first use from stored arrays)."""
        if self._mesh is None:
            import trimesh

            self._mesh = trimesh.Trimesh(
                self.vertices.copy(),
                self.faces.copy(),
                face_normals=self.face_normals,
                process=False,
                validate=False,
            )
        return self._mesh

    # ------------------------------------------------------------------ storing
    def to_arrays(self) -> dict:
        """Every derived value (read from trimesh where not yet known) as numpy arrays, for
        ``np.savez``; ``from_arrays`` gives the surface back."""
        out = {"vertices": self.vertices, "faces": self.faces}
        for name in DERIVED:
            value = self._value(name)
            if name == "facets":
                sizes = np.array([len(f) for f in value], dtype=np.int64)
                out["facets_offsets"] = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
                out["facets_faces"] = np.concatenate(value).astype(np.int64) if value else np.zeros(0, np.int64)
            else:
                out[name] = np.asarray(value)
        return out

    @classmethod
    def from_arrays(cls, arrays) -> Surface:
        """The surface ``to_arrays`` stored; KeyError when a value is missing."""
        derived = {}
        for name in DERIVED:
            if name == "facets":
                offsets, flat = np.asarray(arrays["facets_offsets"]), np.asarray(arrays["facets_faces"])
                derived[name] = [_read_only(flat[a:b]) for a, b in zip(offsets[:-1], offsets[1:])]
            elif name in _FLAGS:
                derived[name] = bool(arrays[name])
            else:
                derived[name] = _read_only(np.asarray(arrays[name]))
        return cls(arrays["vertices"], arrays["faces"], derived)

    def __getstate__(self) -> dict:
        """Pickled without the trimesh object (rebuilt on first use) or the corners; the face
        normals are always known (``of``), so a rebuilt mesh has the same ones."""
        state = self.__dict__.copy()
        state["_mesh"] = None
        state["_triangles"] = None
        return state
