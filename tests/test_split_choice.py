"""The exact kernel's split-tree choice is counted, never timed: the same on any machine state."""

from __future__ import annotations

import numpy as np
import trimesh

from actsense.primitives.geometry import exact
from actsense.primitives.geometry.exact import ExactGeometry, bvh_node_boxes, tree_visits

from conftest import MESHES


def test_tree_boxes_nest_and_count():
    m = trimesh.creation.icosphere(2)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    lo, hi = bvh_node_boxes(v, f)
    assert len(lo) == 2 * len(f) - 1  # a binary tree with one leaf per triangle
    assert np.allclose(lo[0], m.bounds[0]) and np.allclose(hi[0], m.bounds[1])
    assert np.all(lo <= hi)
    # a point on the surface at distance 0 visits only the nodes whose boxes touch it; far away
    # with a large radius every node counts
    far = np.array([[10.0, 0.0, 0.0]])
    assert tree_visits(v, f, far, np.array([100.0])) == len(lo)
    assert 1 <= tree_visits(v, f, v[:1], np.array([0.0])) < len(lo)


def test_split_choice_is_deterministic_and_load_free(monkeypatch):
    def no_clock(*a, **k):
        raise AssertionError("the split choice must not read a clock")

    import time

    monkeypatch.setattr(time, "perf_counter", no_clock)
    monkeypatch.setattr(time, "process_time", no_clock)
    part = trimesh.load(MESHES / "feature_part.stl", force="mesh")
    a = ExactGeometry(part, bound_resolution=None)
    b = ExactGeometry(part, bound_resolution=None)
    assert a._tree_face is not None and np.array_equal(a._tree_f, b._tree_f)  # split, both times
    # a many-sided cylinder: splitting its slivers multiplies the faces 40x and slows queries
    cyl = ExactGeometry(trimesh.creation.cylinder(0.05, 0.3, sections=128), bound_resolution=None)
    assert cyl._tree_face is None
    assert not hasattr(exact, "time")
