"""`actsense benchmark meshes`: meshes from the wild, what each gets, its time and peak memory.

Each mesh is generated here (numpy + trimesh, seeded, into a temporary folder: nothing is
downloaded or committed) the way CAD tools and scanners get them wrong, then loaded through
the engine's one loading path (`ObjectModel.from_file`). The table says whether it is refused
(the one-line error) or loaded with warnings (what was dropped or noticed), the load time and
the peak memory traced by `tracemalloc` (numpy buffers included; the interpreter's own
baseline is not). tests/test_wild_meshes.py checks the same meshes' outcomes.
"""

from __future__ import annotations

import argparse
import json
import struct
import tempfile
import time
import tracemalloc
import warnings
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from actsense.primitives.errors import MeshError
from actsense.primitives.object_model import MAX_FACES, ObjectModel

from actsense.engine.tools.benchmarks.base import Benchmark, add_json_arguments, wants_json


def _box(extents=(0.1, 0.08, 0.05), at=(0.0, 0.0, 0.025)) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents)
    b.apply_translation(at)
    return b


def _stl(path: Path, triangles: np.ndarray, declared: int | None = None) -> Path:
    """A binary STL of (F, 3, 3) triangles; `declared` overrides the header's face count."""
    tri = np.asarray(triangles, dtype="<f4").reshape(-1, 3, 3)
    rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tri
    path.write_bytes(b"\0" * 80 + struct.pack("<I", len(tri) if declared is None else declared) + rec.tobytes())
    return path


def _obj(path: Path, vertices, faces_text: list[str]) -> Path:
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, dtype=float).tolist()]
    path.write_text("\n".join(lines + faces_text) + "\n")
    return path


def empty(d: Path) -> Path:
    p = d / "empty.stl"
    p.write_bytes(b"")
    return p


def truncated_stl(d: Path) -> Path:
    return _stl(d / "truncated.stl", _box().triangles, declared=1000)


def header_over_cap(d: Path) -> Path:
    p = d / "header_3M.stl"
    p.write_bytes(b"\0" * 80 + struct.pack("<I", 3_000_000))
    return p


def nan_vertices(d: Path) -> Path:
    tri = _box().triangles.copy()
    tri[0, 0] = [np.nan, 0.0, 0.0]
    tri[5, 1] = [0.0, np.inf, 0.0]
    return _stl(d / "nan_vertices.stl", tri)


def degenerate_faces(d: Path) -> Path:
    b = _box()
    v = np.vstack([b.vertices, [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]]])
    faces = [f"f {a + 1} {b_ + 1} {c + 1}" for a, b_, c in b.faces.tolist()]
    faces += ["f 9 10 11", "f 1 1 2", "f 3 4 3"]  # collinear (zero area), repeated vertices
    return _obj(d / "degenerate.obj", v, faces)


def duplicate_faces(d: Path) -> Path:
    return _stl(d / "duplicates.stl", np.concatenate([_box().triangles, _box().triangles[:6]]))


def non_manifold(d: Path) -> Path:
    b = _box()
    e = b.vertices[b.edges_unique[0]]
    side = np.cross(e[1] - e[0], [1.0, 1.0, 1.0])
    fin = np.array([[e[0], e[1], (e[0] + e[1]) / 2 + 0.05 * side / np.linalg.norm(side)]])  # a 3rd face on an edge
    return _stl(d / "non_manifold.stl", np.concatenate([b.triangles, fin]))


def open_shell(d: Path) -> Path:
    return _stl(d / "open.stl", _box().triangles[2:])


def disjoint_bodies(d: Path) -> Path:
    parts = [_box((0.03, 0.03, 0.03), (x, 0.0, 0.015)).triangles for x in (-0.06, 0.0, 0.06)]
    return _stl(d / "three_bodies.stl", np.concatenate(parts))


def kilometres(d: Path) -> Path:
    return _stl(d / "km_across.stl", _box((2000.0, 1500.0, 500.0), (0.0, 0.0, 250.0)).triangles)


def millimetres(d: Path) -> Path:
    return _stl(d / "mm_units.stl", _box((100.0, 80.0, 50.0), (0.0, 0.0, 25.0)).triangles)


def km_offset(d: Path) -> Path:
    return _stl(d / "km_offset.stl", _box(at=(5000.0, 3000.0, 0.025)).triangles)


def _grid_cube(n: int, half: float = 0.05) -> np.ndarray:
    """(12 n^2, 3, 3) triangles of a closed cube whose sides are n x n grids (outward winding)."""
    t = np.linspace(-half, half, n + 1)
    u, v = np.meshgrid(t, t, indexing="ij")
    quads = np.stack(
        [
            np.stack([u[:-1, :-1], v[:-1, :-1]], -1),
            np.stack([u[1:, :-1], v[1:, :-1]], -1),
            np.stack([u[1:, 1:], v[1:, 1:]], -1),
            np.stack([u[:-1, 1:], v[:-1, 1:]], -1),
        ],
        axis=2,
    )
    quads = quads.reshape(-1, 4, 2)  # (n^2, 4 corners, (u, v))
    sides = []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        for sign in (-1.0, 1.0):
            q = np.zeros((len(quads), 4, 3))
            q[:, :, others[0]], q[:, :, others[1]] = quads[:, :, 0], quads[:, :, 1]
            q[:, :, axis] = sign * half
            tri = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
            normal = np.cross(tri[0, 1] - tri[0, 0], tri[0, 2] - tri[0, 0])
            if normal[axis] * sign < 0:
                tri = tri[:, ::-1]
            sides.append(tri)
    return np.concatenate(sides) + [0.0, 0.0, half]


def million_faces(d: Path) -> Path:
    return _stl(d / "million.stl", _grid_cube(289))  # 1,002,252 faces, closed


def obj_negative(d: Path) -> Path:
    v = [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]]
    return _obj(d / "negative.obj", v, ["f -4 -2 -3", "f -4 -3 -1", "f -4 -1 -2", "f -3 -2 -1"])


def obj_bad_index(d: Path) -> Path:
    v = [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]
    return _obj(d / "bad_index.obj", v, ["f 1 2 3", "f -4 -3 -2"])


def ply_point_cloud(d: Path) -> Path:
    pc = trimesh.PointCloud(np.random.default_rng(0).normal(scale=0.05, size=(5000, 3)))
    p = d / "cloud.ply"
    p.write_bytes(pc.export(file_type="ply"))
    return p


def all_degenerate(d: Path) -> Path:
    tri = np.zeros((4, 3, 3))
    tri[:, 1, 0] = 0.05
    tri[:, 2, 0] = 0.1  # collinear: zero area
    return _stl(d / "flat_line.stl", tri)


def ascii_garbage(d: Path) -> Path:
    p = d / "garbage.stl"
    p.write_text("solid part\n  facet normal 0 0 1\n    outer loop\n      vertex 0 0 zero\n")
    return p


#: name -> (what it is, writer into a folder)
WILD: dict[str, tuple[str, Callable[[Path], Path]]] = {
    "empty": ("a 0-byte .stl", empty),
    "truncated_stl": ("binary STL, header 1000 faces, data for 12", truncated_stl),
    "header_over_cap": (f"binary STL header declaring 3,000,000 faces (cap {MAX_FACES:,})", header_over_cap),
    "nan_vertices": ("box, one NaN and one inf vertex", nan_vertices),
    "degenerate_faces": ("box + a zero-area face + 2 with a repeated vertex (OBJ)", degenerate_faces),
    "duplicate_faces": ("box with 6 faces written twice", duplicate_faces),
    "non_manifold": ("box + a fin on one edge (3 faces share it)", non_manifold),
    "open_shell": ("box missing one side", open_shell),
    "disjoint_bodies": ("three separate cubes", disjoint_bodies),
    "kilometres": ("a box 2 km across", kilometres),
    "millimetres": ("a 100 mm box written in mm (100 units)", millimetres),
    "km_offset": ("a 10 cm box 5.8 km from its origin", km_offset),
    "million_faces": ("closed cube of 289 x 289 grids a side, 1,002,252 faces (binary STL, 48 MB)", million_faces),
    "obj_negative": ("tetrahedron with negative (relative) OBJ indices", obj_negative),
    "obj_bad_index": ("OBJ face index -4 with 3 vertices", obj_bad_index),
    "ply_point_cloud": ("PLY with 5000 points, no faces", ply_point_cloud),
    "all_degenerate": ("every face of zero area", all_degenerate),
    "ascii_garbage": ("ASCII STL with a non-number coordinate", ascii_garbage),
}


def measure(path: Path) -> dict:
    """Load `path` as the engine does -> outcome, message(s), faces, seconds, peak MiB."""
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a library warning escaping the loader is a finding
            model = ObjectModel.from_file(path)
        out = {"outcome": "warnings" if model.notes else "ok", "messages": model.notes, "faces": len(model.mesh.faces)}
    except MeshError as exc:
        out = {"outcome": "error", "messages": [str(exc)], "faces": None}
    finally:
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    out.update(seconds=seconds, cpu_s=cpu, peak_mib=peak / 2**20)
    return out


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--only", nargs="*", choices=list(WILD), help="these meshes only")
    p.add_argument("--markdown", action="store_true", help="a Markdown table (for a report)")
    add_json_arguments(p)


def _run(args) -> int:
    names = args.only or list(WILD)
    rows = []
    with tempfile.TemporaryDirectory(prefix="actsense-wild-") as tmp:
        for name in names:
            what, write = WILD[name]
            path = write(Path(tmp))
            r = measure(path)
            path.unlink()
            r["messages"] = [m.replace(str(path), path.name) for m in r["messages"]]
            sep = "<br>" if args.markdown else " | "
            msg = sep.join(r["messages"]) or "-"
            rows.append((name, what, r, msg))
    if wants_json(args):
        print(json.dumps({"meshes": [{"mesh": name, "what": what, **r} for name, what, r, _ in rows]}, indent=2))
        return 0
    if args.markdown:
        print("| mesh | what it is | gets | wall | CPU | peak memory | message |")
        print("|---|---|---|---|---|---|---|")
        for name, what, r, msg in rows:
            print(
                f"| {name} | {what} | {r['outcome']} | {r['seconds'] * 1000:.0f} ms | {r['cpu_s'] * 1000:.0f} ms | "
                f"{r['peak_mib']:.2f} MiB | {msg} |"
            )
    else:
        print(f"{'mesh':17s} {'gets':8s} {'wall':>8s}    {'CPU':>8s}    {'peak':>8s}")
        for name, what, r, msg in rows:
            print(
                f"{name:17s} {r['outcome']:8s} {r['seconds'] * 1000:8.0f} ms {r['cpu_s'] * 1000:8.0f} ms "
                f"{r['peak_mib']:8.2f} MiB  {msg}"
            )
    return 0


BENCHMARK = Benchmark("meshes", "meshes from the wild: what each gets, load time, peak memory", _add_arguments, _run)
