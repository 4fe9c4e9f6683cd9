"""Object models: a triangle mesh in the object frame, or a shape derived from it.

Derived shapes: the bounding cylinder about the object's z axis (rotation-free, so a 2-DOF
space suffices), the convex hull and the axis-aligned bounding box.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh
import trimesh.poses

from .errors import MeshError

MESH_SUFFIXES = {".stl", ".obj", ".ply", ".off", ".glb", ".gltf"}


#: metres per unit of a mesh file
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
#: rotation taking the file's up axis to +z (right-handed): y up -> about x by +90 deg, x up -> about y by -90 deg
UP = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
}


def stable_rest(mesh: trimesh.Trimesh, n: int = 1) -> np.ndarray:
    """(4, 4) transform that sets ``mesh`` down on its n-th most probable stable pose (1-based),
    by ``trimesh.poses.compute_stable_poses`` (quasi-static toppling from the centre of mass),
    then moves the centre of mass over the origin: the part rests on z = 0 about its own axis.

    Ties in probability are broken by the resting normal, so the choice does not depend on
    rounding noise in the file. Raises MeshError when the mesh has fewer than n stable poses.
    """
    com = mesh.center_mass if mesh.is_watertight else mesh.convex_hull.center_mass
    transforms, probs = trimesh.poses.compute_stable_poses(mesh, center_mass=com)
    if len(transforms) < n:
        raise MeshError(f"the mesh has {len(transforms)} stable resting pose(s); rest: {{stable: {n}}} asks for pose {n}")
    keys = [(-round(float(p), 6), *np.round(t[2, :3], 4).tolist()) for t, p in zip(transforms, probs)]
    order = sorted(range(len(keys)), key=keys.__getitem__)
    tf = np.array(transforms[order[n - 1]], dtype=float)
    moved = tf[:3, :3] @ com + tf[:3, 3]
    tf[:2, 3] -= moved[:2]
    return tf


def place_mesh(mesh: trimesh.Trimesh, units: str = "m", up: str = "z", rest: int | None = None) -> trimesh.Trimesh:
    """A CAD mesh in the object frame: scaled to metres (``units``), turned so that the file's
    ``up`` axis points up (+z), and, if ``rest`` is n, set down on its n-th stable pose."""
    if units not in UNITS or up not in UP:
        raise MeshError(f"units must be one of {', '.join(UNITS)} and up one of {', '.join(UP)}")
    tf = np.eye(4)
    tf[:3, :3] = UNITS[units] * UP[up]
    if not np.allclose(tf, np.eye(4)):
        mesh.apply_transform(tf)
    if rest is not None:
        mesh.apply_transform(stable_rest(mesh, rest))
    return mesh


def load_mesh(path: str | Path, units: str = "m", up: str = "z", rest: int | None = None) -> tuple[trimesh.Trimesh, list[str]]:
    """Read a triangle mesh into the object frame (metres; see `place_mesh`) -> (mesh, warnings).

    Raises MeshError for a missing, unreadable, empty or non-mesh file.
    """
    path = Path(path)
    notes: list[str] = []
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path}: not a mesh file (expected one of {', '.join(sorted(MESH_SUFFIXES))})")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds; all mean "unreadable"
        raise MeshError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{path}: holds no triangle mesh")
    if len(loaded.faces) == 0 or len(loaded.vertices) < 3:
        raise MeshError(f"{path}: the mesh is empty (no faces)")
    if not np.all(np.isfinite(loaded.vertices)):
        raise MeshError(f"{path}: the mesh has non-finite vertex coordinates")
    size = float(np.max(loaded.extents)) * UNITS.get(units, 1.0)
    if size <= 0.0:
        raise MeshError(f"{path}: the mesh is degenerate (zero extent)")
    if size > 5.0 and units == "m":
        notes.append(
            f"{path}: the mesh is {size:.1f} units across; if it is in millimetres (it is then {size / 1000:.3f} m), "
            "add the line `units: mm` under `object:`"
        )
    elif size < 0.002:
        notes.append(f"{path}: the mesh is only {size * 1000:.2f} mm across (read in {units}); give its `units:`")
    if not loaded.is_watertight:
        notes.append(f"{path}: the mesh is not closed; inside/outside tests use the nearest face")
    try:
        place_mesh(loaded, units, up, rest)
    except MeshError as exc:
        raise MeshError(f"{path}: {exc}") from None
    return loaded, notes


@dataclass(frozen=True)
class Patch:
    """A planar region of the mesh (a trimesh facet, or a lone triangle) that a touch can aim at.

    faces  : (K,) int face indices; normal : (3,) unit outward normal; area : m^2
    """

    faces: np.ndarray
    normal: np.ndarray
    area: float
    centroid: np.ndarray


@dataclass
class ObjectModel:
    """A mesh in the object frame (metres), the object resting on z = 0.

    rotation_invariant : True when yawing the shape about the object z axis leaves it unchanged
    """

    name: str
    mesh: trimesh.Trimesh
    rotation_invariant: bool = False
    source: str = ""
    notes: list[str] = field(default_factory=list)

    @classmethod
    def from_file(cls, path: str | Path, name: str = "object", units: str = "m", up: str = "z",
                  rest: int | None = None) -> "ObjectModel":
        """The mesh of a file, placed in the object frame (`place_mesh`)."""
        mesh, notes = load_mesh(path, units, up, rest)
        return cls(name=name, mesh=mesh, source=str(path), notes=notes)

    @cached_property
    def height(self) -> float:
        """Top of the object above its resting plane, metres."""
        return float(self.mesh.bounds[1, 2])

    @cached_property
    def radius_xy(self) -> float:
        """Largest distance of a vertex from the object z axis, metres."""
        return float(np.max(np.linalg.norm(self.mesh.vertices[:, :2], axis=1)))

    @cached_property
    def min_width(self) -> float:
        """Smallest width of the object's footprint over all yaw angles (m): a line on the table
        closer than this to any other line cannot pass the object by."""
        xy = self.mesh.convex_hull.vertices[:, :2]
        theta = np.linspace(0.0, np.pi, 721)
        proj = xy @ np.stack([np.cos(theta), np.sin(theta)])  # (V, 721)
        return float(np.min(proj.max(axis=0) - proj.min(axis=0)))

    @cached_property
    def yaw_symmetries(self) -> list[float]:
        """Turns about the object z axis (radians, in (0, pi]) that map the mesh onto itself to
        within 0.5 mm: touch cannot tell those poses apart."""
        rng = np.random.default_rng(0)
        v = self.mesh.vertices
        pts = v[rng.choice(len(v), size=min(len(v), 400), replace=False)]
        out = []
        for turn in (np.pi / 2, 2 * np.pi / 3, np.pi):
            c, s = np.cos(turn), np.sin(turn)
            rot = pts @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
            _, dist, _ = trimesh.proximity.closest_point(self.mesh, rot)
            if float(np.max(dist)) < 5e-4:
                out.append(float(turn))
        return out

    @cached_property
    def bounding_radius(self) -> float:
        """Radius of a sphere about the object origin that holds the whole mesh."""
        return float(np.max(np.linalg.norm(self.mesh.vertices, axis=1)))

    #: grid cells along the longest side for the "grid" kernel (None: the kernel's default)
    grid_resolution: int | None = None

    def geometry(self, kind: str = "exact", resolution: int | None = None):
        """The batched query kernel for this mesh (built once, cached by mesh hash)."""
        from .geometry import geometry_for

        if kind == "grid" and resolution is None:
            resolution = self.grid_resolution
        return geometry_for(self.mesh, kind=kind, resolution=resolution)

    def grid_cell(self, resolution: int) -> float:
        """Cell size (m) of a grid with ``resolution`` cells along the padded longest side
        (the grid pads the bounding box by 10 % of its longest side plus 3 cells a side)."""
        longest = float(np.max(self.mesh.extents))
        return 1.2 * longest / (resolution - 6)

    @cached_property
    def patches(self) -> list[Patch]:
        """Planar patches, largest first: trimesh facets plus the triangles in none of them."""
        m = self.mesh
        out: list[Patch] = []
        in_facet = np.zeros(len(m.faces), dtype=bool)
        for faces, normal, area in zip(m.facets, m.facets_normal, m.facets_area):
            in_facet[faces] = True
            c = np.average(m.triangles_center[faces], axis=0, weights=m.area_faces[faces])
            out.append(Patch(np.asarray(faces), np.asarray(normal), float(area), c))
        for f in np.flatnonzero(~in_facet):
            out.append(Patch(np.array([f]), m.face_normals[f], float(m.area_faces[f]), m.triangles_center[f]))
        out.sort(key=lambda p: -p.area)
        return out


def bounding_cylinder(model: ObjectModel, sections: int = 64) -> ObjectModel:
    """The cylinder about the object z axis that bounds the mesh (rotation-free in yaw)."""
    lo, hi = model.mesh.bounds[0, 2], model.mesh.bounds[1, 2]
    # a polygon of `sections` sides circumscribing the circle of radius radius_xy
    r = model.radius_xy / np.cos(np.pi / sections)
    cyl = trimesh.creation.cylinder(radius=r, height=hi - lo, sections=sections)
    cyl.apply_translation([0.0, 0.0, (hi + lo) / 2.0])
    return ObjectModel(f"bounding_cylinder({model.name})", cyl, rotation_invariant=True, source=model.source)


def convex_hull(model: ObjectModel) -> ObjectModel:
    """The convex hull of the mesh."""
    return ObjectModel(f"convex_hull({model.name})", model.mesh.convex_hull, source=model.source)


def bounding_box(model: ObjectModel) -> ObjectModel:
    """The axis-aligned box (object frame) that bounds the mesh."""
    box = trimesh.creation.box(bounds=model.mesh.bounds)
    return ObjectModel(f"bounding_box({model.name})", box, source=model.source)


DERIVED_MODELS = {
    "bounding_cylinder": bounding_cylinder,
    "convex_hull": convex_hull,
    "bounding_box": bounding_box,
}
