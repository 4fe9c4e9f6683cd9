"""The grid kernel's compiled (numba) loops against its numpy implementation, and the fallback.

Stated tolerances (see ``primitives/geometry/compiled.py``):
- signed distance, nearest point: |compiled - numpy| <= 1e-12 m; the same faces and normals.
- sweeps, against the numpy tracer run to every segment's end (``dense_tail = 0``): the same
  hit/miss on >= 99.9 % of segments, first contact and penetration within 1e-8 m on >= 99.9 %
  of the segments both hit; against the default numpy tracer (whose last 64 segments are
  finished by dense sampling): hit/miss on >= 99.5 %, distance p99 within 1e-6 m.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from actsense.primitives.geometry import GridGeometry, compiled
from actsense.engine.tools.benchmarks.kernel import _box_points, _segments, pf_segments

MESHES = Path(__file__).resolve().parents[1] / "tasks" / "meshes"

pytestmark = pytest.mark.skipif(
    not compiled.enabled(), reason="compiled loops disabled (ACTSENSE_NUMBA=0) or numba not importable"
)


@pytest.fixture(scope="module", params=["v_block", "feature_part"])
def grid(request):
    mesh = trimesh.load(MESHES / f"{request.param}.stl")
    return GridGeometry(mesh, resolution=64)


def both_paths(monkeypatch, fn):
    """fn() with the compiled loops, then with the numpy path."""
    a = fn()
    monkeypatch.setattr(compiled, "ENABLED", False)
    assert not compiled.enabled()
    b = fn()
    monkeypatch.setattr(compiled, "ENABLED", True)
    return a, b


def test_signed_and_nearest_equal_numpy(grid, monkeypatch):
    mesh = grid.mesh
    rng = np.random.default_rng(0)
    far = mesh.bounds.mean(axis=0) + rng.normal(size=(500, 3)) * 2 * mesh.scale  # many outside the box
    for pts in (_box_points(mesh.bounds, 5000, rng), far, _box_points(mesh.bounds, 7, rng)):
        (sa, na), (sb, nb) = both_paths(monkeypatch, lambda pts=pts: (grid.signed_distance(pts), grid.nearest(pts)))
        np.testing.assert_allclose(sa, sb, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(na.face, nb.face)
        assert na.face.dtype == np.int64
        np.testing.assert_array_equal(na.normal, nb.normal)
        for x, y in ((na.distance, nb.distance), (na.point, nb.point), (na.signed, nb.signed)):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)


@pytest.mark.parametrize("radius", [0.005, 0.06])  # 0.06: beyond the grid's margin (extrapolated)
@pytest.mark.parametrize("scenario", ["box", "pf"])
def test_sweep_equals_numpy(grid, monkeypatch, radius, scenario):
    rng = np.random.default_rng(1)
    make = _segments if scenario == "box" else pf_segments
    seg = make(grid.mesh.bounds, 3000, rng)
    a = grid.sweep(seg, radius)
    monkeypatch.setattr(compiled, "ENABLED", False)
    monkeypatch.setattr(grid, "dense_tail", 0)
    b = grid.sweep(seg, radius)
    monkeypatch.setattr(grid, "dense_tail", 64)
    c = grid.sweep(seg, radius)
    assert a.hit.dtype == np.bool_ and a.t_first.shape == (3000,)
    assert (a.hit == b.hit).mean() >= 0.999
    both = a.hit & b.hit
    for x, y in ((a.distance, b.distance), (a.penetration, b.penetration), (a.t_first, b.t_first)):
        assert (np.abs(x - y)[both] < 1e-8).mean() >= 0.999
    np.testing.assert_array_equal(a.t_first[~a.hit], 1.0)
    np.testing.assert_array_equal(a.penetration[~a.hit], 0.0)
    # against the default numpy tracer
    assert (a.hit == c.hit).mean() >= 0.995
    both = a.hit & c.hit
    assert np.percentile(np.abs(a.distance - c.distance)[both], 99) < 1e-6


def test_parallel_equals_serial(grid, monkeypatch):
    """A batch split between 2, 3 or 7 threads (uneven parts) gives the one thread's bits."""
    rng = np.random.default_rng(2)
    seg = _segments(grid.mesh.bounds, 3001, rng)
    t, yaw = rng.normal(size=(101, 3)), rng.uniform(-np.pi, np.pi, 101)

    def calls():
        frames = compiled.yaw_object_frame(seg[:40, 0], t, np.cos(yaw), np.sin(yaw))
        return grid.sweep(seg, 0.005), grid.nearest(seg[:, 0]), (grid.signed_distance(seg[:, 1]), frames)

    monkeypatch.setattr(compiled, "PARALLEL_ROWS", dict.fromkeys(compiled.PARALLEL_ROWS, 10**9))
    monkeypatch.setattr(compiled, "SPLIT_FROM_S", float("inf"))  # nor split where it would pay
    want = calls()
    monkeypatch.setattr(compiled, "PARALLEL_ROWS", dict.fromkeys(compiled.PARALLEL_ROWS, 1))
    for k in (2, 3, 7):
        monkeypatch.setattr(compiled, "max_threads", lambda k=k: k)
        with compiled.threads(k):
            got = calls()
        for x, y in zip(got, want):
            for u, v in zip(x, y):
                if u is not None:
                    np.testing.assert_array_equal(u, v)
    with compiled.threads(1):  # one thread allowed: no split whatever the rows
        for x, y in zip(calls(), want):
            for u, v in zip(x, y):
                if u is not None:
                    np.testing.assert_array_equal(u, v)


def test_batched_nearest_rows_equal_the_row_kernel(grid):
    """``_nearest_rows`` (batches of ``_BATCH`` rows, vector passes) gives, bit for bit, what
    ``_nearest_one`` gives row by row, for ranges that start inside a batch, end inside one or
    hold less than one, points outside the grid box and on its faces and corners included."""
    from numba import njit

    loops = compiled._loops()
    one = loops._nearest_one

    @njit
    def by_row(lo, hi, p, flat, nx, ny, nz, origin, cell, box, bmin, face_flat, face_normals, s, f, pt, nr):
        for n in range(lo, hi):
            one(p, n, flat, nx, ny, nz, origin, cell, box, bmin, face_flat, face_normals, s, f, pt, nr)

    rng = np.random.default_rng(5)
    box = grid.grid.box
    corners = box[np.array(np.meshgrid([0, 1], [0, 1], [0, 1])).reshape(3, -1).T, [0, 1, 2]]
    p = np.concatenate(
        [
            _box_points(grid.mesh.bounds, 700, rng),
            grid.mesh.bounds.mean(axis=0) + rng.normal(size=(90, 3)) * 2 * grid.mesh.scale,
            corners,
            grid.mesh.vertices[:20],
        ]
    )
    args = (*compiled._grid_args(grid.grid), grid._flat_face, grid.face_normals)
    b = loops._BATCH
    for lo, hi in ((0, len(p)), (0, 5), (3, 3 + b), (b - 1, 3 * b + 2), (len(p) - 7, len(p))):
        outs = []
        for fn in (loops._nearest_rows, by_row):
            n = len(p)
            out = (np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros((n, 3)), np.zeros((n, 3)))
            fn(lo, hi, p, *args, *out)
            outs.append(out)
        for u, v in zip(*outs):
            np.testing.assert_array_equal(u, v)


def _pace_choices(pace, serial_s, split_s, batches, rows=10_000):
    """The ways a _Pace takes over ``batches`` zone batches that take serial_s(i) / split_s(i)."""
    ways = []
    for i in range(batches):
        way = pace.choose()
        pace.record(way, (split_s if way else serial_s)(i), rows, True)
        ways.append(way)
    return ways


def test_pace_takes_the_faster_way_and_tries_the_other_ever_more_rarely():
    pace = compiled._Pace()
    assert not pace.in_zone(10_000)  # nothing measured yet: one thread
    pace.record(False, 1e-3, 10_000, zone=False)
    assert pace.in_zone(10_000) and not pace.in_zone(int(compiled.SPLIT_FROM_S / 1e-7) - 1)
    ways = _pace_choices(pace, lambda i: 1e-3, lambda i: 6e-4, 200)
    serial = [i for i, w in enumerate(ways) if not w]
    # the first split, then one-thread trials after 1, 2, 4, ... splits, each losing
    assert ways[0] and np.diff(serial).tolist() == [2**k + 1 for k in range(1, len(serial))]
    assert serial[0] == 2


def test_pace_follows_a_machine_that_becomes_busy_then_idle():
    pace = compiled._Pace()
    pace.record(False, 1e-3, 10_000, zone=False)
    _pace_choices(pace, lambda i: 1e-3, lambda i: 6e-4, 50)
    # the other core busy: a split waits for a time slice
    busy = _pace_choices(pace, lambda i: 1e-3, lambda i: 2e-2, 2000)
    assert sum(busy[:3]) <= 2 and sum(busy[3:]) <= 12  # back on one thread at once, trials rarer
    gaps = np.diff([i for i, w in enumerate(busy) if w])
    assert (np.diff(gaps) > 0).all() and gaps[-1] > 500
    # idle again: the split comes back at the next trial
    pace._wait = 0
    idle = _pace_choices(pace, lambda i: 1e-3, lambda i: 6e-4, 10)
    assert idle[0] and sum(idle) >= 8


def test_pace_never_splits_a_small_batch():
    pace = compiled._Pace()
    pace.record(False, 3e-6, 512, zone=False)  # 6 ns a row: 10,000 rows are 60 us
    assert not pace.in_zone(10_000) and pace.in_zone(20_000)
    pace.record(False, 2e-6, 512, zone=False)  # followed while one thread is the way
    assert pace.serial == pytest.approx(3e-6 / 512 + 0.25 * (2e-6 - 3e-6) / 512)


def test_run_splits_a_batch_below_parallel_rows_where_splitting_was_faster(grid, monkeypatch):
    """``_run`` with a clock on which a split batch takes a tenth: the zone's batches are split,
    the bits are one thread's, and one thread allowed never splits."""
    p = _box_points(grid.mesh.bounds, 4000, np.random.default_rng(5))
    want = grid.nearest(p)
    split = compiled._split
    state = {"t": 0.0, "split": False, "splits": 0}

    def fake_split(*a):
        state["split"] = True
        state["splits"] += 1
        return split(*a)

    def clock():
        state["t"] += 1e-4 if state.pop("split", False) else 1e-3
        state["split"] = False
        return state["t"]

    monkeypatch.setattr(compiled, "_split", fake_split)
    monkeypatch.setattr(compiled, "_clock", clock)
    monkeypatch.setattr(compiled, "_PACE", {})
    monkeypatch.setattr(compiled, "max_threads", lambda: 2)
    for _ in range(20):
        got = grid.nearest(p)
        for u, v in zip(got, want):
            if u is not None:
                np.testing.assert_array_equal(u, v)
    assert 15 <= state["splits"] <= 19  # the first batch measures one thread, then trials of it
    pace = compiled._PACE["nearest", len(p).bit_length()]
    assert pace.split < pace.serial
    state["splits"] = 0
    with compiled.threads(1):
        for _ in range(5):
            grid.nearest(p)
    assert state["splits"] == 0


def test_edge_cases(monkeypatch):
    mesh = trimesh.load(MESHES / "solid_rectangle.stl")
    grid = GridGeometry(mesh, resolution=64)
    seg = np.array(
        [
            [[0, 0, 0.05], [0, 0, 0.3]],  # starts inside: hit at t = 0
            [[5, 5, 5], [5.1, 5, 5]],  # culled
            [[0, 0, 0.3], [0, 0, 0]],  # from above
            [[0, 0, 0.3], [0, 0, 0.3]],  # zero length, outside
            [[0, 0, 0.05], [0, 0, 0.05]],  # zero length, inside
        ],
        dtype=float,
    )
    a, b = both_paths(monkeypatch, lambda: grid.sweep(seg, 0.005))
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.hit, [True, False, True, False, True])
    empty = grid.sweep(np.zeros((0, 2, 3)), 0.005)
    assert empty.hit.shape == (0,) and grid.nearest(np.zeros((0, 3))).face.shape == (0,)
    with pytest.raises(ValueError):
        grid.sweep(np.zeros((3, 3)), 0.005)


def test_warm_up_is_cached():
    compiled.warm_up()  # compiles (first run on a machine, ~6 s) or loads the cached kernels
    assert compiled.warm_up() < 0.5  # then free


def test_numpy_fallback_without_numba():
    """With numba unimportable, the grid kernel runs on its numpy path."""
    code = (
        "import sys; sys.modules['numba'] = None\n"
        "import numpy as np, trimesh\n"
        "from actsense.primitives.geometry import GridGeometry, compiled\n"
        "assert not compiled.enabled()\n"
        f"g = GridGeometry(trimesh.load({str(MESHES / 'v_block.stl')!r}), resolution=32)\n"
        "seg = np.array([[[0.0, 0.0, 0.5], [0.0, 0.0, -0.5]]])\n"
        "r = g.sweep(seg, 0.005); n = g.nearest(seg[:, 0])\n"
        "assert r.hit[0] and n.face.dtype == np.int64\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_yaw_object_frame_equals_numpy(monkeypatch):
    """transforms' yaw-only path runs compiled; bit for bit the numpy path."""
    from actsense.primitives.transforms import to_object_frame, vectors_to_object_frame

    rng = np.random.default_rng(3)
    for n, m in ((5000, 1), (300, 40), (2, 3)):
        poses = rng.normal(size=(n, 6))
        poses[:, 3:5] = 0.0
        pts = rng.normal(size=(m, 3))
        a, b = both_paths(
            monkeypatch, lambda pts=pts, poses=poses: (to_object_frame(pts, poses), vectors_to_object_frame(pts, poses))
        )
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
        R = np.stack([[np.cos(poses[:, 5]), -np.sin(poses[:, 5])], [np.sin(poses[:, 5]), np.cos(poses[:, 5])]])
        ref_x = (pts[None, :, 0] - poses[:, None, 0]) * R[0, 0][:, None] + (pts[None, :, 1] - poses[:, None, 1]) * R[
            1, 0
        ][:, None]
        np.testing.assert_allclose(a[0][..., 0], ref_x, atol=1e-12)


def test_warm_up_compiles_the_types_real_calls_use(grid):
    """After warm_up, the filter's calls (read-only inputs included) add no machine-code version:
    a run compiles nothing beyond what warm_up (inside the "compiling ..." notice) did."""
    from actsense.primitives.transforms import to_object_frame, vectors_to_object_frame

    compiled.warm_up()
    loops = compiled._loops()
    names = ("_signed_rows", "_nearest_rows", "_sweep_path_rows", "_yaw_frame_rows")
    before = {k: len(getattr(loops, k).signatures) for k in names}
    assert all(v == 1 for v in before.values()), before
    rng = np.random.default_rng(3)
    pts = _box_points(grid.mesh.bounds, 50, rng)
    seg = _segments(grid.mesh.bounds, 50, rng)
    pts.setflags(write=False)
    seg.setflags(write=False)
    poses = np.zeros((40, 6))
    poses[:, 5] = rng.uniform(-1, 1, 40)
    poses.setflags(write=False)
    grid.nearest(pts), grid.signed_distance(pts), grid.sweep(seg, 0.005), grid.sweep(seg[:, ::-1], 0.005, False)
    to_object_frame(pts[:3], poses), vectors_to_object_frame(pts[:1], poses)
    assert {k: len(getattr(loops, k).signatures) for k in names} == before


def test_sweep_path_equals_the_stacked_segments(grid):
    """GridGeometry.sweep_path reads (N, K+1, 3) paths in place: bit for bit ``sweep`` of the
    stacked segments, rows in the same order; no version compiled after warm_up."""
    compiled.warm_up()
    loops = compiled._loops()
    before = len(loops._sweep_path_rows.signatures)
    rng = np.random.default_rng(4)
    lo, hi = grid.mesh.bounds
    span = hi - lo
    for n, k in ((3000, 2), (700, 5), (1, 1)):
        pts = lo - 0.2 * span + rng.random((n, k + 1, 3)) * 1.4 * span
        segs = np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 3)
        for pen in (True, False):
            a, b = grid.sweep_path(pts, 0.004, pen), grid.sweep(segs, 0.004, pen)
            for x, y in zip(a, b):
                np.testing.assert_array_equal(x, y)
        assert n == 1 or (a.hit.any() and not a.hit.all())  # hits and misses compared
    assert len(loops._sweep_path_rows.signatures) == before == 1
