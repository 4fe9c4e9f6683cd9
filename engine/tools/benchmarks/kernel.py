"""Geometry kernel benchmark: throughput, error, build/load time and memory, in one run.

``run_geometry_benchmark`` is a pure function of its arguments (paths, sizes, rng) returning a
plain dict; ``format_geometry_table`` renders it. The CLI (``actsense benchmark geometry``) only
wires them up.

Per mesh and query count N:
- nearest: N points uniform in the bounding box dilated by 20 %; baseline
  ``trimesh.proximity.closest_point`` (needs rtree), vs ``ExactGeometry.nearest`` and
  ``GridGeometry.nearest``; the grid's |signed distance error| vs exact (median, p99).
- sweep: N segments, start uniform in the same box, uniform direction, length 0.1-0.3 m, probe
  radius 5 mm; baseline python-fcl capsule-vs-mesh collision in a Python loop (hit/miss only),
  vs ``ExactGeometry.sweep`` and ``GridGeometry.sweep`` (first hit and penetration), and the exact
  kernel's first hit alone (``penetration=False``, "ex 1st": what the simulator asks).
  Baselines are capped to ``baseline_cap`` queries and extrapolated linearly (said in the notes).
- throughput: a kernel of ours, its best call after one untimed call (its compiled code loaded),
  of at least ``repeats`` calls filling ``fill_s`` seconds; a baseline, its one call after its
  tree is built.
- sweep (pf): the same, on ``pf_segments``: one touch or table sweep seen from N random object
  poses, as the particle filter calls it (most rows pass beside the object and are culled).
- build: first-time build of each structure (no cache), then the load from the disk cache
  (grid) / rebuild (exact, the AABB cannot be stored) as a second process would see it, peak
  traced memory (tracemalloc: numpy arrays; libigl's C++ tree is not traced) and the process's
  peak RSS.
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import trimesh

from actsense.primitives.geometry import cache
from actsense.primitives.geometry.exact import ExactGeometry
from actsense.primitives.geometry.grid import GridGeometry

LARGE_FACES = 80_000


def _box_points(bounds: np.ndarray, n: int, rng: np.random.Generator, dilate: float = 0.2):
    lo, hi = bounds
    centre, ext = (lo + hi) / 2, (hi - lo) * (1 + dilate)
    return centre + (rng.random((n, 3)) - 0.5) * ext


def _segments(bounds: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    a = _box_points(bounds, n, rng)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    length = rng.uniform(0.1, 0.3, n)
    return np.stack([a, a + u * length[:, None]], axis=1)


def pf_segments(bounds: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Particle-filter-like sweeps: one world motion seen from n random object poses.

    Half the rows: a vertical touch from 0.1 m above the top down to 0.05 m below it, over the
    box centre; half: a 0.3 m horizontal sweep 2 cm above the bottom (a table sweep). Each row is
    mapped into the object frame of a pose with x, y uniform within +-1 box extent and yaw
    uniform, as the filter does for each particle. Most rows pass beside the object.
    """
    lo, hi = bounds
    c, ext = (lo + hi) / 2, hi - lo
    half = n // 2
    vert = np.array([[c[0], c[1], hi[2] + 0.1], [c[0], c[1], hi[2] - 0.05]])
    horiz = np.array([[c[0] - 0.15, c[1], lo[2] + 0.02], [c[0] + 0.15, c[1], lo[2] + 0.02]])
    seg = np.concatenate([np.repeat(vert[None], half, 0), np.repeat(horiz[None], n - half, 0)])
    shift = np.zeros((n, 3))
    shift[:, :2] = (rng.random((n, 2)) - 0.5) * 2 * ext[:2]
    yaw = rng.uniform(-np.pi, np.pi, n)
    cs, sn = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    q = seg - c - shift[:, None, :]
    x = cs * q[..., 0] + sn * q[..., 1]
    y = -sn * q[..., 0] + cs * q[..., 1]
    return np.stack([x, y, q[..., 2]], axis=-1) + c


def _rate(fn, n: int, repeats: int, fill_s: float = 0.0) -> float:
    """Best per-call throughput of fn() processing n queries, per second, over at least
    ``repeats`` calls and as many more as fill ``fill_s`` seconds."""
    best, spent, calls = np.inf, 0.0, 0
    while calls < repeats or spent < fill_s:
        t = time.perf_counter()
        fn()
        dt = time.perf_counter() - t
        best, spent, calls = min(best, dt), spent + dt, calls + 1
    return n / max(best, 1e-12)


def _kernel_rate(fn, n: int, repeats: int, fill_s: float) -> float:
    """``_rate`` of one of our kernels, steady: one call first outside the timing (its compiled
    code loaded from numba's cache, as the baselines' trees are built outside theirs), then
    calls that fill ``fill_s`` seconds (a batch of a tenth of a millisecond is otherwise timed
    while the thread pool and the split between threads are still settling)."""
    fn()
    return _rate(fn, n, repeats, fill_s)


def _large_mesh(meshes: list[trimesh.Trimesh]) -> tuple[str, trimesh.Trimesh]:
    """A generated stand-in for the large mesh: the largest given mesh with its triangles split
    (same surface) until it has >= 80k faces; with no mesh, a 0.3 m icosphere (81,920 faces)."""
    if meshes:
        base = max(meshes, key=lambda k: len(k.faces))
        edge = float(base.edges_unique_length.mean())
        while True:
            v, f = trimesh.remesh.subdivide_to_size(base.vertices, base.faces, max_edge=edge, max_iter=30)
            if len(f) >= LARGE_FACES:
                m = trimesh.Trimesh(v, f, process=False)
                return f"subdivided_{len(f)} (generated)", m
            edge *= 0.8
    m = trimesh.creation.icosphere(subdivisions=6, radius=0.15)
    m.apply_translation([0, 0, 0.15])
    return "icosphere_81920 (generated)", m


def _rss_mb() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return ru / (1024 * 1024) if sys.platform == "darwin" else ru / 1024


def _build_stats(mesh: trimesh.Trimesh, cache_dir: Path, resolution) -> tuple[dict, ExactGeometry, GridGeometry]:
    tracemalloc.start()
    t = time.perf_counter()
    exact = ExactGeometry(mesh)
    t_exact = time.perf_counter() - t
    t = time.perf_counter()
    grid = GridGeometry(mesh, resolution=resolution, exact=exact)
    t_grid = time.perf_counter() - t
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_build = _rss_mb()
    # what a second process sees: the grid and the exact kernel's bound grid from the disk
    # cache, the AABB rebuilt
    digest = cache.mesh_hash(mesh)
    cache._write_npz(cache.grid_cache_path(cache_dir, digest, resolution), grid.to_arrays())
    cache._write_npz(cache.exact_cache_path(cache_dir, digest), exact.to_arrays())
    cache.clear_memory_cache()
    t = time.perf_counter()
    _, src_e, _ = cache.load_or_build(mesh, "exact", None, cache_dir)
    t_load_exact = time.perf_counter() - t
    t = time.perf_counter()
    _, src_g, _ = cache.load_or_build(mesh, "grid", resolution, cache_dir)
    t_load_grid = time.perf_counter() - t
    cache.clear_memory_cache()
    stats = {
        "exact_build_s": t_exact,
        "grid_build_s": t_grid,
        "total_build_s": t_exact + t_grid,
        "grid_shape": [int(v) for v in grid.shape],
        "grid_cell_m": grid.cell,
        "grid_mb": grid.nbytes / 2**20,
        "build_peak_traced_mb": peak / 2**20,
        "rss_after_build_mb": rss_build,
        "exact_load_s": t_load_exact,
        "grid_load_s": t_load_grid,
        "total_load_s": t_load_exact + t_load_grid,
        "grid_load_source": src_g,
        "exact_load_source": src_e,
    }
    return stats, exact, grid


def _nearest_stats(mesh, exact, grid, n, rng, cap, repeats, baseline_ok, fill_s=0.0) -> dict:
    pts = _box_points(mesh.bounds, n, rng)
    out = {"n": n}
    if baseline_ok:
        m = min(n, cap)
        sub = pts[:m]
        trimesh.proximity.closest_point(mesh, sub[:10])  # build trimesh's rtree outside the timing
        out["baseline_per_s"] = _rate(lambda: trimesh.proximity.closest_point(mesh, sub), m, 1)
        out["baseline_sampled"] = m
    else:
        out["baseline_per_s"] = None
        out["baseline_sampled"] = 0
    out["exact_per_s"] = _kernel_rate(lambda: exact.nearest(pts), n, repeats, fill_s)
    out["grid_per_s"] = _kernel_rate(lambda: grid.nearest(pts), n, repeats, fill_s)
    a, b = exact.nearest(pts), grid.nearest(pts)
    sa = a.signed if a.signed is not None else a.distance
    sb = b.signed if b.signed is not None else b.distance
    err = np.abs(sa - sb)
    out["grid_err_median_m"] = float(np.median(err))
    out["grid_err_p99_m"] = float(np.percentile(err, 99))
    out["grid_err_max_m"] = float(err.max())
    out["grid_normal_agree"] = float(np.mean(np.einsum("ij,ij->i", a.normal, b.normal) > 0.999))
    if out["baseline_per_s"]:
        out["exact_x"] = out["exact_per_s"] / out["baseline_per_s"]
        out["grid_x"] = out["grid_per_s"] / out["baseline_per_s"]
    return out


def _sweep_stats(mesh, exact, grid, n, rng, cap, repeats, radius, scenario="box", fill_s=0.0) -> dict:
    seg = _segments(mesh.bounds, n, rng) if scenario == "box" else pf_segments(mesh.bounds, n, rng)
    m = min(n, cap)
    out = {"n": n, "radius_m": radius, "scenario": scenario}
    exact._fcl_object()  # build fcl's BVH outside the timing
    base = {}

    def baseline():
        base["hit"] = exact.capsule_hits(seg[:m, 0], seg[:m, 1], radius)

    out["baseline_per_s"] = _rate(baseline, m, 1)
    out["baseline_sampled"] = m
    out["exact_per_s"] = _kernel_rate(lambda: exact.sweep(seg, radius), n, repeats, fill_s)
    out["exact_first_hit_per_s"] = _kernel_rate(lambda: exact.sweep(seg, radius, penetration=False), n, repeats, fill_s)
    out["grid_per_s"] = _kernel_rate(lambda: grid.sweep(seg, radius), n, repeats, fill_s)
    se, sg = exact.sweep(seg, radius), grid.sweep(seg, radius)
    # fcl sees the surface only: a capsule wholly inside the solid is a "miss" for it
    inside = exact.signed_distance(seg[:m, 0]) < -radius
    comparable = ~inside
    out["hit_rate"] = float(se.hit.mean())
    out["exact_vs_fcl_hit_agree"] = float(np.mean(se.hit[:m][comparable] == base["hit"][comparable]))
    out["grid_hit_agree"] = float(np.mean(se.hit == sg.hit))
    both = se.hit & sg.hit
    derr = np.abs(se.distance - sg.distance)[both]
    out["grid_first_err_median_m"] = float(np.median(derr)) if derr.size else 0.0
    out["grid_first_err_p99_m"] = float(np.percentile(derr, 99)) if derr.size else 0.0
    out["exact_x"] = out["exact_per_s"] / out["baseline_per_s"]
    out["grid_x"] = out["grid_per_s"] / out["baseline_per_s"]
    return out


def run_geometry_benchmark(
    meshes: list,
    sizes=(1000, 10000, 100000),
    rng: np.random.Generator | None = None,
    *,
    radius: float = 0.005,
    resolution: int | None = None,
    baseline_cap: int = 10000,
    repeats: int = 3,
    fill_s: float = 0.1,
    ensure_large: bool = True,
) -> dict:
    """Measure the geometry kernel on each mesh file; returns a plain dict (see module doc).

    meshes       : mesh file paths; a missing or unreadable one is skipped with a note
    sizes        : query counts N
    rng          : np.random.Generator (default: seeded 0)
    radius       : probe radius for sweeps, metres
    resolution   : grid cells along the longest side (None: GridGeometry's default)
    baseline_cap : at most this many queries are timed for the baselines, then extrapolated
    repeats      : best-of repeats for exact/grid timings (1 for N >= 100k), after one untimed call
    fill_s       : and as many more calls as fill this many seconds
    ensure_large : when no mesh has >= 80k faces, add a generated icosphere of 81,920 faces
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    notes: list[str] = []
    skipped: list[dict] = []
    loaded: list[tuple[str, str, trimesh.Trimesh]] = []
    for p in meshes:
        path = Path(p)
        if not path.is_file():
            skipped.append({"path": str(path), "reason": "not found"})
            continue
        try:
            mesh = trimesh.load(path, force="mesh")
        except Exception as exc:  # noqa: BLE001 - any loader failure is a skip with a note
            skipped.append({"path": str(path), "reason": f"unreadable: {exc}"})
            continue
        loaded.append((path.stem, str(path), mesh))
    if ensure_large and not any(len(m.faces) >= LARGE_FACES for _, _, m in loaded):
        name, big = _large_mesh([m for _, _, m in loaded])
        loaded.append((name, "", big))
        notes.append(f"no mesh with >= 80k faces given: {name} stands in")
    try:
        import rtree  # noqa: F401  (trimesh.proximity needs it)

        baseline_ok = True
    except ImportError:
        baseline_ok = False
        notes.append("rtree is not installed: the trimesh nearest baseline is skipped")
    notes.append(
        f"baselines time at most {baseline_cap} queries and are extrapolated linearly to N; "
        "the fcl baseline answers hit/miss only (no first-hit time, no penetration)"
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    notes.append(
        f"throughput is the wall clock's best call, after one untimed call, of at least {repeats} "
        f"(1 at N >= 100k) filling {fill_s:g} s; the baselines' one call after their set-up; load average at start "
        f"{load:.1f} on {os.cpu_count()} cores: figures are noisy when other work shares them"
    )

    results = []
    with tempfile.TemporaryDirectory(prefix="actsense-bench-") as tmp:
        for name, path, mesh in loaded:
            build, exact, grid = _build_stats(mesh, Path(tmp), resolution)
            queries = []
            for n in sizes:
                rep = 1 if n >= 100_000 else repeats
                queries.append(
                    {
                        "n": int(n),
                        "nearest": _nearest_stats(
                            mesh, exact, grid, int(n), rng, baseline_cap, rep, baseline_ok, fill_s
                        ),
                        "sweep": _sweep_stats(mesh, exact, grid, int(n), rng, baseline_cap, rep, radius, "box", fill_s),
                        "sweep_pf": _sweep_stats(
                            mesh, exact, grid, int(n), rng, baseline_cap, rep, radius, "pf", fill_s
                        ),
                    }
                )
            results.append(
                {
                    "name": name,
                    "path": path,
                    "faces": int(len(mesh.faces)),
                    "scale_m": float(mesh.scale),
                    "build": build,
                    "queries": queries,
                }
            )
    return {
        "meshes": results,
        "skipped": skipped,
        "notes": notes,
        "radius_m": radius,
        "peak_rss_mb": _rss_mb(),
    }


def _si(x: float | None) -> str:
    if x is None:
        return "n/a"
    for div, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(x) >= div:
            return f"{x / div:.3g}{suffix}"
    return f"{x:.3g}"


def _x(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.0f}x" if x >= 10 else f"{x:.1f}x"


def format_geometry_table(result: dict) -> str:
    """A plain-text report of ``run_geometry_benchmark``'s result."""
    lines: list[str] = []
    head = (
        f"{'mesh':<28} {'faces':>7} {'N':>7} | {'nearest/s base':>14} {'exact':>8} {'grid':>8} "
        f"{'ex/b':>6} {'gr/b':>6} {'grid err med/p99 (mm)':>22} | {'sweep/s fcl':>11} "
        f"{'exact':>8} {'ex 1st':>8} {'grid':>8} {'ex/b':>6} {'gr/b':>6} {'hit agree':>9} | "
        f"{'pf sweep/s fcl':>14} {'exact':>8} {'grid':>8}"
    )
    lines.append(head)
    lines.append("-" * len(head))
    for m in result["meshes"]:
        for q in m["queries"]:
            nq, sq, pq = q["nearest"], q["sweep"], q["sweep_pf"]
            err = f"{nq['grid_err_median_m'] * 1e3:.4f} / {nq['grid_err_p99_m'] * 1e3:.3f}"
            lines.append(
                f"{m['name'][:28]:<28} {m['faces']:>7} {q['n']:>7} | {_si(nq['baseline_per_s']):>14} "
                f"{_si(nq['exact_per_s']):>8} {_si(nq['grid_per_s']):>8} {_x(nq.get('exact_x')):>6} "
                f"{_x(nq.get('grid_x')):>6} {err:>22} | {_si(sq['baseline_per_s']):>11} "
                f"{_si(sq['exact_per_s']):>8} {_si(sq.get('exact_first_hit_per_s')):>8} {_si(sq['grid_per_s']):>8} {_x(sq['exact_x']):>6} "
                f"{_x(sq['grid_x']):>6} {sq['grid_hit_agree']:>9.4f} | "
                f"{_si(pq['baseline_per_s']):>14} {_si(pq['exact_per_s']):>8} {_si(pq['grid_per_s']):>8}"
            )
    lines.append("")
    head2 = (
        f"{'mesh':<28} {'build exact':>11} {'grid':>7} {'total':>7} {'grid shape':>15} {'MB':>6} "
        f"{'peak traced MB':>14} {'RSS MB':>7} | {'load exact':>10} {'grid':>7} {'total':>7}"
    )
    lines.append(head2)
    lines.append("-" * len(head2))
    for m in result["meshes"]:
        b = m["build"]
        shape = "x".join(str(v) for v in b["grid_shape"])
        lines.append(
            f"{m['name'][:28]:<28} {b['exact_build_s']:>10.3f}s {b['grid_build_s']:>6.2f}s "
            f"{b['total_build_s']:>6.2f}s {shape:>15} {b['grid_mb']:>6.1f} {b['build_peak_traced_mb']:>14.1f} {b['rss_after_build_mb']:>7.0f} | "
            f"{b['exact_load_s']:>9.3f}s {b['grid_load_s']:>6.3f}s {b['total_load_s']:>6.3f}s"
        )
    lines.append("")
    lines.append(
        f"probe radius {result['radius_m'] * 1e3:g} mm; process peak RSS {result['peak_rss_mb']:.0f} MB "
        "(includes the trimesh baseline, ~1.5 GB at N = 10^4 on 84k faces; 'RSS MB' above is the "
        "process high-water mark right after each mesh's build)"
    )
    for s in result["skipped"]:
        lines.append(f"skipped {s['path']}: {s['reason']}")
    for n in result["notes"]:
        lines.append(f"note: {n}")
    return "\n".join(lines)
