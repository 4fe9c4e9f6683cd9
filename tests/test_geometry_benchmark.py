"""The geometry benchmark runs end to end on a tiny budget and renders its table."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from actsense.engine.tools.benchmarks.kernel import (
    format_geometry_table,
    pf_segments,
    run_geometry_benchmark,
)

MESHES = Path(__file__).resolve().parents[1] / "tasks" / "meshes"


def test_benchmark_small_run(tmp_path):
    result = run_geometry_benchmark(
        [MESHES / "notched_cube.stl", tmp_path / "missing.stl"],
        sizes=(300,),
        rng=np.random.default_rng(0),
        resolution=32,
        baseline_cap=100,
        repeats=1,
        fill_s=0.0,
        ensure_large=False,
    )
    assert [m["name"] for m in result["meshes"]] == ["notched_cube"]
    assert result["skipped"][0]["reason"] == "not found"
    q = result["meshes"][0]["queries"][0]
    assert q["n"] == 300
    for key in ("nearest", "sweep", "sweep_pf"):
        assert q[key]["exact_per_s"] > 0 and q[key]["grid_per_s"] > 0
    assert q["sweep"]["baseline_sampled"] == 100
    assert q["sweep"]["exact_vs_fcl_hit_agree"] > 0.95  # exact sweep agrees with fcl's capsule test
    b = result["meshes"][0]["build"]
    assert b["grid_load_source"] == "disk" and b["exact_load_source"] == "disk"
    table = format_geometry_table(result)
    assert "notched_cube" in table and "missing.stl: not found" in table


def test_pf_segments_are_seeded_and_mostly_beside_the_object():
    bounds = np.array([[-0.1, -0.1, 0.0], [0.1, 0.1, 0.1]])
    a = pf_segments(bounds, 1000, np.random.default_rng(1))
    b = pf_segments(bounds, 1000, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (1000, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(a[:, 1] - a[:, 0], axis=1)[:500], 0.15)
