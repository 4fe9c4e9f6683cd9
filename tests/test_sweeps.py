"""Zig-zag sweeps that cannot pass a part by: heights from the part's cross-sections, offset
passes, the validate warning, and the fig8 graph on parts unlike the bundled ones."""

from __future__ import annotations

import numpy as np
import pytest

from actsense.engine.build.loader import check_file, load_task
from actsense.engine.run.clock import FakeClock
from actsense.engine.run.compose import make_run
from actsense.primitives.actions import Probe, Workspace, ZigzagSweeps, sweep_heights
from actsense.primitives.geometry import ExactGeometry
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.transforms import to_object_frame
from procedural_parts import PARTS, TARGETS, write_parts

from conftest import TASKS

DECOUPLED = TASKS / "fig8" / "v_block_decoupled.yaml"
R = 0.005


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    return write_parts(tmp_path_factory.mktemp("parts"))


@pytest.fixture(scope="module")
def models(parts):
    return {name: ObjectModel.from_file(p) for name, p in parts.items()}


@pytest.mark.parametrize("name", list(PARTS))
def test_procedural_parts_are_closed_solids_symmetric_under_a_half_turn(models, name):
    m = models[name]
    assert m.mesh.is_watertight and m.mesh.is_winding_consistent and m.mesh.volume > 0
    assert m.mesh.bounds[0, 2] == pytest.approx(0.0)
    assert np.pi in m.yaw_symmetries


def test_t_slot_sections_are_hollow_at_half_height_and_solid_in_the_base(models):
    m = models["t_slot_block"]
    w, gap, area = m.sweep_profile(R).width_at(0.035)  # through the channel (0.025 .. 0.05)
    assert gap == pytest.approx(0.06 - 2 * R, abs=1e-6)  # a line runs down the 60 mm channel
    assert w == pytest.approx(0.02 + 2 * R, abs=1e-6)  # a 20 mm wall beside it, probe included
    assert area == pytest.approx(0.25 * 0.04, rel=1e-6)
    best = m.sweep_profile(R).best()
    assert best < 0.025  # below the slot
    w, gap, area = m.sweep_profile(R).width_at(best)
    assert gap == 0.0 and w == pytest.approx(0.1 + 2 * R, abs=1e-6) and area == pytest.approx(0.025, rel=1e-6)


@pytest.mark.parametrize("name", list(PARTS))
def test_auto_height_has_the_full_footprint_width(models, name):
    profile = models[name].sweep_profile(R)
    heights, width = sweep_heights(models[name], R, "auto")
    assert width == pytest.approx(profile.footprint, rel=1e-6)
    for h in heights:
        w, gap, _ = profile.width_at(h)
        assert gap == 0.0 and w >= 0.9 * profile.footprint


def _first_hits(move, model, poses):
    """(N,) bool: the move's guarded segments touch the part in each pose (exact geometry)."""
    local = to_object_frame(move.waypoints[1:], poses)  # the sweep segment only
    segs = np.stack([local[:, :-1], local[:, 1:]], axis=2).reshape(-1, 2, 3)
    return ExactGeometry(model.mesh).sweep(segs, R, penetration=False).hit.reshape(len(poses), -1).any(axis=1)


def _missed(model, sweeps, rng, n=400):
    """Share of random poses of the fig8 region that no line of the first pass touches."""
    poses = np.zeros((n, 6))
    poses[:, 0] = rng.uniform(0.3, 0.7, n)
    poses[:, 1] = rng.uniform(-0.2, 0.2, n)
    poses[:, 5] = rng.uniform(-np.pi, np.pi, n)
    hit = np.zeros(n, dtype=bool)
    for move in sweeps.first_pass:
        hit |= _first_hits(move, model, poses)
    return float(np.mean(~hit))


def _sweeps(model, height, spacing):
    ws = Workspace(np.array([0.0, -0.5, R]), np.array([1.0, 0.5, 0.4]))
    cyl = model.radius_xy
    return ZigzagSweeps(Probe(), ws, np.array([[0.3, -0.2], [0.7, 0.2]]), cyl, spacing, height, model.height)


def test_one_pass_at_the_auto_height_touches_the_t_slot_block_in_every_pose(models, rng):
    m = models["t_slot_block"]
    heights, width = sweep_heights(m, R, "auto")
    assert _missed(m, _sweeps(m, heights, 0.9 * width), rng) == 0.0
    # the old rule (half the height, spacing from the footprint) passes it by in 5 % of poses
    assert _missed(m, _sweeps(m, [0.035], 0.9 * (m.min_width + 2 * R)), rng) > 0.02


def test_later_passes_run_between_the_first_ones_lines():
    m = ObjectModel.from_file(TASKS / "meshes" / "v_block.stl")
    sw = _sweeps(m, [0.02, 0.01], 0.1)
    assert len(sw.passes) == 4 and sum(sw.passes) == len(sw.lines)
    off = [np.array([mv.aim["offset"] for mv in sw.lines if mv.aim["pass"] == p]) for p in range(4)]
    assert np.allclose(np.diff(np.sort(off[0])), sw.step)
    phase = lambda o: ((o + 0.2) / sw.step - 0.5) % 1.0  # noqa: E731  (0 on pass 1's lattice)
    # pass 2 halves the gaps of pass 1 (to the region's edges); passes 3 and 4 a quarter off
    for p, frac in enumerate((0.0, 0.5, 0.25, 0.75)):
        assert np.allclose(np.cos(2 * np.pi * (phase(off[p]) - frac)), 1.0)
        assert off[p].min() <= -0.2 + 0.5 * sw.step + 1e-9 and off[p].max() >= 0.2 - 0.5 * sw.step - 1e-9
    assert {mv.waypoints[1, 2] for mv in sw.lines if mv.aim["pass"] >= 2} == {0.01}
    assert all(mv.waypoints[1, 2] == 0.02 for mv in sw.lines if mv.aim["pass"] < 2)


def test_validate_warns_about_a_sweep_through_the_slot(parts, tmp_path):
    text = DECOUPLED.read_text().replace("../meshes/v_block.stl", str(parts["t_slot_block"]))
    text = text.replace("target: [0.0, 0.0, 0.025]", "target: [0.0, 0.0, 0.07]")
    bad = text.replace("{zigzag: {spacing: auto, speed: 0.1}}", "{zigzag: {spacing: auto, height: 0.035, speed: 0.1}}")
    f = tmp_path / "t_slot.yaml"
    f.write_text(bad)
    _, diags = check_file(f)
    line = next(i for i, t in enumerate(bad.splitlines(), 1) if "height: 0.035" in t)
    msgs = [d for d in diags if "sweep height" in d.message]
    assert len(msgs) == 1 and msgs[0].severity == "warning" and msgs[0].line == line
    assert "hollow" in msgs[0].message and "narrower than the bounding model" in msgs[0].message
    f.write_text(text)
    _, diags = check_file(f)
    assert not [d for d in diags if "sweep" in d.message]


def test_fig8_graph_localizes_the_t_slot_block(parts):
    sets = [
        f"object.mesh={parts['t_slot_block']}",
        f"object.target={TARGETS['t_slot_block']}",
        "subtasks.S2.particles=30000",
    ]
    task, _ = load_task(DECOUPLED, sets)
    res = make_run(task, 3, clock=FakeClock()).run()  # compute free: the time budget is the motions'
    assert res.localized, res.reason
    assert res.target_error_m < 2 * task.spec.tolerance.radius
    assert res.path[:2] == ["S1", "S2"]
