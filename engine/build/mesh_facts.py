"""What the checks need to know about a mesh, cached by the file's content hash.

``actsense validate`` asks a few facts of the task's mesh (does it load, its bounds, height,
radius, yaw symmetries, unit warnings). Loading a mesh means importing trimesh (over a second: docs/performance.md),
so the facts are kept on disk per (sha256 of the file's bytes, units, up, rest) under
``$ACTSENSE_CACHE_DIR`` (default ``~/.cache/actsense``) in ``mesh-facts/``: a second validate
of the same mesh imports no geometry library at all. A changed file has another hash.

`load_object` is the one place a task's mesh is loaded into an ObjectModel; within a process
it is loaded once per content and placement (the checks and the builder share it). Across
processes too: the placed mesh's ``Surface`` arrays (as trimesh computed them), its notes and
the model's remembered figures (``ObjectModel.REMEMBERED``) are kept beside the facts
(``<key>.model.npz``, meshes up to ``STORED_FACES`` faces), so a later run builds the same
model from them without importing trimesh; so are the shapes derived from a model
(``derived_object``: the bounding cylinder, ...) and a model's sweep profiles
(``stored_sweep_profile``: a zig-zag's heights). Each file records the trimesh and numpy
versions that computed it; another version computes it again.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

from actsense.primitives.errors import MeshError

#: metres per unit of each `object.units` (as primitives/object_model.py reads them; kept here so
#: that validate's unit checks import no geometry library)
UNIT_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}

#: bump when the facts change meaning
FACTS_VERSION = 2
#: bump when the stored model's arrays change meaning
MODEL_VERSION = 2
#: the largest mesh (faces) whose model is stored: its facets and yaw symmetries are computed
#: when it is stored, which takes seconds past this size
STORED_FACES = 20000
_PATH = "\0path\0"  # stands for the mesh's path inside stored notes
_MEMORY: dict[tuple, object] = {}


@dataclass(frozen=True)
class MeshFacts:
    """bounds : [[x, y, z] low, [x, y, z] high] m, object frame; height, radius_xy : m;
    yaw_symmetries : radians; notes : warnings about the file (units, not closed)."""

    faces: int
    bounds: list
    height: float
    radius_xy: float
    yaw_symmetries: list
    notes: list


def is_size_note(note: str) -> bool:
    """Whether a mesh note is the loader's guess at the units from the size alone (the checks
    judge the size against the declared units, the probe and the workspace instead)."""
    return " units across; if it is in millimetres" in note or " mm across (read in " in note


def rest_index(spec) -> int | None:
    """A TaskGraphSpec's ``object.rest`` as the 1-based stable pose it asks for (None: the
    file's own frame)."""
    rest = spec.object.rest
    return None if rest is None else 1 if rest == "stable" else rest.stable


def _cache_dir() -> Path:
    env = os.environ.get("ACTSENSE_CACHE_DIR")
    return (Path(env) if env else Path.home() / ".cache" / "actsense") / "mesh-facts"


def _key(path: Path, units: str, up: str, rest: int | None) -> tuple[str, str]:
    """(content hash, cache key) of a mesh file and its placement; MeshError if unreadable."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MeshError(f"{path}: mesh file not found") from None
    except OSError as exc:
        raise MeshError(f"{path}: cannot read mesh ({exc.strerror or exc})") from None
    digest = hashlib.sha256(data).hexdigest()
    key = hashlib.sha256(f"{digest}|{units}|{up}|{rest}|{FACTS_VERSION}".encode()).hexdigest()
    return digest, key


def load_object(path: str | Path, units: str = "m", up: str = "z", rest: int | None = None):
    """The ObjectModel of a mesh file (`ObjectModel.from_file`), loaded once per process per
    content and placement; each call returns its own shallow copy (the mesh is shared)."""
    from actsense.primitives.object_model import ObjectModel

    path = Path(path)
    _, key = _key(path, units, up, rest) if path.is_file() else ("", str(path))
    if key not in _MEMORY:
        stored = _cache_dir() / f"{key}.model.npz" if path.is_file() else None
        model = _read_model(stored, str(path)) if stored else None
        if model is None:
            model = ObjectModel.from_file(path, name="object", units=units, up=up, rest=rest)
            if stored:
                _store_model(stored, model, str(path))
        _MEMORY[key] = model
    model = copy.copy(_MEMORY[key])
    model.source, model.notes = str(path), list(model.notes)
    return model


def derived_object(model, shape: str):
    """``DERIVED_MODELS[shape](model)`` (the bounding cylinder, the convex hull, the box), kept
    like ``load_object``'s models: in memory, and on disk keyed by the model's surface and the
    shape, so a later run of a task with a derived shape does not import trimesh either."""
    from actsense.primitives.geometry.cache import mesh_hash
    from actsense.primitives.object_model import DERIVED_MODELS

    key = hashlib.sha256(f"{mesh_hash(model.surface)}|{model.name}|{shape}|{MODEL_VERSION}".encode()).hexdigest()
    if key not in _MEMORY:
        stored = _cache_dir() / f"{key}.model.npz"
        made = _read_model(stored, model.source)
        if made is None:
            made = DERIVED_MODELS[shape](model)
            _store_model(stored, made, model.source)
        _MEMORY[key] = made
    made = copy.copy(_MEMORY[key])
    made.source, made.notes = model.source, list(made.notes)
    return made


def stored_sweep_profile(model, probe_radius: float):
    """``model.sweep_profile(probe_radius)`` (what a zig-zag's heights come from; its sections
    are trimesh's), kept on disk per (the model's surface, the radius), so a later run of the
    same task does not import trimesh for it."""
    from actsense.primitives.geometry.cache import mesh_hash
    from actsense.primitives.object_model import SweepProfile

    r = float(probe_radius)
    key = hashlib.sha256(f"{mesh_hash(model.surface)}|sweep|{r!r}|{MODEL_VERSION}".encode()).hexdigest()
    stored = _cache_dir() / f"{key}.sweep.npz"
    arrays = _read_npz(stored)
    try:
        if arrays is not None:
            profile = SweepProfile.from_arrays(arrays, model.surface)
            model.remember_sweep_profile(profile)
            return profile
    except (KeyError, ValueError, TypeError):
        pass
    profile = model.sweep_profile(r)
    _write_npz(stored, profile.to_arrays())
    return profile


def _versions() -> str:
    """The versions of the libraries that compute a stored model's arrays."""
    from importlib.metadata import version

    import numpy

    return f"trimesh {version('trimesh')}, numpy {numpy.__version__}"


def _read_model(stored: Path, source: str):
    """The ObjectModel stored at ``stored`` for the mesh file ``source``, or None (absent,
    unreadable, of another format or library version)."""
    from actsense.primitives.geometry.surface import Surface
    from actsense.primitives.object_model import ObjectModel

    z = _read_npz(stored)
    if z is None:
        return None
    try:
        surface = Surface.from_arrays(z)
        info = json.loads(str(z["info"]))
        model = ObjectModel(
            str(info["name"]),
            surface,
            rotation_invariant=bool(info["rotation_invariant"]),
            source=source,
            notes=[str(n).replace(_PATH, source) for n in info["notes"]],
        )
        model.remember(dict(info["remembered"]))
    except (KeyError, ValueError, TypeError, AttributeError):
        return None
    return model


def _store_model(stored: Path, model, source: str) -> None:
    """Keep ``model``'s surface, name, notes and remembered figures at ``stored`` (atomically; a
    cache that cannot be written is only slower), if it has at most ``STORED_FACES`` faces."""
    import numpy as np

    if len(model.surface.faces) > STORED_FACES:
        return
    arrays = model.surface.to_arrays()
    info = {
        "name": model.name,
        "rotation_invariant": bool(model.rotation_invariant),
        "notes": [n.replace(source, _PATH) for n in model.notes] if source else list(model.notes),
        "remembered": {name: getattr(model, name) for name in model.REMEMBERED},
    }
    _write_npz(stored, {"info": np.str_(json.dumps(info)), **arrays})


def _read_npz(stored: Path) -> dict | None:
    """The arrays ``_write_npz`` kept at ``stored``, or None (absent, unreadable, of another
    format or library version)."""
    import numpy as np

    try:
        with np.load(stored, allow_pickle=False) as z:
            if int(z["version"]) != MODEL_VERSION or str(z["libraries"]) != _versions():
                return None
            return {name: z[name] for name in z.files}
    except (OSError, KeyError, ValueError, TypeError, EOFError):
        return None


def _write_npz(stored: Path, arrays: dict) -> None:
    """``arrays`` at ``stored`` with this format's and the libraries' versions, atomically; a
    cache that cannot be written is only slower."""
    import numpy as np

    try:
        stored.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=stored.parent, suffix=".npz.tmp")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, version=np.int64(MODEL_VERSION), libraries=np.str_(_versions()), **arrays)
        os.replace(tmp, stored)
    except OSError:
        pass


def mesh_facts(path: str | Path, units: str = "m", up: str = "z", rest: int | None = None) -> MeshFacts:
    """The facts of a mesh file, from the disk cache when its content was seen before.

    Raises MeshError when the file cannot be read as a mesh.
    """
    path = Path(path)
    stored = _stored(path, units, up, rest, ".json")
    try:
        raw = json.loads(stored.read_text(encoding="utf-8"))
        facts = MeshFacts(**raw)
        return MeshFacts(**{**raw, "notes": [n.replace(_PATH, str(path)) for n in facts.notes]})
    except (OSError, ValueError, TypeError):
        pass
    model = load_object(path, units, up, rest)
    faces = len(model.surface.faces)
    facts = MeshFacts(
        faces=faces,
        bounds=model.surface.bounds.tolist(),
        height=model.height,
        radius_xy=model.radius_xy,
        yaw_symmetries=model.yaw_symmetries if faces <= 20000 else [],
        notes=list(model.notes),
    )
    _store(stored, {**asdict(facts), "notes": [n.replace(str(path), _PATH) for n in facts.notes]})
    return facts


def stable_pose_probabilities(path: str | Path, units: str = "m", up: str = "z", rest: int | None = None) -> list:
    """The probabilities of the placed mesh's stable poses, most probable first (pose n is the
    n-th; see primitives.object_model.stable_poses), from the disk cache when seen before.

    Raises MeshError when the file cannot be read as a mesh.
    """
    path = Path(path)
    stored = _stored(path, units, up, rest, ".stable.json")
    try:
        return [float(p) for p in json.loads(stored.read_text(encoding="utf-8"))]
    except (OSError, ValueError, TypeError):
        pass
    from actsense.primitives.object_model import stable_poses

    _, probs = stable_poses(load_object(path, units, up, rest).mesh)
    out = [float(p) for p in probs]
    _store(stored, out)
    return out


def _stored(path: Path, units: str, up: str, rest: int | None, suffix: str) -> Path:
    """Where the disk cache keeps a fact of this mesh file and placement; MeshError if no file."""
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    return _cache_dir() / f"{_key(path, units, up, rest)[1]}{suffix}"


def _store(target: Path, data) -> None:
    """Write atomically; a cache that cannot be written is only slower."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(data, f)
        os.replace(tmp, target)
    except OSError:
        pass
