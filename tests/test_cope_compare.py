"""Our side of the python-cope comparison (tests/studies/cope_compare.py), without the peer: the
logged contacts as the peer takes them (world frame, metres, unit normal out of the part) checked
against the mesh at the true pose, the peer's prior from the space's ranges, the scoring with the
part's symmetries, and the offline replay reproducing the run's own estimate."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "studies"))

import cope_compare as cc  # noqa: E402

TASK = str(ROOT / "tasks" / "examples" / "angle_block_6dof.yaml")
#: one 6-DOF subtask, tilts of +-0.3 rad, a noiseless sensor (its misses kept), 10 actions
SETS = (
    "start=S6",
    "spaces.C6.roll=[-0.3, 0.3]",
    "spaces.C6.pitch=[-0.3, 0.3]",
    'arcs=[{from: "*", to: failed, when: {actions_over: 10}}]',
    "subtasks.S6.particles=3000",
    "backend.sim.point_noise=0.0",
    "backend.sim.normal_noise=0.0",
)
SEED = 503


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    from actsense.engine.runlog.recording import read_recording

    log = tmp_path_factory.mktemp("cope") / "run.jsonl"
    cc.make_log((TASK, SETS, SEED, str(log)))
    return cc.load(TASK, SETS), read_recording(log)


def _true_matrix(rec) -> np.ndarray:
    from actsense.primitives.transforms import pose_matrices

    return pose_matrices(np.asarray(rec.start.true_pose)[None])[0]


def test_contacts_in_the_peers_format_lie_on_the_part_at_the_true_pose(logged):
    task, rec = logged
    steps = cc.contact_steps(rec)
    assert len(steps) >= 5
    T = _true_matrix(rec)
    Tinv = np.linalg.inv(T)
    mesh = task.object_model.mesh
    pts, nrm = [], []
    for s in steps:
        p, n = cc.peer_measurement(s)
        assert p.shape == (3,) and n.shape == (3,)
        assert abs(np.linalg.norm(n) - 1.0) < 1e-12
        # into the object frame the way the peer moves a measurement onto a hypothesis
        pts.append(Tinv[:3, :3] @ p + Tinv[:3, 3])
        nrm.append(Tinv[:3, :3] @ n)
    closest, dist, tri = trimesh.proximity.closest_point(mesh, np.array(pts))
    assert np.max(dist) < 1e-6, "a contact point off the part's surface at the true pose (m)"
    cos = np.einsum("ij,ij->i", np.array(nrm), mesh.face_normals[tri])
    angles = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    assert np.all(angles < 1.0), f"normals not along the outward face normals: {angles.round(2)} deg"


def test_the_peers_prior_is_the_spaces_ranges():
    task = cc.load(TASK, SETS)
    space = task.subtasks["S6"].space
    centre, sigma0 = cc.peer_prior(space)
    np.testing.assert_allclose(centre[:3, 3], [0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(centre[:3, :3], np.eye(3), atol=1e-12)
    # the largest half-range per block: x, y 0.05 m (z only 0.005); yaw 0.5 rad (tilts 0.3)
    np.testing.assert_allclose(np.sqrt(np.diag(sigma0)), [0.05] * 3 + [0.5] * 3, atol=1e-12)


def test_score_minds_the_tolerances_and_the_parts_turns():
    target = np.array([0.05, 0.0, 0.1])
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 0.0]

    def turned(angle: float, axis: int) -> np.ndarray:
        c, s = math.cos(angle), math.sin(angle)
        i, j = [a for a in range(3) if a != axis]
        R = np.eye(4)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return T @ R

    assert cc.score(T, T, target, [])["ok"]
    assert not cc.score(turned(math.radians(2.5), 0), T, target, [])["ok"]  # 2.5 deg off
    assert cc.score(turned(math.radians(1.5), 0), T, target, [])["ok"]  # 1.5 deg, 4 mm at the target
    shifted = T.copy()
    shifted[0, 3] += 0.006
    assert not cc.score(shifted, T, target, [])["ok"]
    half = turned(math.pi, 2)
    assert not cc.score(half, T, target, [])["ok"]
    assert cc.score(half, T, target, [math.pi])["ok"]  # a part a half turn maps onto itself


def test_replaying_every_observation_gives_the_runs_own_estimate(logged):
    task, rec = logged
    assert any(not s.obs.contact for s in rec.steps), "the run should hold a miss for this test"
    pose, _ = cc.replay(task, "S6", rec.steps, rec.seed)
    space = task.subtasks["S6"].space
    last = rec.actions[rec.steps[-1].i].belief.estimate
    logged_pose = space.full_poses(np.array([[last[d] for d in space.dofs]]))[0]
    np.testing.assert_allclose(pose, logged_pose, rtol=0, atol=1e-12)
    # the contacts alone are another evidence: not the run's estimate
    only, _ = cc.replay(task, "S6", cc.contact_steps(rec), rec.seed)
    assert np.abs(only - logged_pose).max() > 1e-9


def test_without_the_peer_the_study_says_how_to_get_it(capsys, tmp_path):
    assert cc.main([TASK, "--cope", str(tmp_path)]) == 2
    assert capsys.readouterr().out.strip() == cc.GET_PEER
