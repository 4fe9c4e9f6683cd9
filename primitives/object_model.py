"""Object models: a triangle mesh in the object frame, or a shape derived from it.

Derived shapes: the bounding cylinder about the object's z axis (rotation-free, so a 2-DOF
space suffices), the convex hull and the axis-aligned bounding box.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from actsense.primitives.errors import MeshError
from actsense.primitives.geometry.surface import Surface

if TYPE_CHECKING:
    import trimesh

MESH_SUFFIXES = {".stl", ".obj", ".ply", ".off", ".glb", ".gltf"}

#: a mesh file larger than this is refused before it is read (bytes)
MAX_MESH_BYTES = 256 * 1024 * 1024
#: a mesh with more faces than this is refused (a binary STL: from its header, before reading)
MAX_FACES = 2_000_000
#: a mesh larger than this across (m) is refused: no probe's workspace is that large (a millimetre
#: export of a part up to 1 m, read as metres, stays under it and gets the `units: mm` warning)
MAX_SIZE_M = 1000.0
#: a mesh whose bounding box lies further than this from its origin (m) is refused: the object
#: frame is the file's origin, so every pose would be about that far point
MAX_OFFSET_M = 1000.0


def _check_file(path: Path) -> None:
    """Refuse, before reading, what cannot be a usable mesh file (size, STL header)."""
    if not path.is_file():
        if path.exists():
            raise MeshError(f"{path}: not a regular file (a directory or a device), not a mesh file")
        raise MeshError(f"{path}: mesh file not found")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path}: not a mesh file (expected one of {', '.join(sorted(MESH_SUFFIXES))})")
    size = path.stat().st_size
    if size == 0:
        raise MeshError(f"{path}: the file is empty (0 bytes)")
    if size > MAX_MESH_BYTES:
        raise MeshError(
            f"{path}: the file is {size / 2**20:.0f} MiB; meshes over {MAX_MESH_BYTES // 2**20} MiB "
            f"are refused (decimate it, e.g. to under {MAX_FACES:,} faces)"
        )
    if path.suffix.lower() == ".stl":
        _check_stl(path, size)


def _check_stl(path: Path, size: int) -> None:
    """A binary STL's header gives its face count: refuse a truncated or oversized one unread."""
    with path.open("rb") as f:
        head = f.read(84)
    if head[:5].lower() == b"solid":
        if size < 84 or 84 + 50 * int.from_bytes(head[80:84], "little") != size:
            return  # ASCII STL (a binary one may also start with "solid": then the sizes agree)
    if size < 84:
        raise MeshError(f"{path}: a binary STL needs an 84-byte header; the file has {size} bytes")
    n = int.from_bytes(head[80:84], "little")
    if n > MAX_FACES:
        raise MeshError(
            f"{path}: the STL header declares {n:,} faces; meshes over {MAX_FACES:,} faces are refused (decimate it)"
        )
    need = 84 + 50 * n
    if size < need:
        raise MeshError(
            f"{path}: truncated binary STL: the header declares {n:,} faces ({need:,} bytes) but the "
            f"file has {size:,} bytes ({(size - 84) // 50:,} whole faces)"
        )
    if n == 0:
        raise MeshError(f"{path}: the mesh is empty (the STL header declares 0 faces)")


def _obj_index_problem(path: Path) -> str | None:
    """The first face line of an OBJ whose index names no vertex (negative = relative), or None."""
    vertices = 0
    with path.open("r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            if line.startswith("v "):
                vertices += 1
            elif line.startswith("f "):
                for tok in line.split()[1:]:
                    try:
                        i = int(tok.split("/")[0])
                    except ValueError:
                        return f"line {lineno}: face index '{tok}' is not an integer"
                    if i == 0 or i > vertices or i < -vertices:
                        return (
                            f"line {lineno}: face index {i} names no vertex ({vertices} defined so far; "
                            f"negative indices count back from the last)"
                        )
    return None


def _read(path: Path) -> trimesh.Trimesh:
    import trimesh

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises many kinds; all mean "unreadable"
        where = _obj_index_problem(path) if path.suffix.lower() == ".obj" else None
        if where:
            raise MeshError(f"{path}: {where}") from None
        raise MeshError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from None
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        points = sum(len(g.vertices) for g in loaded.geometry.values() if isinstance(g, trimesh.PointCloud))
        if not meshes:
            if points:
                raise MeshError(
                    f"{path}: a point cloud of {points:,} points, no faces: actsense needs a surface "
                    "mesh (reconstruct one first, e.g. Poisson or ball pivoting)"
                )
            raise MeshError(f"{path}: no faces could be read (an empty mesh, or not valid {path.suffix} data)")
        loaded = loaded.to_geometry() if len(meshes) != len(loaded.geometry) or len(meshes) > 1 else meshes[0]
    if isinstance(loaded, trimesh.PointCloud):
        raise MeshError(
            f"{path}: a point cloud of {len(loaded.vertices):,} points, no faces: actsense needs a surface "
            "mesh (reconstruct one first, e.g. Poisson or ball pivoting)"
        )
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{path}: holds no triangle mesh")
    return loaded


def _row_keys(rows: np.ndarray, n: int) -> np.ndarray:
    """One int64 (or, past 2^63, one void) key per row of (M, K) vertex indices below n, equal
    rows giving equal keys: np.unique on them is a 1-D sort (np.unique(axis=0) is 10-50x slower)."""
    rows = np.asarray(rows, dtype=np.int64)
    if float(n) ** rows.shape[1] < 2.0**62:
        key = np.zeros(len(rows), dtype=np.int64)
        for k in range(rows.shape[1]):
            key = key * n + rows[:, k]
        return key
    return np.ascontiguousarray(rows).view(np.dtype((np.void, 8 * rows.shape[1]))).ravel()


def clean_mesh(mesh: trimesh.Trimesh, name: str = "the mesh") -> tuple[trimesh.Trimesh, list[str]]:
    """Drop what no query can use and report it -> (cleaned mesh, notes).

    Dropped (each counted in a note): faces with a non-finite vertex, faces naming a vertex
    that does not exist, degenerate faces (a repeated vertex or zero area), duplicate faces
    (the same three vertices after merging coincident ones). MeshError when no face is left.
    Vectorised over the faces; its time and memory per million faces: docs/performance.md.
    """
    import trimesh

    notes: list[str] = []
    v = np.asarray(mesh.vertices, dtype=float)
    f = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        raise MeshError(f"{name}: no faces could be read (an empty mesh, or not valid data for its format)")
    if len(f) > MAX_FACES:
        raise MeshError(f"{name}: {len(f):,} faces; meshes over {MAX_FACES:,} faces are refused (decimate it)")
    bad_index = np.any((f < 0) | (f >= len(v)), axis=1)
    if bad_index.any():
        notes.append(f"{name}: {int(bad_index.sum()):,} faces name vertices that do not exist: dropped")
        f = f[~bad_index]
    finite = np.all(np.isfinite(v), axis=1)
    if not finite.all():
        bad = ~np.all(finite[f], axis=1)
        notes.append(
            f"{name}: {int((~finite).sum()):,} vertices have NaN or infinite coordinates; the "
            f"{int(bad.sum()):,} faces using them are dropped"
        )
        f = f[~bad]
    if len(f) == 0:
        raise MeshError(f"{name}: no face is left once the faces with non-finite or missing vertices are dropped")
    if len(f) <= _TRIMESH_MERGE_FACES:  # trimesh's merge (to 1e-8), as trimesh loads a mesh
        m = trimesh.Trimesh(v, f, process=False, validate=False)
        m.remove_unreferenced_vertices()
        m.merge_vertices()
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
    else:  # big meshes: coincident vertices merged by one lexsort (trimesh's merge is 10x slower)
        v, f = _merge_exact(v, f)
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    del tri
    scale = float(np.max(v.max(axis=0) - v.min(axis=0)))
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    degenerate = repeated | (area2 <= 1e-12 * scale * scale)  # twice the area, relative to the size
    keep = ~degenerate
    key = _row_keys(np.sort(f, axis=1), len(v))
    order = np.argsort(key, kind="stable")
    unique = np.ones(len(f), dtype=bool)
    unique[order[1:][key[order[1:]] == key[order[:-1]]]] = False  # all but the first of equal faces
    duplicate = ~unique & keep
    keep &= unique
    if degenerate.any():
        notes.append(f"{name}: {int(degenerate.sum()):,} degenerate faces (zero area or a repeated vertex): dropped")
    if duplicate.any():
        notes.append(f"{name}: {int(duplicate.sum()):,} duplicate faces (the same three vertices): dropped")
    if not keep.any():
        raise MeshError(f"{name}: every face is degenerate (zero area): the mesh has no surface")
    if not keep.all():
        f = f[keep]
        used = np.flatnonzero(np.bincount(f.ravel(), minlength=len(v)))  # O(F), unlike np.unique
        remap = np.full(len(v), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        v, f = v[used], remap[f]
    return trimesh.Trimesh(v, f, process=False, validate=False), notes


#: meshes up to this many faces are merged by trimesh (as trimesh loads them); larger by _merge_exact
_TRIMESH_MERGE_FACES = 200_000


def _merge_exact(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices with identical coordinates -> (vertices, faces); unreferenced ones dropped."""
    used = np.flatnonzero(np.bincount(f.ravel(), minlength=len(v)))  # O(F), unlike np.unique
    v, f = v[used], np.searchsorted(used, f)
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]))
    sv = v[order]
    new = np.empty(len(v), dtype=bool)
    new[0] = True
    np.any(sv[1:] != sv[:-1], axis=1, out=new[1:])
    ids = np.cumsum(new) - 1
    inverse = np.empty(len(v), dtype=np.int64)
    inverse[order] = ids
    return sv[new], inverse[f]


def _shape_notes(mesh: trimesh.Trimesh, name: str) -> list[str]:
    """Warnings about the surface's shape: non-manifold edges, openings, disjoint bodies."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    notes: list[str] = []
    f = np.asarray(mesh.faces)
    edges = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)  # (3F, 2), every face's edges
    _, counts = np.unique(_row_keys(edges, len(mesh.vertices)), return_counts=True)
    del edges
    over = int(np.sum(counts > 2))
    open_edges = int(np.sum(counts == 1))
    if over:
        notes.append(
            f"{name}: {over:,} non-manifold edges (shared by more than two faces): nearest-face "
            "queries still work; inside/outside near them follows the nearest face"
        )
    if open_edges:
        notes.append(
            f"{name}: the mesh is not closed ({open_edges:,} edges border one face only): inside/outside "
            "tests use the nearest face, so a probe path through an opening may be taken as a contact"
        )
    n = len(mesh.vertices)
    graph = coo_matrix((np.ones(2 * len(f)), (np.r_[f[:, 0], f[:, 1]], np.r_[f[:, 1], f[:, 2]])), shape=(n, n))
    bodies, _ = connected_components(graph, directed=False)
    if bodies > 1:
        notes.append(f"{name}: {bodies} disjoint bodies: they are localized together, as one rigid object")
    return notes


#: metres per unit of a mesh file
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
#: rotation taking the file's up axis to +z (right-handed): y up -> about x by +90 deg, x up -> about y by -90 deg
UP = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
}


def stable_poses(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Every stable resting pose of ``mesh``, most probable first -> (transforms (K, 4, 4),
    probabilities (K,)), by ``trimesh.poses.compute_stable_poses`` (quasi-static toppling from
    the centre of mass); each transform sets the mesh down on z = 0 with its centre of mass over
    the origin. Pose n (1-based) is the n-th row, as ``rest: {stable: n}`` numbers them.

    Ties in probability are broken by the resting normal, so the order does not depend on
    rounding noise in the file.
    """
    import trimesh.poses

    com = mesh.center_mass if mesh.is_watertight else mesh.convex_hull.center_mass
    transforms, probs = trimesh.poses.compute_stable_poses(mesh, center_mass=com)
    keys = [(-round(float(p), 6), *np.round(t[2, :3], 4).tolist()) for t, p in zip(transforms, probs)]
    order = sorted(range(len(keys)), key=keys.__getitem__)
    out = np.zeros((len(order), 4, 4))
    for k, i in enumerate(order):  # a few stable poses, not particles
        tf = np.array(transforms[i], dtype=float)
        moved = tf[:3, :3] @ com + tf[:3, 3]
        tf[:2, 3] -= moved[:2]
        out[k] = tf
    return out, np.array([float(probs[i]) for i in order])


def face_groups(mesh: trimesh.Trimesh, transforms: np.ndarray, tol: float = 5e-4) -> np.ndarray:
    """(K,) int: stable poses that touch cannot tell apart share a number (the first pose's index).

    Poses f and g are alike when the mesh set down on g is the mesh set down on f turned about
    the vertical by some yaw (to within ``tol`` m on sampled surface points): a part whose
    symmetry maps one resting face onto another. Candidate turns pair the vertex of f farthest
    from the vertical axis with the vertices of g at the same radius and height.
    """
    k = len(transforms)
    group = np.arange(k)
    if k < 2:
        return group
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh, 300, seed=0)
    rested = []
    for tf in transforms:
        m = mesh.copy()
        m.apply_transform(tf)
        rested.append(m)
    for g in range(1, k):
        vg = rested[g].vertices
        query = trimesh.proximity.ProximityQuery(rested[g])
        for f in range(g):
            if group[f] != f or abs(rested[f].bounds[1, 2] - rested[g].bounds[1, 2]) > tol:
                continue
            vf = rested[f].vertices
            r_f = np.linalg.norm(vf[:, :2], axis=1)
            i = int(np.argmax(r_f))
            r_g = np.linalg.norm(vg[:, :2], axis=1)
            like = np.flatnonzero((np.abs(r_g - r_f[i]) < tol) & (np.abs(vg[:, 2] - vf[i, 2]) < tol))
            a = pts @ transforms[f][:3, :3].T + transforms[f][:3, 3]
            for j in like[:64]:
                turn = np.arctan2(vg[j, 1], vg[j, 0]) - np.arctan2(vf[i, 1], vf[i, 0])
                c, s_ = np.cos(turn), np.sin(turn)
                b = a @ np.array([[c, s_, 0.0], [-s_, c, 0.0], [0.0, 0.0, 1.0]])
                _, dist, _ = query.on_surface(b)
                if float(np.max(dist)) < tol:
                    group[g] = f
                    break
            if group[g] != g:
                break
    return group


def stable_rest(mesh: trimesh.Trimesh, n: int = 1) -> np.ndarray:
    """(4, 4) transform that sets ``mesh`` down on its n-th most probable stable pose (1-based)
    (see `stable_poses`): the part rests on z = 0 about its own axis. Raises MeshError when the
    mesh has fewer than n stable poses."""
    transforms, _ = stable_poses(mesh)
    if len(transforms) < n:
        raise MeshError(
            f"the mesh has {len(transforms)} stable resting pose(s); rest: {{stable: {n}}} asks for pose {n}"
        )
    return transforms[n - 1]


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


def load_mesh(
    path: str | Path, units: str = "m", up: str = "z", rest: int | None = None
) -> tuple[trimesh.Trimesh, list[str]]:
    """Read a triangle mesh into the object frame (metres; see `place_mesh`) -> (mesh, warnings).

    Bounded: files over MAX_MESH_BYTES and meshes over MAX_FACES faces are refused (a binary
    STL's face count is read from its header, before the data); peak memory is a few hundred
    bytes per face (about 0.5 GB at MAX_FACES). MeshError (one line, naming the file) for a
    missing, empty, truncated, unreadable or non-mesh file, a point cloud, a mesh with no face
    left after cleaning, one over MAX_SIZE_M across or over MAX_OFFSET_M from its origin.
    Cleaned and reported as warnings (``clean_mesh``, ``_shape_notes``): non-finite vertices,
    degenerate and duplicate faces are dropped; non-manifold edges, openings, disjoint bodies,
    sizes that suggest millimetres are reported.
    """
    path = Path(path)
    _check_file(path)
    loaded = _read(path)
    mesh, notes = clean_mesh(loaded, str(path))
    if len(mesh.vertices) < 3:
        raise MeshError(f"{path}: the mesh is empty (no faces)")
    v = np.asarray(mesh.vertices)
    lo, hi = v.min(axis=0), v.max(axis=0)
    scale = UNITS.get(units, 1.0)
    size = float(np.max(hi - lo)) * scale  # metres
    if size <= 0.0:
        raise MeshError(f"{path}: the mesh is degenerate (zero extent)")
    if size > MAX_SIZE_M:
        hint = (
            f": in millimetres it is {size / 1000:.3f} m (add the line `units: mm` under `object:`)"
            if units == "m"
            else ""
        )
        raise MeshError(
            f"{path}: the mesh is {size:,.1f} m across (read in {units}); no probe reaches across "
            f"{MAX_SIZE_M:g} m{hint}"
        )
    offset = float(np.linalg.norm((lo + hi) / 2.0)) * scale
    if offset > MAX_OFFSET_M:
        raise MeshError(
            f"{path}: the mesh lies {offset:,.1f} m from its own origin (georeferenced or world "
            "coordinates?); the object frame is the file's origin: move the mesh to it"
        )
    if size > 5.0 and units == "m":
        notes.append(
            f"{path}: the mesh is {size:.1f} units across; if it is in millimetres (it is then {size / 1000:.3f} m), "
            "add the line `units: mm` under `object:`"
        )
    elif size < 0.002:
        notes.append(f"{path}: the mesh is only {size * 1000:.2f} mm across (read in {units}); give its `units:`")
    if offset > max(1.0, 10.0 * size):
        notes.append(
            f"{path}: the mesh lies {offset:.2f} m from its own origin, {offset / size:.0f} times its size: "
            "the object frame is the file's origin"
        )
    notes += _shape_notes(mesh, str(path))
    try:
        place_mesh(mesh, units, up, rest)
    except MeshError as exc:
        raise MeshError(f"{path}: {exc}") from None
    return mesh, notes


@dataclass(frozen=True)
class Patch:
    """A planar region of the mesh (a trimesh facet, or a lone triangle) that a touch can aim at.

    faces  : (K,) int face indices; normal : (3,) unit outward normal; area : m^2
    """

    faces: np.ndarray
    normal: np.ndarray
    area: float
    centroid: np.ndarray


def _sweep_key(probe_radius: float, clearance: float, samples: int) -> tuple:
    """What an object model's kept sweep profiles are found by."""
    return (round(float(probe_radius), 9), round(float(clearance), 9), int(samples))


@dataclass
class ObjectModel:
    """A mesh in the object frame (metres), the object resting on z = 0.

    surface : the mesh's arrays (``Surface``; a ``trimesh.Trimesh`` given here is wrapped in
    one); what the kernels, the action spaces and this class's own figures read. ``mesh`` is
    the trimesh object, for what only the library computes (stable poses, sections, hulls).
    rotation_invariant : True when yawing the shape about the object z axis leaves it unchanged
    """

    name: str
    surface: Surface
    rotation_invariant: bool = False
    source: str = ""
    notes: list[str] = field(default_factory=list)

    def __post_init__(self):
        if not isinstance(self.surface, Surface):
            self.surface = Surface.of(self.surface)

    @classmethod
    def from_file(
        cls, path: str | Path, name: str = "object", units: str = "m", up: str = "z", rest: int | None = None
    ) -> "ObjectModel":
        """The mesh of a file, placed in the object frame (`place_mesh`)."""
        mesh, notes = load_mesh(path, units, up, rest)
        return cls(name=name, surface=mesh, source=str(path), notes=notes)

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The ``trimesh.Trimesh`` of the surface (imports trimesh)."""
        return self.surface.trimesh

    #: the figures of the model an object model's disk cache keeps (``remember``)
    REMEMBERED = ("yaw_symmetries",)

    def remember(self, values: dict) -> None:
        """Take the figures named in ``REMEMBERED`` from ``values`` (as this model computed them
        for the same surface earlier) instead of computing them again."""
        for name in self.REMEMBERED:
            if name in values:
                self.__dict__[name] = values[name]

    @cached_property
    def height(self) -> float:
        """Top of the object above its resting plane, metres."""
        return float(self.surface.bounds[1, 2])

    @cached_property
    def stable_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(transforms (K, 4, 4), probabilities (K,)) of the mesh's stable poses, most probable
        first (see `stable_poses`); what a space's face DOF ranges over."""
        return stable_poses(self.mesh)

    @cached_property
    def face_groups(self) -> np.ndarray:
        """(K,) int over the stable poses: poses touch cannot tell apart (the part's symmetry maps
        one onto the other) share a number (see `face_groups`)."""
        return face_groups(self.mesh, self.stable_poses[0])

    @cached_property
    def radius_xy(self) -> float:
        """Largest distance of a vertex from the object z axis, metres."""
        return float(np.max(np.linalg.norm(self.surface.vertices[:, :2], axis=1)))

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
        import trimesh

        rng = np.random.default_rng(0)
        v = self.surface.vertices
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
        return float(np.max(np.linalg.norm(self.surface.vertices, axis=1)))

    #: grid cells along the longest side for the "grid" kernel (None: the kernel's default)
    grid_resolution: int | None = None

    def __getstate__(self) -> dict:
        """Pickled without the kept kernels (the exact kernel's tree cannot be pickled; a copy
        gets them from the cache)."""
        state = self.__dict__.copy()
        state.pop("_geometries", None)
        return state

    def geometry(self, kind: str = "exact", resolution: int | None = None):
        """The batched query kernel for this mesh (built once, cached by mesh hash; kept on the
        model too, so that a likelihood's calls do not hash the mesh again each time)."""
        from actsense.primitives.geometry import geometry_for

        if kind == "grid" and resolution is None:
            resolution = self.grid_resolution
        kept = self.__dict__.setdefault("_geometries", {})
        key = (kind, resolution)
        if key not in kept:
            kept[key] = geometry_for(self.surface, kind=kind, resolution=resolution)
        return kept[key]

    def grid_cell(self, resolution: int) -> float:
        """Cell size (m) of a grid with ``resolution`` cells along the padded longest side
        (the grid pads the bounding box by 10 % of its longest side plus 3 cells a side)."""
        longest = float(np.max(self.surface.extents))
        return 1.2 * longest / (resolution - 6)

    def sweep_profile(self, probe_radius: float, clearance: float = 0.002, samples: int = 40) -> "SweepProfile":
        """How well horizontal sweeps of a probe of ``probe_radius`` m meet the part at candidate
        probe-centre heights (see ``sweep_profile``); cached per (radius, clearance, samples)."""
        key = _sweep_key(probe_radius, clearance, samples)
        cache = self.__dict__.setdefault("_sweep_profiles", {})
        if key not in cache:
            cache[key] = sweep_profile(self.mesh, probe_radius, clearance, samples)
        return cache[key]

    def remember_sweep_profile(self, profile: "SweepProfile", clearance: float = 0.002, samples: int = 40) -> None:
        """Take ``profile`` (``sweep_profile(profile.probe_radius, clearance, samples)`` of this
        model's surface, computed earlier) instead of computing it again."""
        key = _sweep_key(profile.probe_radius, clearance, samples)
        self.__dict__.setdefault("_sweep_profiles", {})[key] = profile

    @cached_property
    def patches(self) -> list[Patch]:
        """Planar patches, largest first: trimesh facets plus the triangles in none of them."""
        m = self.surface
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


# ---------------------------------------------------------------- cross-sections for sweeps

#: yaw angles (rad, over a half turn: a width is the same at theta and theta + pi) at which
#: section widths are measured
_YAWS = np.linspace(0.0, np.pi, 180, endpoint=False)


@dataclass(frozen=True)
class SweepProfile:
    """Cross-sections of a part at candidate sweep heights, as a horizontal sweep line sees them.

    A straight line of the probe centre at height h, across the table, meets the part iff its
    offset lies in the projection of the section at h, dilated by the probe radius r, onto the
    line's normal. Each section polygon projects onto one interval; intervals that overlap (a
    gap narrower than the probe) merge. ``width`` is the shortest, over every yaw of the part, of
    the longest merged interval: parallel lines closer than it meet the part at any yaw and
    position (the lower bound: material above or below h only adds contacts).

    heights   : (H,) m, probe-centre heights in the object frame (the part rests on z = 0), from
                r + clearance up to the top
    width     : (H,) m, the guaranteed-contact width at each height (0 where the section is empty)
    gaps      : (H,) m, the widest gap a line passes through between parts of the section
                (0 where no line can pass between them, at any yaw): the section is hollow there
    area      : (H,) m^2, the section's area
    footprint : m, the footprint's narrowest width plus 2 r: what a section that fills the
                bounding cylinder's footprint (a prism) would give
    """

    heights: np.ndarray
    width: np.ndarray
    gaps: np.ndarray
    area: np.ndarray
    footprint: float
    probe_radius: float

    @property
    def fill(self) -> np.ndarray:
        """(H,) width / footprint: 1 where the section spans the part's full footprint."""
        return self.width / self.footprint

    @property
    def robust_width(self) -> np.ndarray:
        """(H,) the smallest width within half a probe radius above or below each height: a
        height just beside a slot or a step ranks below one with margin on both sides."""
        dz = np.abs(self.heights[:, None] - self.heights[None, :])
        near = dz <= 0.5 * self.probe_radius + 1e-12
        return np.min(np.where(near, self.width[None, :], np.inf), axis=1)

    def ranked(self) -> np.ndarray:
        """(H,) height indices, best first: the widest robust width (within 2 %), then the
        largest section (the one that fills the bounding model best), then nearest half height."""
        robust = self.robust_width
        if robust.max() <= 0:
            return np.argsort(np.abs(self.heights - self.heights.mean()))
        tier = np.floor(robust / (0.02 * robust.max()) + 1e-9)
        area_tier = np.floor(self.area / (0.02 * max(self.area.max(), 1e-12)) + 1e-9)
        mid = np.abs(self.heights - 0.5 * (self.heights[0] + self.heights[-1]))
        return np.lexsort((mid, -area_tier, -tier))

    def best(self) -> float:
        """The best sweep height (m above the resting plane)."""
        return float(self.heights[self.ranked()[0]])

    def alternatives(self, count: int = 2, apart: float | None = None) -> list[float]:
        """Up to ``count`` good heights, best first, each ``apart`` m (default 2 r) from the
        others, all with a width at least 90 % of the best one's (repeats the best if none)."""
        apart = 2.0 * self.probe_radius if apart is None else apart
        order = self.ranked()
        good = self.robust_width[order[0]] * 0.9
        out = [float(self.heights[order[0]])]
        for i in order[1:]:
            if len(out) >= count:
                break
            if self.robust_width[i] >= good and all(abs(self.heights[i] - h) >= apart for h in out):
                out.append(float(self.heights[i]))
        while len(out) < count:
            out.append(out[0])
        return out

    def width_at(self, height: float) -> tuple[float, float, float]:
        """(width, gap, area) of the section at exactly ``height`` (m); see the class doc."""
        mesh = getattr(self._mesh, "trimesh", self._mesh)  # a Surface's library object
        w, g, a = _section_widths(mesh, np.array([height]), self.probe_radius)
        return float(w[0]), float(g[0]), float(a[0])

    def to_arrays(self) -> dict:
        """The profile as numpy arrays (``from_arrays`` gives it back)."""
        names = ("heights", "width", "gaps", "area", "footprint", "probe_radius")
        return {name: np.asarray(getattr(self, name)) for name in names}

    @classmethod
    def from_arrays(cls, arrays, mesh: "trimesh.Trimesh | Surface") -> "SweepProfile":
        """The profile ``to_arrays`` gave, of ``mesh`` (for ``width_at``); KeyError if incomplete."""
        lines = [np.array(arrays[name], dtype=np.float64) for name in ("heights", "width", "gaps", "area")]
        return cls(*lines, float(arrays["footprint"]), float(arrays["probe_radius"]), mesh)

    _mesh: trimesh.Trimesh | Surface | None = field(default=None, repr=False, compare=False)


def _section_widths(mesh: trimesh.Trimesh, heights: np.ndarray, radius: float):
    """(width, gaps, area), each (H,), of the horizontal sections at ``heights`` (see
    SweepProfile). One ``mesh_multiplane`` slice for all heights; per height, the section's
    loops are the connected components of its segments (scipy), each projected over every yaw
    at once; loops nested in others (holes, walls around a bore) merge into their outer loop's
    interval. Area from the divergence theorem, 1/2 sum of (midpoint . outward normal) length."""
    import trimesh
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    lo, hi = mesh.bounds[:, 2]
    width = np.zeros(len(heights))
    gaps = np.zeros(len(heights))
    area = np.zeros(len(heights))
    inside = np.flatnonzero((heights > lo) & (heights < hi))
    if inside.size == 0:
        return width, gaps, area
    dirs = np.stack([np.cos(_YAWS), np.sin(_YAWS)])  # (2, T): the lines' normal in the part frame
    lines, to_3d, faces = trimesh.intersections.mesh_multiplane(mesh, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], heights[inside])
    for k, seg, T, fidx in zip(inside, lines, to_3d, faces):
        if seg is None or len(seg) == 0:
            continue
        xy = np.asarray(seg, dtype=float)[:, :, :2] @ T[:2, :2].T + T[:2, 3]  # (S, 2, 2) part frame
        # loops: segments sharing an endpoint (merged on a 1e-7 m grid)
        keys = np.round(xy.reshape(-1, 2) / 1e-7).astype(np.int64)
        _, node = np.unique(keys, axis=0, return_inverse=True)
        node = node.reshape(-1, 2)
        n = int(node.max()) + 1
        graph = coo_matrix((np.ones(len(node)), (node[:, 0], node[:, 1])), shape=(n, n))
        ncomp, label = connected_components(graph, directed=False)
        seg_label = label[node[:, 0]]
        point_label = np.repeat(seg_label, 2)
        by_loop = np.argsort(point_label, kind="stable")
        starts = np.searchsorted(point_label[by_loop], np.arange(ncomp))
        proj = xy.reshape(-1, 2)[by_loop] @ dirs  # (2S, T), grouped by loop
        L = np.minimum.reduceat(proj, starts, axis=0) - radius  # (loops, T)
        Hh = np.maximum.reduceat(proj, starts, axis=0) + radius
        normals = mesh.face_normals[np.asarray(fidx)][:, :2]
        nrm = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.where(nrm > 1e-12, normals / np.maximum(nrm, 1e-12), 0.0)
        mid = xy.mean(axis=1)
        length = np.linalg.norm(xy[:, 1] - xy[:, 0], axis=1)
        area[k] = max(0.5 * float(np.sum(np.einsum("ij,ij->i", mid, normals) * length)), 0.0)
        order = np.argsort(L, axis=0)  # merge the loops' intervals, per yaw
        L = np.take_along_axis(L, order, axis=0)
        Hh = np.take_along_axis(Hh, order, axis=0)
        reach = np.maximum.accumulate(Hh, axis=0)  # the merged run's right end so far
        gap = np.zeros_like(L)
        gap[1:] = np.maximum(L[1:] - reach[:-1], 0.0)  # > 0: a new run starts (a line passes)
        run_start = np.where(gap > 0, L, -np.inf)
        run_start[0] = L[0]
        run_start = np.maximum.accumulate(run_start, axis=0)
        width[k] = float(np.max(reach - run_start, axis=0).min())
        gaps[k] = float(gap.max())
    return width, gaps, area


def sweep_profile(
    mesh: trimesh.Trimesh, probe_radius: float, clearance: float = 0.002, samples: int = 40
) -> SweepProfile:
    """The part's SweepProfile at ``samples`` probe-centre heights from r + clearance (the lowest
    a probe centre may go above the table) to just below the top, avoiding face planes."""
    lo, hi = mesh.bounds[:, 2]
    z0 = lo + probe_radius + clearance
    z1 = hi - probe_radius  # higher, the probe meets the top edge before the side
    if z1 <= z0:
        heights = np.array([0.5 * (lo + hi)])
    else:
        # a small irrational shift keeps samples off the round heights where faces lie
        heights = z0 + (z1 - z0) * (np.arange(samples) + 0.5 - 0.0123456) / samples
    width, gaps, area = _section_widths(mesh, heights, probe_radius)
    xy = mesh.convex_hull.vertices[:, :2]
    proj = xy @ np.stack([np.cos(_YAWS), np.sin(_YAWS)])
    footprint = float(np.min(proj.max(axis=0) - proj.min(axis=0))) + 2.0 * probe_radius
    return SweepProfile(heights, width, gaps, area, footprint, float(probe_radius), mesh)


def bounding_cylinder(model: ObjectModel, sections: int = 64) -> ObjectModel:
    """The cylinder about the object z axis that bounds the mesh (rotation-free in yaw)."""
    import trimesh

    lo, hi = model.surface.bounds[0, 2], model.surface.bounds[1, 2]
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
    import trimesh

    box = trimesh.creation.box(bounds=model.surface.bounds)
    return ObjectModel(f"bounding_box({model.name})", box, source=model.source)


DERIVED_MODELS = {
    "bounding_cylinder": bounding_cylinder,
    "convex_hull": convex_hull,
    "bounding_box": bounding_box,
}
