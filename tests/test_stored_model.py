"""An object model kept on disk (engine/build/mesh_facts.py, ``<key>.model.npz``): a later
process builds the same model from it, to the bit, without importing trimesh; a stale or
broken file is computed again."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import TASKS
from procedural_parts import bored_block, boxes_part

from actsense.engine.build import mesh_facts
from actsense.primitives.geometry.cache import mesh_hash
from actsense.primitives.geometry.surface import DERIVED


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ACTSENSE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(mesh_facts, "_MEMORY", {})
    return tmp_path / "cache" / "mesh-facts"


def _exported(mesh, path, units_scale=1.0, up_y=False):
    """mesh written as an STL in other units and with y up (what ``units`` / ``up`` undo)."""
    m = mesh.copy()
    if up_y:  # the file's y is the part's z
        m.apply_transform(np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]]))
    m.apply_scale(units_scale)
    m.export(path)
    return path


def _same_value(a, b) -> bool:
    if isinstance(a, list):
        return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    return np.array_equal(np.asarray(a), np.asarray(b)) and np.asarray(a).dtype == np.asarray(b).dtype


PARTS = {
    # a half-turn symmetric step in millimetres with y up: placing it scales and turns the mesh
    "stepped_mm_y_up": (
        lambda: boxes_part([(-0.1, 0.1, -0.05, 0.05, 0.0, 0.03), (-0.1, 0.02, -0.05, 0.05, 0, 0.06)]),
        1000.0,
        True,
        "mm",
        "y",
    ),
    # a bored block in metres: curved faces, many facets of one triangle
    "bored_m": (lambda: bored_block(sections=24), 1.0, False, "m", "z"),
}


@pytest.mark.parametrize("name", sorted(PARTS))
def test_the_stored_model_is_the_loaded_one(cache, tmp_path, name):
    make, scale, up_y, units, up = PARTS[name]
    path = _exported(make(), tmp_path / f"{name}.stl", scale, up_y)
    loaded = mesh_facts.load_object(path, units, up)
    assert len(list(cache.glob("*.model.npz"))) == 1
    mesh_facts._MEMORY.clear()
    stored = mesh_facts.load_object(path, units, up)
    assert stored.surface is not loaded.surface and stored.surface._mesh is None  # read from the file
    for key in ("vertices", "faces", "triangles", *DERIVED):
        assert _same_value(getattr(stored.surface, key), getattr(loaded.surface, key)), key
    assert stored.notes == loaded.notes and stored.source == loaded.source
    assert stored.yaw_symmetries == loaded.yaw_symmetries
    assert (stored.height, stored.radius_xy, stored.bounding_radius) == (
        loaded.height,
        loaded.radius_xy,
        loaded.bounding_radius,
    )
    assert len(stored.patches) == len(loaded.patches)
    for p, q in zip(stored.patches, loaded.patches):
        assert np.array_equal(p.faces, q.faces) and np.array_equal(p.normal, q.normal)
        assert p.area == q.area and np.array_equal(p.centroid, q.centroid)
    assert mesh_hash(stored.surface) == mesh_hash(loaded.mesh)
    assert np.array_equal(stored.mesh.face_normals, loaded.mesh.face_normals)
    assert np.array_equal(stored.mesh.vertices, loaded.mesh.vertices)


def test_a_copy_in_another_process_keeps_a_turned_mesh_s_own_normals():
    import pickle

    import trimesh

    from actsense.primitives.object_model import ObjectModel

    mesh = bored_block(sections=24)
    mesh.face_normals  # held before the turn: trimesh turns them with the mesh
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.7, [0.3, 0.2, 1.0]))
    again = trimesh.Trimesh(np.array(mesh.vertices), np.array(mesh.faces), process=False)
    assert not np.array_equal(again.face_normals, mesh.face_normals)  # computed again: other bits
    copy = pickle.loads(pickle.dumps(ObjectModel("turned", mesh)))
    assert copy.surface._mesh is None  # the trimesh object is rebuilt, not pickled
    assert np.array_equal(copy.mesh.face_normals, mesh.face_normals)
    assert np.array_equal(copy.surface.face_normals, mesh.face_normals)


def test_a_broken_or_stale_store_is_computed_again(cache, tmp_path, monkeypatch):
    path = _exported(boxes_part([(-0.05, 0.05, -0.03, 0.03, 0.0, 0.04)]), tmp_path / "box.stl")
    first = mesh_facts.load_object(path)
    (stored,) = cache.glob("*.model.npz")
    stored.write_bytes(b"not an npz file")
    mesh_facts._MEMORY.clear()
    again = mesh_facts.load_object(path)
    assert again.surface._mesh is not None  # loaded from the mesh file
    assert np.array_equal(again.surface.face_normals, first.surface.face_normals)
    mesh_facts._MEMORY.clear()
    assert mesh_facts.load_object(path).surface._mesh is None  # and stored again
    with np.load(stored) as z:  # this format's version, but a field missing (an older layout)
        arrays = {k: z[k] for k in z.files}
    arrays["info"] = np.str_(json.dumps({"notes": []}))
    with open(stored, "wb") as f:
        np.savez(f, **arrays)
    mesh_facts._MEMORY.clear()
    assert mesh_facts.load_object(path).surface._mesh is not None
    monkeypatch.setattr(mesh_facts, "_versions", lambda: "trimesh 0.0, numpy 0.0")
    mesh_facts._MEMORY.clear()
    assert mesh_facts.load_object(path).surface._mesh is not None  # other library versions


def test_a_derived_shape_and_a_sweep_profile_are_kept_as_made(cache, tmp_path):
    from actsense.primitives.object_model import bounding_cylinder

    path = _exported(
        boxes_part([(-0.1, 0.1, -0.05, 0.05, 0.0, 0.03), (-0.1, 0.02, -0.05, 0.05, 0, 0.06)]), tmp_path / "s.stl"
    )
    base = mesh_facts.load_object(path)
    made = bounding_cylinder(base)
    first = mesh_facts.derived_object(base, "bounding_cylinder")
    profile = mesh_facts.stored_sweep_profile(base, 0.006)
    mesh_facts._MEMORY.clear()
    base = mesh_facts.load_object(path)
    again = mesh_facts.derived_object(base, "bounding_cylinder")
    assert again.surface._mesh is None and first.surface._mesh is not None  # the second from the file
    for model in (first, again):
        assert (model.name, model.rotation_invariant, model.source) == (made.name, True, str(path))
        for key in ("vertices", "faces", *DERIVED):
            assert _same_value(getattr(model.surface, key), getattr(made.surface, key)), key
    kept = mesh_facts.stored_sweep_profile(base, 0.006)
    assert base.surface._mesh is None  # no section was computed: the profile came from the file
    for key in ("heights", "width", "gaps", "area"):
        assert np.array_equal(getattr(kept, key), getattr(profile, key)), key
    assert (kept.footprint, kept.probe_radius, kept.alternatives(2)) == (
        profile.footprint,
        0.006,
        profile.alternatives(2),
    )
    assert base.sweep_profile(0.006) is kept
    assert kept.width_at(0.02) == profile.width_at(0.02)  # the sections, from the rebuilt mesh


PROBE = """
import json, sys
from actsense.engine.cli.main import main
code = main(["run", sys.argv[1], "--seed", "3", "--quiet", "--log", sys.argv[2], *sys.argv[3:]])
print(json.dumps({"code": code, "heavy": sorted(m for m in ("trimesh", "networkx", "scipy.ndimage") if m in sys.modules)}))
"""


def _end_record(log):
    return [json.loads(line) for line in log.read_text().splitlines() if '"end"' in line][-1]


RUNS = {
    "table2/v_block.yaml": ["--set", "subtasks.S.particles=2000", "--set", "limits.max_actions=3"],
    # a bounding cylinder swept by zig-zags, then the mesh
    "fig8/v_block_decoupled.yaml": ["--set", "limits.max_actions=4"],
}


@pytest.mark.parametrize("task", sorted(RUNS))
def test_a_second_run_imports_no_trimesh_and_runs_the_same(tmp_path, task):
    env = {**os.environ, "ACTSENSE_CACHE_DIR": str(tmp_path / "cache")}
    out = []
    for k in range(2):
        log = tmp_path / f"run{k}.jsonl"
        proc = subprocess.run(
            [sys.executable, "-c", PROBE, str(TASKS / task), str(log), *RUNS[task]],
            capture_output=True,
            text=True,
            env=env,
        )
        assert proc.returncode == 0, proc.stderr
        out.append((json.loads(proc.stdout.strip().splitlines()[-1]), _end_record(log)))
    (first, end0), (second, end1) = out
    assert "trimesh" in first["heavy"] and second["heavy"] == []
    assert first["code"] == second["code"] in (0, 1)
    keep = ("estimate", "target_estimate", "actions", "localized", "time")
    assert {k: end0.get(k) for k in keep} == {k: end1.get(k) for k in keep} and end0.get("actions")
