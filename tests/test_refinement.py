"""Least-squares refinement (primitives/refinement.py): the Jacobian against finite differences,
exact recovery from noise-free contacts, a covariance and a Cramér-Rao bound that seeded Monte
Carlo errors confirm, the noise test's false-alarm rate and power, and a run's end record."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from actsense.primitives.object_model import ObjectModel
from actsense.primitives.refinement import (
    Contacts,
    _Problem,
    cramer_rao,
    mode_start,
    noise_test,
    pose_error,
    refine,
)
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transforms import to_world_frame

from procedural_parts import boxes_part, t_slot_block

ROOT = Path(__file__).resolve().parents[1]


def _stepped_block() -> ObjectModel:
    """A block with a step at half height (three x faces, two tops): every DOF is constrained."""
    mesh = boxes_part([(-0.08, 0.08, -0.05, 0.05, 0.0, 0.03), (-0.08, 0.0, -0.05, 0.05, 0.03, 0.06)])
    return ObjectModel("stepped", mesh)


def _contacts(model: ObjectModel, pose6: np.ndarray, m: int, noise: float, rng, normal_noise: float = 0.0):
    """m contacts on faces that are not the bottom, at pose6 (world), with Gaussian noise."""
    mesh = model.mesh
    keep = np.flatnonzero(mesh.face_normals[:, 2] > -0.5)
    area = mesh.area_faces[keep]
    faces = rng.choice(keep, size=m, p=area / area.sum())
    u, v = rng.uniform(size=(2, m))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    tri = mesh.triangles[faces]
    local = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    pts = to_world_frame(local, pose6[None])[0]
    nrm = to_world_frame(mesh.face_normals[faces], np.r_[0, 0, 0, pose6[3:]][None])[0]
    pts = pts + rng.normal(scale=noise, size=pts.shape) if noise > 0 else pts
    if normal_noise > 0:
        nrm = nrm + rng.normal(scale=normal_noise, size=nrm.shape)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return Contacts(pts, nrm, -nrm)


SPACE3 = ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.4, -0.1, -np.pi]), np.array([0.6, 0.1, np.pi]))
SPACE6 = ConfigurationSpace(
    "C6",
    ("x", "y", "z", "roll", "pitch", "yaw"),
    np.array([0.4, -0.1, -0.05, -0.5, -0.5, -np.pi]),
    np.array([0.6, 0.1, 0.05, 0.5, 0.5, np.pi]),
)


@pytest.mark.parametrize("space", [SPACE3, SPACE6], ids=["xy_yaw", "six_dof"])
def test_jacobian_matches_finite_differences(space):
    model = _stepped_block()
    rng = np.random.default_rng(3)
    truth = space.full_poses(((space.low + space.high) / 2 + 0.05 * (space.high - space.low))[None])[0]
    if space.dim == 6:
        truth[3:5] = [0.1, -0.07]
    c = _contacts(model, truth, 25, 0.0005, rng, 0.02)
    x = space.from_full_poses(truth[None])[0] + 0.001
    prob = _Problem(model, "exact", space, c, 0.001, 0.03, np.ones(c.m, dtype=bool))
    J = prob.jacobian(x)
    h = 1e-7
    num = np.stack([(prob.residuals(x + h * e) - prob.residuals(x - h * e)) / (2 * h) for e in np.eye(space.dim)], 1)
    assert np.allclose(J, num, rtol=1e-4, atol=1e-3 * np.abs(num).max())


def test_noise_free_contacts_give_the_true_pose():
    model = _stepped_block()
    rng = np.random.default_rng(0)
    truth = np.array([0.51, 0.02, 0.0, 0.0, 0.0, 0.3])
    c = _contacts(model, truth, 30, 0.0, rng)
    x_true = SPACE3.from_full_poses(truth[None])[0]
    ref = refine(model, SPACE3, [x_true + np.array([0.003, -0.002, 0.02])], c, 0.001, 0.03, True)
    assert ref is not None and ref.converged
    assert np.max(np.abs(SPACE3.difference(ref.estimate, x_true))) < 1e-7
    assert ref.chi2 < 1e-10


def test_too_few_contacts_give_none():
    model = _stepped_block()
    c = _contacts(model, np.array([0.5, 0, 0, 0, 0, 0]), 3, 0.0, np.random.default_rng(0))
    assert refine(model, SPACE3, [np.array([0.5, 0.0, 0.0])], c, 0.001, 0.03, False) is None


def test_covariance_and_bound_confirmed_by_monte_carlo():
    """Over 200 seeded draws of 20 noisy contacts: the normalized error e^T C^-1 e of the refined
    estimate averages D (chi^2_D), and the error's covariance matches the Cramér-Rao bound."""
    model = _stepped_block()
    truth = np.array([0.5, 0.01, 0.0, 0.0, 0.0, -0.4])
    x_true = SPACE3.from_full_poses(truth[None])[0]
    nees, errs, bound = [], [], None
    for seed in range(200):
        rng = np.random.default_rng(100 + seed)
        c = _contacts(model, truth, 20, 0.001, rng)
        ref = refine(model, SPACE3, [x_true + rng.normal(scale=[0.002, 0.002, 0.02])], c, 0.001, 0.03, False)
        e = pose_error(SPACE3, ref.estimate, x_true, [])
        nees.append(float(e @ np.linalg.solve(ref.covariance, e)))
        errs.append(e)
        if seed == 0:
            bound = cramer_rao(model, SPACE3, x_true, c, 0.001, 0.03, ref.normals_used)
    nees = np.array(nees)
    # mean of 200 chi^2_3 draws: 3 +- 3 * sqrt(6 / 200) (3 standard errors)
    assert abs(nees.mean() - 3.0) < 3 * np.sqrt(6 / 200)
    assert abs(np.mean(nees > chi2.ppf(0.95, 3)) - 0.05) < 0.05
    emp = np.cov(np.array(errs).T)
    # the bound of one draw's contacts against the errors' spread over all draws (contacts differ
    # per draw, so within a factor 1.6 in standard deviation)
    ratio = np.sqrt(np.diag(emp) / np.diag(bound))
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio


def test_mode_start_lies_in_a_mode_not_between_two():
    space = SPACE3
    rng = np.random.default_rng(1)
    a = np.array([0.5, 0.0, 0.4]) + rng.normal(scale=[0.001, 0.001, 0.01], size=(3000, 3))
    b = np.array([0.5, 0.0, 0.4 - np.pi]) + rng.normal(scale=[0.001, 0.001, 0.01], size=(2000, 3))
    parts = np.vstack([a, b])
    w = np.full(len(parts), 1.0 / len(parts))
    x = mode_start(space, parts, w)
    assert abs(space.difference(x, np.array([0.5, 0.0, 0.4]))[2]) < 0.02


def test_noise_test_false_alarm_rate_and_power():
    """Correct model: alarms at no more than the stated rate (2000 seeded draws, 3 standard errors);
    residuals 2.5 x sigma_p: an alarm in nearly every draw of 15 contacts. The residuals here are
    drawn, not fitted, so they have all m degrees of freedom (dim 0)."""
    rng = np.random.default_rng(7)
    alpha, m = 0.02, 15
    alarms = [
        noise_test(
            rng.normal(scale=0.001, size=m), 0.03 * np.sqrt(rng.chisquare(2, size=m)), 0, 0.001, 0.03, 0.01, alpha
        ).too_confident
        for _ in range(2000)
    ]
    assert np.mean(alarms) < alpha + 3 * np.sqrt(alpha * (1 - alpha) / 2000)
    power = [
        noise_test(rng.normal(scale=0.0025, size=m), np.zeros(m), 0, 0.001, 0.03, 0.01, alpha).too_confident
        for _ in range(500)
    ]
    assert np.mean(power) > 0.95
    wide_normals = noise_test(np.zeros(m), np.full(m, 0.2), 3, 0.001, 0.03, 0.01, alpha)
    assert wide_normals.too_confident and wide_normals.normals_beyond == m


def test_refinement_on_a_t_slot_block_from_a_shifted_start():
    model = ObjectModel("t_slot", t_slot_block())
    rng = np.random.default_rng(5)
    truth = np.array([0.48, -0.03, 0.0, 0.0, 0.0, 1.0])
    c = _contacts(model, truth, 40, 0.0005, rng, 0.02)
    x_true = SPACE3.from_full_poses(truth[None])[0]
    ref = refine(model, SPACE3, [x_true + np.array([0.002, 0.002, 0.03])], c, 0.0005, 0.02, True)
    e = pose_error(SPACE3, ref.estimate, x_true, model.yaw_symmetries)
    assert np.all(np.abs(e) < 4 * np.sqrt(np.diag(ref.covariance)) + 1e-9)


def test_a_run_reports_the_refinement_beside_the_filter_estimate(tmp_path):
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run

    task = load_task(ROOT / "tasks" / "table2" / "cylinder_box.yaml")[0]
    log = tmp_path / "run.jsonl"
    res = make_run(task, 0, log_path=log).run().to_dict()
    ref = res["refined"]
    assert ref is not None and ref["subtask"] == "S" and ref["contacts"] >= 4
    assert set(ref["estimate"]) == set(res["estimate"])
    assert ref["crb_at"] == "true_pose" and ref["crb_target_m"] > 0 and ref["target_error_m"] is not None
    end = [json.loads(line) for line in log.read_text().splitlines()][-1]
    assert end["type"] == "end" and end["refined"]["estimate"] == ref["estimate"]
    assert end["estimate"] == res["estimate"]  # the filter's, unchanged


def test_noise_check_refuses_localized_when_the_sim_is_noisier(tmp_path):
    """The task's filter assumes 1 mm and 0.03; the simulator's noise is twice that (at 3 times the
    observation checks refuse the contacts first): the check refuses the stop rule and says so in
    the log and the reason."""
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run

    pf = "subtasks.S.inference.particle_filter"
    sets = [
        f"{pf}.sigma_p=0.001",
        f"{pf}.sigma_n=0.03",
        f"{pf}.noise_check=0.01",
        "backend.sim.point_noise=0.002",
        "backend.sim.normal_noise=0.06",
        "limits.max_actions=40",
    ]
    task = load_task(ROOT / "tasks" / "table2" / "cylinder_box.yaml", sets)[0]
    log = tmp_path / "run.jsonl"
    res = make_run(task, 2, log_path=log).run().to_dict()
    checks = [r for r in map(json.loads, log.read_text().splitlines()) if r["type"] == "noise_check"]
    assert checks and checks[0]["refused"]
    assert res["noise_alarms"] >= 1
    if not res["localized"]:
        assert "too confident" in res["reason"]
    refused = [c["refused"] for c in checks]
    if refused[-3:] == [True] * 3:  # three refusals in a row end the run, before its budget
        assert res["final_state"] == "failed" and "refused localized 3 times in a row" in res["reason"]
        assert res["actions"] < 40


def test_noise_check_is_a_validated_option():
    from actsense.engine.build.loader import load_task
    from actsense.engine.errors import ActsenseError

    with pytest.raises(ActsenseError, match="noise_check"):
        load_task(
            ROOT / "tasks" / "table2" / "cylinder_box.yaml", ["subtasks.S.inference.particle_filter.noise_check=-1"]
        )
