"""The simulator's contacts against independent trimesh ray and distance queries."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from actsense.engine.backends.sim import SimBackend
from actsense.primitives.actions import GuardedMove, Probe, Workspace
from actsense.primitives.errors import WorkspaceError

R = 0.005
WS = Workspace(np.array([0.0, -0.5, R]), np.array([1.0, 0.5, 0.5]), 0.0)


def _sim(model, pose, rng, **kw):
    kw = {"point_noise": 0.0, "normal_noise": 0.0, "false_negative_rate": 0.0} | kw
    return SimBackend(model, np.asarray(pose, float), Probe(radius=R), WS, rng, **kw)


def _world_mesh(model, pose):
    T = trimesh.transformations.euler_matrix(*pose[3:], "sxyz")
    T[:3, 3] = pose[:3]
    return model.mesh.copy().apply_transform(T)


@pytest.mark.parametrize("name", ["v_block", "solid_rectangle"])
def test_head_on_contacts_match_trimesh_rays(name, request, rng):
    model = request.getfixturevalue(name)
    pose = np.array([0.5, 0.02, 0.0, 0.0, 0.0, 0.4])
    sim = _sim(model, pose, rng)
    world = _world_mesh(model, pose)
    checked = 0
    for k in range(40):
        ang = rng.uniform(0, 2 * np.pi)
        d = -np.array([np.cos(ang), np.sin(ang), 0.0])
        z = rng.uniform(0.012, 0.04)
        start = np.array([0.5, 0.02, z]) - 0.3 * d
        end = start + 0.6 * d
        move = GuardedMove(np.array([[start[0], start[1], 0.3], start, end]), np.array([0.25, 0.05]))
        obs = sim.execute(move)
        # independent: the probe centre stops where it first comes within R of the surface, on
        # 6,001 samples of the path; only those near the surface are queried: the distance to
        # the surface changes by at most the step between two samples of a coarse tenth, so a
        # coarse interval both of whose ends lie farther than R + step holds no touching sample
        # before the path's first entry (the path starts outside the part)
        ts = np.linspace(0, 1, 6001)
        centres = start + ts[:, None] * (end - start)
        step = 10 * np.linalg.norm(end - start) / 6000
        _, coarse, _ = trimesh.proximity.closest_point(world, centres[::10])
        near = np.flatnonzero(np.minimum(coarse[:-1], coarse[1:]) <= R + step)
        idx = np.unique((10 * near[:, None] + np.arange(11)).ravel())
        touching = np.zeros(len(centres), dtype=bool)
        if len(idx):
            _, dist, _ = trimesh.proximity.closest_point(world, centres[idx])
            touching[idx] = (dist <= R) | world.contains(centres[idx])
        assert obs.contact == touching.any()
        if not obs.contact:
            continue
        first = centres[np.argmax(touching)]
        assert np.linalg.norm(obs.stop - first) < 0.6 / 6000 * 1.5 + 1e-6
        # the contact point lies on the surface, R from the stopped centre
        _, d_point, _ = trimesh.proximity.closest_point(world, obs.point[None])
        assert d_point[0] < 1e-6
        assert np.linalg.norm(obs.stop - obs.point) == pytest.approx(R, abs=1e-6)
        # where the ray from the centre along the motion meets a face square on, the ray test agrees
        loc, _, tri = world.ray.intersects_location(start[None], d[None])
        if len(loc):
            j = np.argmin(np.linalg.norm(loc - start, axis=1))
            n = world.face_normals[tri[j]]
            if -n @ d > 0.999 and abs(obs.normal @ n) > 0.999:
                assert np.linalg.norm(obs.stop - (loc[j] - R * d)) < 1e-4
                checked += 1
    assert checked > 0


def test_noise_and_false_negatives_follow_settings(v_block):
    pose = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    sim = _sim(v_block, pose, np.random.default_rng(1), point_noise=0.002)
    errs = []
    for _ in range(200):
        move = GuardedMove(np.array([[0.7, 0.0, 0.3], [0.7, 0.0, 0.02], [0.5, 0.0, 0.02]]), np.array([0.25, 0.05]))
        obs = sim.execute(move)
        errs.append(obs.point[0] - 0.5875)
    assert np.std(errs) == pytest.approx(0.002, rel=0.2)
    # a grazing move along a face: missed at the configured rate
    sim = _sim(v_block, pose, np.random.default_rng(2), false_negative_rate=0.5, grazing_angle=60)
    hits = 0
    for _ in range(200):
        # slides along the +y face at a shallow angle
        move = GuardedMove(
            np.array([[0.70, 0.0805, 0.3], [0.70, 0.0805, 0.02], [0.40, 0.0780, 0.02]]), np.array([0.25, 0.05])
        )
        hits += sim.execute(move).contact
    assert 70 < hits < 130


def test_never_below_the_table_nor_outside_the_workspace(v_block, rng):
    sim = _sim(v_block, [0.5, 0, 0, 0, 0, 0], rng)
    low = GuardedMove(np.array([[0.2, 0.0, 0.3], [0.2, 0.0, 0.001]]), np.array([0.25]))
    with pytest.raises(WorkspaceError):
        sim.execute(low)
    out = GuardedMove(np.array([[0.2, 0.0, 0.3], [1.2, 0.0, 0.3]]), np.array([0.25]))
    with pytest.raises(WorkspaceError):
        sim.execute(out)


def test_execution_time_from_path_and_speeds(v_block, rng):
    sim = _sim(v_block, [0.5, 0, 0, 0, 0, 0], rng)
    sim.position = np.array([0.8, 0.0, 0.3])
    move = GuardedMove(np.array([[0.8, 0.0, 0.3], [0.8, 0.0, 0.1], [0.9, 0.0, 0.1]]), np.array([0.2, 0.05]))
    obs = sim.execute(move)
    assert not obs.contact
    # 0.2 m at 0.2 m/s + 0.1 m at 0.05 m/s + retract 0.3 m at 0.25 m/s + overhead 0.5 s
    assert obs.exec_time == pytest.approx(1.0 + 2.0 + 1.2 + 0.5)
