"""Face touches with ``reachable``: each reaches the face it is aimed at, in the best-estimate pose."""

from __future__ import annotations

import numpy as np
import pytest

from actsense.primitives.actions import FaceTouches, Probe, Workspace
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.spaces import ConfigurationSpace

from conftest import MESHES
from test_information import reference_outcome

RADIUS = 0.005


def _touches(mesh: str, reachable: bool = True) -> tuple[FaceTouches, ParticleBelief]:
    model = ObjectModel.from_file(MESHES / mesh)
    space = ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.45, -0.05, -0.5]), np.array([0.55, 0.05, 0.5]))
    ws = Workspace(np.array([0.1, -0.4, 0.0]), np.array([0.9, 0.4, 0.4]))
    actions = FaceTouches(Probe(RADIUS), ws, model, faces=6, standoff=0.03, overshoot=0.04, reachable=reachable)
    parts = np.tile([0.5, 0.01, 0.2], (50, 1))
    return actions, ParticleBelief(space, parts, np.zeros(50))


def first_contact_along(model: ObjectModel, move, pose: np.ndarray) -> float:
    """Looped reference (the simulator's first hit, segment by segment): metres along the path
    to the probe's first contact in ``pose``, inf if none."""
    obs = reference_outcome(model, move, pose)
    return obs.travelled if obs.contact else float("inf")


@pytest.mark.parametrize("mesh", ["cylinder_box.stl", "v_block.stl", "feature_part.stl"])
def test_every_candidate_reaches_its_face_in_the_estimate(mesh, rng):
    actions, belief = _touches(mesh)
    pose = belief.estimate_pose()
    moves = actions.candidates(belief, rng, 150)
    assert len(moves) == 150
    for m in moves:
        at = first_contact_along(actions.model, m, pose)
        assert at == pytest.approx(m.aim["contact_at"], abs=1.5e-3), m.label


def test_a_step_face_behind_the_part_is_offered_only_without_reachable():
    """cylinder_box's two small step faces (x = 0.075, facing +x) sit behind its rounded end: a
    touch started 3 cm in front of them lands on the end's top, 2 cm into its descent."""
    for reachable in (False, True):
        actions, belief = _touches("cylinder_box.stl", reachable)
        steps = [k for k, p in enumerate(actions.patches) if p.normal[0] > 0.99]
        assert len(steps) == 2
        moves = actions.candidates(belief, np.random.default_rng(5), 200)
        assert len(moves) == 200
        on_steps = [m for m in moves if m.aim["face"] in steps]
        if reachable:
            assert not on_steps
        else:
            assert on_steps
            pose = belief.estimate_pose()
            assert all(first_contact_along(actions.model, m, pose) < m.aim["contact_at"] - 0.005 for m in on_steps)


def test_reachable_changes_nothing_where_nothing_is_blocked():
    """v_block's touches all reach their faces: the same random draws give the same moves."""
    a_off, belief = _touches("v_block.stl", False)
    a_on, _ = _touches("v_block.stl", True)
    off = a_off.candidates(belief, np.random.default_rng(9), 60)
    on = a_on.candidates(belief, np.random.default_rng(9), 60)
    assert [m.label for m in off] == [m.label for m in on]
    assert all(np.array_equal(a.waypoints, b.waypoints) for a, b in zip(off, on))


def test_when_no_touch_is_left_the_reason_is_named():
    """An action space that runs dry says why, in the estimated pose: every touch blocked before
    its face (only cylinder_box's step faces left, with reachable), or outside the workspace."""
    actions, belief = _touches("cylinder_box.stl", True)
    actions.patches = [p for p in actions.patches if p.normal[0] > 0.99]  # the two step faces
    assert actions.candidates(belief, np.random.default_rng(5), 20) == []
    why = actions.why_none(belief)
    assert why.startswith("no face touch is possible in the estimated pose")
    assert "200 blocked by another part of the object before their face" in why

    actions, belief = _touches("v_block.stl", False)
    actions.workspace = Workspace(np.array([0.1, -0.4, 0.0]), np.array([0.3, 0.4, 0.4]))  # ends short of the part
    assert actions.candidates(belief, np.random.default_rng(5), 20) == []
    why = actions.why_none(belief)
    assert "of 200 aims" in why and "outside the workspace" in why and "blocked" not in why


def test_the_run_ends_with_the_action_spaces_reason():
    """The selector source puts the action space's reason in the run's end."""
    from types import SimpleNamespace

    from actsense.engine.run.clock import make_clock
    from actsense.engine.run.sources import SelectorSource
    from actsense.primitives.selection import Selection

    sub = SimpleNamespace(
        name="S2",
        selector=SimpleNamespace(select=lambda *a: Selection(None, 0)),
        actions=SimpleNamespace(why_none=lambda belief: "no face touch is possible: 200 outside the workspace"),
    )
    run = SimpleNamespace(
        clock=make_clock("model"),
        belief=None,
        ctx=None,
        rng_selection=None,
        memory={"S2": SimpleNamespace(selector=None)},
    )
    sel, _ = SelectorSource().select(run, sub)
    assert sel.info["end"] == "subtask S2: no face touch is possible: 200 outside the workspace"
