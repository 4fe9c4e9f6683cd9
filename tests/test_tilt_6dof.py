"""Issue 22's tilted part: the `carry` transfer (a subtask over a few DOFs takes the others from an
earlier subtask's estimate), validate's checks of it, and a short decoupled run in the simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from actsense.engine.build.loader import check_file, load_task
from actsense.engine.run.compose import make_run
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.errors import ActsenseError
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transfer import carried, transfer
from conftest import ROOT, TASKS

TILT = ConfigurationSpace(
    "TILT",
    ("z", "roll", "pitch"),
    np.array([0.05, -0.3, -0.3]),
    np.array([0.07, 0.3, 0.3]),
    fixed={"x": 0.5, "y": 0.0, "yaw": 0.0},
)
POSE = ConfigurationSpace(
    "POSE", ("x", "y", "yaw"), np.array([0.45, -0.05, -0.5]), np.array([0.55, 0.05, 0.5]), fixed={"z": 0.06}
)


def _belief(space: ConfigurationSpace, mean: list[float], std: list[float], n: int, rng) -> ParticleBelief:
    parts = np.asarray(mean) + np.asarray(std) * rng.standard_normal((n, space.dim))
    return ParticleBelief(space, parts, np.full(n, -np.log(n)))


def test_carry_fixes_the_left_out_dofs_at_the_estimate(rng):
    """TILT -> POSE: POSE's z, roll and pitch take TILT's estimate and spread, not POSE's own
    fixed values (auto keeps those: z = 0.06, level)."""
    tilt = _belief(TILT, [0.062, 0.21, -0.17], [0.001, 0.02, 0.03], 20000, rng)
    out = transfer(tilt, POSE, 5000, rng, "carry")
    assert out.space.dofs == POSE.dofs and out.n == 5000
    assert out.space.fixed["z"] == pytest.approx(0.062, abs=1e-4)
    assert out.space.fixed["roll"] == pytest.approx(0.21, abs=2e-3)
    assert out.space.fixed["pitch"] == pytest.approx(-0.17, abs=2e-3)
    assert out.space.spread["roll"] == pytest.approx(0.02, rel=0.05)
    assert out.space.spread["pitch"] == pytest.approx(0.03, rel=0.05)
    poses = out.poses()
    assert np.allclose(poses[:, 3], out.space.fixed["roll"]) and np.allclose(poses[:, 2], out.space.fixed["z"])
    assert np.all((poses[:, 0] >= 0.45) & (poses[:, 0] <= 0.55))  # x: POSE's own, drawn over its range
    auto = transfer(tilt, POSE, 5000, rng, "auto")
    assert auto.space is POSE and auto.poses()[0, 2:5].tolist() == [0.06, 0.0, 0.0]
    assert POSE.fixed["roll"] == 0.0 and not POSE.spread  # the task's space is never changed


def test_carry_back_draws_about_the_carried_estimate(rng):
    """POSE (tilt carried) -> TILT: z, roll and pitch are drawn about the carried values with the
    carried spread, x, y and yaw fixed at POSE's estimate; a DOF neither estimated nor carried
    keeps the new space's own fixed value."""
    pose_space = POSE.carrying({"z": 0.061, "roll": 0.2, "pitch": -0.1}, {"z": 0.002, "roll": 0.01, "pitch": 0.04})
    pose = _belief(pose_space, [0.52, -0.02, 0.3], [0.002, 0.002, 0.01], 20000, rng)
    back = transfer(pose, TILT, 20000, rng, "carry")
    j = {d: i for i, d in enumerate(TILT.dofs)}
    assert back.particles[:, j["roll"]].mean() == pytest.approx(0.2, abs=1e-3)
    assert back.particles[:, j["roll"]].std() == pytest.approx(0.01, rel=0.05)
    assert back.particles[:, j["pitch"]].std() == pytest.approx(0.04, rel=0.05)
    assert back.space.fixed["x"] == pytest.approx(0.52, abs=1e-4) and back.space.fixed["yaw"] == pytest.approx(
        0.3, abs=1e-3
    )
    # a uniform draw over TILT's roll range would have a std of 0.6 / sqrt(12) = 0.17
    assert transfer(pose, TILT, 20000, rng, "auto").particles[:, j["roll"]].std() > 0.15


def test_carried_passes_on_a_carried_value_and_wraps_angles(rng):
    """A DOF the old belief carries (it leaves it out) passes on with its spread; the spread of an
    angle is taken about its circular mean."""
    yaw_space = ConfigurationSpace("Y", ("yaw",), np.array([-np.pi]), np.array([np.pi])).carrying(
        {"roll": 0.1}, {"roll": 0.02}
    )
    parts = np.concatenate([np.full(500, np.pi - 0.01), np.full(500, -np.pi + 0.01)])[:, None]
    belief = ParticleBelief(yaw_space, parts, np.full(1000, -np.log(1000)))
    x_only = ConfigurationSpace("X", ("x",), np.array([0.4]), np.array([0.6]), fixed={"y": 0.01})
    values, spread = carried(belief, x_only)
    assert values["roll"] == 0.1 and spread["roll"] == 0.02
    assert abs(abs(values["yaw"]) - np.pi) < 1e-6 and spread["yaw"] == pytest.approx(0.01, abs=1e-6)
    assert set(values) == {"roll", "yaw"}  # y, z, pitch: neither estimated nor carried
    assert x_only.carrying(values, spread).fixed["y"] == 0.01  # X's own y stays


def test_carrying_rejects_bad_input():
    with pytest.raises(ActsenseError, match="only a DOF left out"):
        POSE.carrying({"x": 0.5}, {"x": 0.01})
    with pytest.raises(ActsenseError, match="a spread needs a fixed DOF"):
        ConfigurationSpace("P", ("x",), np.array([0.0]), np.array([1.0]), spread={"x": 0.1})


GRAPH = """\
version: 1
name: carry_test
object:
  mesh: {mesh}
  target: [0.075, 0.075, 0.1]
scene:
  workspace: {{x: [0.1, 0.9], y: [-0.4, 0.4], z: [0.0, 0.45]}}
spaces:
  TILT: {{z: [0.05, 0.07], roll: [-0.3, 0.3], pitch: [-0.3, 0.3], fixed: {{x: 0.5, y: 0.0, yaw: 0.0}}}}
  POSE: {{x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-0.5, 0.5]{pose_extra}}}
  FULL: {{x: [0.45, 0.55], y: [-0.05, 0.05], z: [0.05, 0.07], roll: [-0.3, 0.3], pitch: [-0.3, 0.3], yaw: [-0.5, 0.5]}}
subtasks:
  T: {{space: TILT, particles: 5000, model: object, actions: {{face_touches: {{faces: 1, sides_only: false}}}}, selection: random}}
  P: {{space: POSE, particles: 20000, model: object, actions: face_touches, selection: random}}
  F: {{space: FULL, particles: 30000, model: object, actions: face_touches, selection: random}}
arcs:
  - {{from: T, to: P, when: {{actions_over: 3}}, transfer: carry}}
  - {{from: P, to: F, when: {{actions_over: 3}}, transfer: {into_f}}}
  - {{from: F, to: localized, when: mass_within}}
  - {{from: "*", to: failed, when: {{actions_over: 40}}}}
start: T
"""


def _check(tmp_path, pose_extra: str = "", into_f: str = "carry") -> list[str]:
    path = tmp_path / "graph.yaml"
    mesh = ROOT / "tasks" / "meshes" / "solid_rectangle.stl"
    path.write_text(GRAPH.format(mesh=mesh, pose_extra=pose_extra, into_f=into_f))
    return [d.format() for d in check_file(path)[1]]


def test_validate_a_carry_graph(tmp_path):
    """Clean as written: F is entered only by carry (its 30k particles are not checked against the
    whole prior's 4.6 million cells) and P's yaw-less neighbour T names its yaw."""
    assert _check(tmp_path) == []


def test_validate_counts_the_prior_of_a_subtask_entered_otherwise(tmp_path):
    """The same F entered by `auto` draws z, roll and pitch over their ranges: Eq. 1's warning,
    at F's particles."""
    out = _check(tmp_path, into_f="auto")
    assert len(out) == 1 and "graph.yaml:15:" in out[0]
    assert "warning: 30000 particles for space FULL, whose complexity (Eq. 1) is 4,608,000 cells" in out[0]


def test_validate_refuses_to_carry_a_face(tmp_path):
    out = _check(tmp_path, pose_extra=", face: any")
    assert any(
        "graph.yaml:17:" in d and "error: carry cannot move a face DOF (space POSE has one" in d and "use auto" in d
        for d in out
    ), out


def test_carry_is_a_transfer_the_schema_lists(tmp_path):
    path = tmp_path / "graph.yaml"
    mesh = ROOT / "tasks" / "meshes" / "solid_rectangle.stl"
    path.write_text(GRAPH.format(mesh=mesh, pose_extra="", into_f="carries"))
    out = [d.format() for d in check_file(path)[1]]
    assert any("graph.yaml:18:" in d and "carry" in d and "error" in d for d in out), out


def test_decoupled_run_localizes_the_tilted_part(tmp_path):
    """tasks/examples/tilted_6dof.yaml on one seed: the top-face touches find the tilt, the side
    touches x, y and yaw with the tilt carried, the 6-DOF finish the rest; the carried values are
    in the arc records."""
    from actsense.engine.runlog.jsonl import read_records

    task, _ = load_task(TASKS / "examples" / "tilted_6dof.yaml")
    run = make_run(task, seed=3, log_path=tmp_path / "run.jsonl")
    res = run.run()
    run.log.close()
    assert res.localized and res.path == ["T1", "P1", "T2", "F", "localized"]
    assert res.target_error_m < 0.005
    truth = np.array([res.true_pose[d] for d in ("x", "y", "z", "roll", "pitch", "yaw")])
    assert np.abs(truth[3:5]).max() > 0.15  # a large tilt, not a level part
    est = run.belief.estimate_pose()
    assert np.degrees(np.abs(est[3:6] - truth[3:6]).max()) < 2.0
    records = read_records(tmp_path / "run.jsonl")
    arcs = [r for r in records if r.type == "arc"]
    first = arcs[0]
    assert (first.from_, first.to) == ("T1", "P1") and set(first.carried) == {"z", "roll", "pitch"}
    last_t1 = [r for r in records if r.type == "action" and r.subtask == "T1"][-1].belief.estimate
    for dof, (value, std) in first.carried.items():  # T1's estimate at the arc, and its spread
        assert value == pytest.approx(last_t1[dof], abs=1e-9) and std > 0
    assert set(arcs[1].carried) == {"x", "y", "yaw"} and arcs[2].carried == {}  # F holds all six
    assert arcs[3].carried is None  # F -> localized is not a carry arc
    assert json.loads(json.dumps(first.model_dump(by_alias=True)))["carried"]["z"][1] >= 0
