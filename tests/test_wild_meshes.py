"""Meshes from the wild: each gets a clear error or a documented warning, in bounded time.

The meshes are generated into tmp_path by engine/tools/benchmarks/meshes.py (the same ones
`actsense benchmark meshes` times); the expected outcome of each is written here.
"""

from __future__ import annotations

import numpy as np
import pytest

from actsense.engine.tools.benchmarks.meshes import WILD, measure
from actsense.engine.build.loader import check_file
from actsense.primitives.errors import MeshError
from actsense.primitives.object_model import MAX_FACES, ObjectModel, clean_mesh

# name -> (outcome, words every message must hold, faces kept or None)
EXPECTED = {
    "empty": ("error", ["empty (0 bytes)"], None),
    "truncated_stl": ("error", ["truncated binary STL", "1,000 faces", "12 whole faces"], None),
    "header_over_cap": ("error", ["3,000,000 faces", f"{MAX_FACES:,}"], None),
    "nan_vertices": (
        "warnings",
        ["2 vertices have NaN or infinite", "2 faces using them are dropped", "not closed"],
        10,
    ),
    "degenerate_faces": ("warnings", ["3 degenerate faces", "dropped"], 12),
    "duplicate_faces": ("warnings", ["6 duplicate faces", "dropped"], 12),
    "non_manifold": ("warnings", ["1 non-manifold edges"], 13),
    "open_shell": ("warnings", ["not closed (4 edges"], 10),
    "disjoint_bodies": ("warnings", ["3 disjoint bodies", "one rigid object"], 36),
    "kilometres": ("error", ["2,000.0 m across", "in millimetres it is 2.000 m", "units: mm"], None),
    "millimetres": ("warnings", ["100.0 units across", "0.100 m"], 12),
    "km_offset": ("error", ["5,831.0 m from its own origin"], None),
    "obj_negative": ("ok", [], 4),
    "obj_bad_index": ("error", ["line 5: face index -4 names no vertex"], None),
    "ply_point_cloud": ("error", ["point cloud of 5,000 points", "no faces"], None),
    "all_degenerate": ("error", ["every face is degenerate"], None),
    "ascii_garbage": ("error", ["no faces could be read"], None),
}


@pytest.mark.parametrize("name", list(EXPECTED))
def test_wild_mesh(name, tmp_path):
    outcome, words, faces = EXPECTED[name]
    path = WILD[name][1](tmp_path)
    r = measure(path)
    assert r["outcome"] == outcome, r
    text = " | ".join(r["messages"])
    for w in words:
        assert w in text, (w, text)
    assert all(m.startswith(str(path)) and "\n" not in m for m in r["messages"])  # one line, naming the file
    if faces is not None:
        assert r["faces"] == faces


def test_a_million_faces_loads_within_the_bounds(tmp_path):
    path = WILD["million_faces"][1](tmp_path)
    r = measure(path)
    assert r["outcome"] == "ok", r
    assert r["faces"] == 12 * 289**2
    assert r["peak_mib"] < 1024  # bound: ~450 bytes per face (CPU ~2.5 s; wall depends on load)


def test_cleaned_mesh_is_usable_by_the_engine(tmp_path):
    """A dropped-faces mesh still answers geometry queries with finite numbers."""
    model = ObjectModel.from_file(WILD["nan_vertices"][1](tmp_path))
    assert np.all(np.isfinite(model.mesh.vertices)) and len(model.notes) == 2
    near = model.geometry("exact").nearest(np.array([[0.0, 0.0, 0.2], [0.3, 0.0, 0.02]]))
    assert np.all(np.isfinite(near.distance))


def test_clean_mesh_refuses_more_than_the_cap():
    import trimesh

    m = trimesh.Trimesh(np.zeros((3, 3)), np.zeros((MAX_FACES + 1, 3), dtype=np.int64), process=False, validate=False)
    with pytest.raises(MeshError, match="faces are refused"):
        clean_mesh(m, "big")


def test_validate_reports_mesh_problems_at_the_mesh_line(tmp_path):
    from pathlib import Path

    (tmp_path / "meshes").mkdir()
    WILD["truncated_stl"][1](tmp_path / "meshes")
    WILD["duplicate_faces"][1](tmp_path / "meshes")
    root = Path(__file__).resolve().parent.parent
    text = (root / "tasks" / "table2" / "v_block.yaml").read_text()
    (tmp_path / "t").mkdir()
    for mesh, severity, words in [
        ("truncated.stl", "error", "truncated binary STL"),
        ("duplicates.stl", "warning", "6 duplicate faces"),
    ]:
        p = tmp_path / "t" / f"{mesh}.yaml"
        p.write_text(text.replace("../meshes/v_block.stl", f"../meshes/{mesh}"))
        _, diags = check_file(p)
        line = next(i for i, t in enumerate(text.splitlines(), 1) if "mesh:" in t)
        hits = [d for d in diags if words in d.message]
        assert hits and hits[0].severity == severity and hits[0].line == line, diags
