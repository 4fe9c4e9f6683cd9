"""The PyBullet physics probe, the friction-aware normal term and `actsense calibrate`."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from actsense.engine.errors import ConfigError
from actsense.engine.build.loader import load_task
from actsense.primitives.actions import (
    FaceTouches,
    GuardedMove,
    Observation,
    Probe,
    Workspace,
)
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.inference import MeasurementModel
from actsense.primitives.information import InformationGain
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transforms import to_object_frame

TASKS = Path(__file__).resolve().parent.parent / "tasks"
pytest.importorskip("pybullet")

from actsense.engine.backends.physics import PhysicsBackend, PhysicsSettings  # noqa: E402
from actsense.engine.tools.benchmarks.physics import _moves  # noqa: E402


def quiet(**kw) -> PhysicsSettings:
    return PhysicsSettings(force_noise=0.0, force_bias=0.0, position_noise=0.0, **kw)


@pytest.mark.parametrize("part", ["v_block", "feature_part"])
def test_stop_positions_never_inside_the_mesh_beyond_the_stated_compliance(part):
    """The surface Bullet meets is the mesh's own (the v-block's groove too): every stop's probe
    sphere is inside the part by at most max_compression, and hits agree with the exact kernel."""
    task, _ = load_task(TASKS / "table2" / f"{part}.yaml")
    pose = np.array([0.5, 0.01, 0.0, 0.0, 0.0, 0.3])
    rng = np.random.default_rng(3)
    moves = _moves(task, pose, 40, rng)
    geo = task.object_model.geometry("exact")
    r = task.probe.radius
    be = PhysicsBackend(task.object_model, pose, task.probe, task.workspace, np.random.default_rng(0), quiet())
    try:
        bound = be.settings.max_compression(task.probe.touch_speed)
        depths, hits = [], 0
        for mv in moves:
            obs = be.execute(mv)
            local = to_object_frame(mv.waypoints, pose[None])[0]
            would = bool(geo.sweep(np.stack([local[:-1], local[1:]], axis=1), r).hit.any())
            hits += obs.contact
            if obs.contact:
                sd = float(geo.signed_distance(to_object_frame(obs.stop[None], pose[None])[0])[0])
                depths.append(r - sd)
            else:
                assert not would, f"{mv.label}: the exact kernel hits where the physics probe missed"
    finally:
        be.close()
    assert hits >= 30
    assert max(depths) <= bound, (max(depths), bound)
    assert min(depths) > -1e-3  # a stop never floats off the surface either


def _oblique(be, incidence_deg: float, y: float = 0.0) -> tuple[Observation, np.ndarray]:
    """Touch the +x face of solid_rectangle (at x = 0.575) at ``incidence_deg`` from its normal."""
    a = np.radians(incidence_deg)
    d = np.array([-np.cos(a), np.sin(a), 0.0])
    aim = np.array([0.575 + 0.005, y, 0.05])
    start = aim - 0.02 * d
    move = GuardedMove(np.vstack([start, start + 0.05 * d]), np.array([0.05]))
    return be.execute(move), d


@pytest.mark.parametrize("mu", [0.0, 0.3, 0.8])
def test_friction_tilts_the_measured_normal_within_the_cone(mu):
    """Coulomb friction: the force stays within atan mu of the face normal, tilted against the
    sliding (toward the reversed motion); sliding contacts sit on the cone's edge."""
    task, _ = load_task(TASKS / "table2" / "solid_rectangle.yaml")
    pose = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    be = PhysicsBackend(
        task.object_model, pose, task.probe, task.workspace, np.random.default_rng(0), quiet(friction=mu)
    )
    cone = np.degrees(np.arctan(mu))
    try:
        for inc in (0.0, 10.0, 25.0, 45.0, 60.0):
            obs, _ = _oblique(be, inc)
            assert obs.contact
            tilt = np.degrees(np.arccos(np.clip(obs.normal @ [1.0, 0.0, 0.0], -1, 1)))
            assert tilt <= cone + 1.0, (inc, tilt, cone)
            if inc > cone + 3.0:  # sliding: kinetic friction, on the cone
                assert tilt >= cone - 1.5, (inc, tilt, cone)
            if inc > 0 and mu > 0:
                assert obs.normal[1] < 0  # against the sliding (+y)
            if inc < cone - 3.0:  # sticking: the force is what the controller pushes with
                assert abs(tilt - inc) < 3.0, (inc, tilt)
    finally:
        be.close()


def test_a_free_part_is_pushed_and_the_log_says_how_far():
    task, _ = load_task(TASKS / "table2" / "solid_rectangle.yaml")
    pose = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    be = PhysicsBackend(
        task.object_model,
        pose,
        task.probe,
        task.workspace,
        np.random.default_rng(0),
        quiet(object_mass=0.05, force_threshold=30.0),
    )
    try:
        obs, _ = _oblique(be, 0.0)
    finally:
        be.close()
    assert "object_moved_m" in obs.to_dict()["info"]
    assert obs.info["object_moved_m"] > 1e-4  # a 50 g part does not hold 30 N of push


def test_moves_outside_the_workspace_or_below_the_table_are_refused():
    from actsense.primitives.errors import WorkspaceError

    task, _ = load_task(TASKS / "table2" / "solid_rectangle.yaml")
    be = PhysicsBackend(
        task.object_model,
        np.array([0.5, 0, 0, 0, 0, 0.0]),
        task.probe,
        task.workspace,
        np.random.default_rng(0),
        quiet(),
    )
    try:
        with pytest.raises(WorkspaceError):
            be.execute(GuardedMove(np.array([[0.7, 0, 0.05], [0.7, 0, -0.01]]), np.array([0.05])))
        with pytest.raises(WorkspaceError):
            be.execute(GuardedMove(np.array([[0.7, 0, 0.05], [1.5, 0, 0.05]]), np.array([0.05])))
    finally:
        be.close()
    assert be.cid is None


def test_missing_pybullet_gives_one_line_naming_the_extra(monkeypatch, capsys):
    from actsense.engine.cli import main as cli

    monkeypatch.setitem(sys.modules, "pybullet", None)  # import pybullet -> ImportError
    with pytest.raises(ConfigError, match=r"pip install 'actsense\[physics\]'"):
        from actsense.engine.backends.physics import import_pybullet

        import_pybullet()
    code = cli.main(["run", str(TASKS / "physics" / "solid_rectangle.yaml"), "--quiet", "--log", "/dev/null"])
    err = capsys.readouterr().err.strip()
    assert code in (cli.EXIT_INVALID, cli.EXIT_FAULT)  # a clear refusal, not an internal error
    assert err.count("\n") == 0 and "actsense[physics]" in err and "Traceback" not in err


# ---------------------------------------------------------------- the normal term


def test_normal_residual_reduces_to_eq13_and_vanishes_on_the_arc():
    rng = np.random.default_rng(0)
    n = np.tile([1.0, 0.0, 0.0], (5, 1))
    d = np.tile([-np.cos(0.6), np.sin(0.6), 0.0], (5, 1))  # 34 degrees off the reversed normal
    z = rng.normal(size=(5, 3))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    eq13 = MeasurementModel(friction=0.0)
    np.testing.assert_allclose(eq13.normal_residual(z, n, d), np.linalg.norm(z - n, axis=1))
    arc, cone = MeasurementModel(friction=0.3, normal_model="arc"), MeasurementModel(friction=0.3, normal_model="cone")
    phi = np.linspace(0, np.arctan(0.3), 5)  # on the arc toward -y (against the sliding)
    on_arc = np.stack([np.cos(phi), -np.sin(phi), np.zeros(5)], axis=1)
    np.testing.assert_allclose(arc.normal_residual(on_arc, n, d), 0.0, atol=1e-12)
    np.testing.assert_allclose(cone.normal_residual(on_arc, n, d), 0.0, atol=1e-12)
    wrong_side = on_arc * [1, -1, 1]  # tilted with the sliding: friction never does that
    np.testing.assert_allclose(arc.normal_residual(wrong_side, n, d), 2 * np.sin(phi / 2), atol=1e-12)
    np.testing.assert_allclose(cone.normal_residual(wrong_side, n, d), 0.0, atol=1e-12)
    beyond = np.array([[np.cos(0.5), -np.sin(0.5), 0.0]])  # 0.5 rad: beyond atan 0.3 = 0.291
    assert arc.normal_residual(beyond, n[:1], d[:1])[0] == pytest.approx(2 * np.sin((0.5 - np.arctan(0.3)) / 2))


def test_batched_gain_likelihoods_use_the_friction_term(v_block):
    """Information gain's batched likelihoods equal the filter's with friction on (arc model)."""
    space = ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.45, -0.05, -0.5]), np.array([0.55, 0.05, 0.5]))
    ws = Workspace(np.array([0.1, -0.4, 0.005]), np.array([0.9, 0.4, 0.4]))
    actions = FaceTouches(Probe(0.005), ws, v_block, faces=6)
    mm = MeasurementModel(sigma_n=0.05, friction=0.3, normal_model="arc")
    ig = InformationGain(v_block, "exact", mm, 0.005, hypotheses=20, particles=25)
    rng = np.random.default_rng(5)
    belief = ParticleBelief(space, space.sample_uniform(30, rng), rng.normal(size=30))
    sample = ig.prepare(belief, rng)
    move = actions.candidates(belief, rng, 1)[0]
    out = ig.simulate_outcomes(move, sample.hyp_poses, sample.hyp_counts)
    assert out.contact.any()
    # tilt the simulated normals by friction-like amounts so the arc term is exercised
    out.normal[out.contact] = out.normal[out.contact] + rng.normal(scale=0.15, size=(int(out.contact.sum()), 3))
    out.normal[out.contact] /= np.linalg.norm(out.normal[out.contact], axis=1, keepdims=True)
    loglik, _ = ig.outcome_log_likelihoods(move, out, sample.poses)
    for g, u in enumerate(np.flatnonzero(out.contact)):
        obs = Observation(True, out.stop[u], out.point[u], out.normal[u], out.travelled[u])
        ref = mm.log_likelihood(v_block, "exact", move, obs, sample.poses, 0.005)[0]
        np.testing.assert_allclose(loglik[g], ref, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------- calibrate


def _sim_log(path, task_file, noise_p, noise_n, n, seed, friction=0.0):
    """A run log of n touches on the exact simulator (noise_p, noise_n) or, with friction, on the
    physics probe: start record with the true pose and the backend, one executed record per move."""
    from actsense.engine.backends.sim import SimBackend
    from actsense.engine.runlog.jsonl import RunLog
    from actsense.engine.runlog.recording import task_fingerprint
    from actsense.engine.runlog.records import BackendInfo, ExecutedRecord, Move, ObservationRecord, StartRecord

    task, _ = load_task(task_file)
    rng = np.random.default_rng(seed)
    pose = np.array([0.5 + rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), 0, 0, 0, rng.uniform(-0.4, 0.4)])
    if friction > 0:
        be = PhysicsBackend(
            task.object_model, pose, task.probe, task.workspace, rng, PhysicsSettings(friction=friction)
        )
    else:
        be = SimBackend(
            task.object_model,
            pose,
            task.probe,
            task.workspace,
            rng,
            point_noise=noise_p,
            normal_noise=noise_n,
            false_negative_rate=0.0,
        )
    log = RunLog(path)
    log.write(
        StartRecord(
            task=task.name,
            file=str(task_file),
            start="S",
            policy=None,
            true_pose=pose.tolist(),
            seed=seed,
            task_fingerprint=task_fingerprint(task),
            backend=BackendInfo(**be.describe()),
        )
    )
    try:
        for i, mv in enumerate(_moves(task, pose, n, rng)):
            obs = ObservationRecord.of(be.execute(mv))
            log.write(ExecutedRecord(i=i + 1, subtask="S", move=Move.of(mv), observation=obs, t=0.0))
    finally:
        be.close()
        log.close()
    return str(path)


def test_calibrate_recovers_the_simulators_noise(tmp_path):
    """Touches on the exact simulator with known noise: calibrate gets sigma_p and sigma_n back,
    and with no friction in the data the Gaussian normal model beats the cone and the arc."""
    from actsense.engine.tools.calibrate import calibrate

    path = TASKS / "table2" / "solid_rectangle.yaml"
    logs = [_sim_log(tmp_path / f"run{s}.jsonl", path, 0.002, 0.05, 100, s) for s in range(2)]
    cal = calibrate(logs, friction=0.3)
    assert cal["contacts"] >= 150
    # the point's distance to the face sees the noise's normal component: 2 mm RMS
    assert 0.0017 < cal["sigma_p"] < 0.0023, cal["sigma_p"]
    # ||z_n - n|| of a unit vector with 0.05 per component: about 0.05 * sqrt(2)
    assert 0.06 < cal["normal_models"]["gaussian"]["sigma_n"] < 0.08
    assert cal["best_normal_model"] == "gaussian"
    assert cal["false_contacts"] == 0


def test_calibrate_prefers_a_friction_model_on_the_physics_probe(tmp_path):
    from actsense.engine.tools.calibrate import calibrate

    path = TASKS / "table2" / "solid_rectangle.yaml"
    cal = calibrate([_sim_log(tmp_path / "phys.jsonl", path, 0, 0, 60, 7, friction=0.3)])
    assert cal["backend_friction"] == 0.3  # the start record's mu: reported, never used
    # every touch comes in 12.6 deg off the normal and sticks: mu is at least tan(12.6 deg), no more is known
    est = cal["friction_estimate"]
    assert est["value"] is None and est["interval"][1] is None and 0.2 < est["interval"][0] <= 0.3
    assert cal["friction"] == est["interval"][0] and "lower bound" in cal["friction_source"]
    assert cal["normal_angle_deg"]["p90"] < np.degrees(np.arctan(0.3)) + 2.0  # within the true cone
    assert cal["best_normal_model"] in ("arc", "cone")
    fits = cal["normal_models"]
    assert fits["arc"]["mean_log_density"] > fits["gaussian"]["mean_log_density"] + 0.5


def test_calibrate_takes_mu_from_the_logs_of_runs_with_the_physics_backend(tmp_path, capsys):
    """`actsense run` of a simulator task with `--backend physics` (friction 0.3): the start record
    names the backend and its settings; `actsense calibrate` reports that mu beside its estimate."""
    from actsense.engine.cli.main import main
    from actsense.engine.runlog.recording import read_recording
    from actsense.engine.tools.calibrate import calibrate

    task = TASKS / "table2" / "solid_rectangle.yaml"  # `backend: sim`: the task says nothing of friction
    logs = []
    for seed in (1, 2):
        log = tmp_path / f"phys{seed}.jsonl"
        words = ["run", str(task), "--backend", "physics", "--seed", str(seed), "--quiet", "--log", str(log)]
        assert main(words + ["--set", "limits.max_actions=5"]) in (0, 1)
        logs.append(str(log))
    start = read_recording(logs[0]).start
    assert start.backend.kind == "physics" and start.backend.settings["friction"] == 0.3
    assert start.backend.settings["contact_stiffness"] > 0 and "force_threshold" in start.backend.settings
    cal = calibrate(logs)
    assert cal["backend_friction"] == 0.3 and cal["friction_source"].startswith("estimated")
    assert calibrate(logs, friction=0.5)["friction"] == 0.5  # --friction overrides the estimate
    capsys.readouterr()
    assert main(["calibrate", *logs]) == 0
    assert "the logs' backend (physics backend) was set to mu = 0.3" in capsys.readouterr().out


def test_physics_driver_moves_the_probe_with_the_clients_guard():
    """`actsense serve --driver physics`: a contact is a force direction ("ft"); the client's guard
    force is the backend's threshold; a new session restarts the world (a fresh client)."""
    import threading

    from actsense.engine.link.drivers import resolve_driver

    cls = resolve_driver("physics")
    task, _ = load_task(TASKS / "physics" / "solid_rectangle.yaml")
    drv = cls(task, seed=3)
    try:
        pose = drv.true_pose
        assert drv.info.driver == "physics" and drv.info.extra["friction"] == pytest.approx(0.3)
        aim = np.array([pose[0], pose[1], 0.1 + task.probe.radius])  # the top face is at z = 0.1
        start = aim + [0.0, 0.0, 0.05]  # straight down onto it
        res = drv.guarded_move([start, aim - [0, 0, 0.01]], [0.05], 4.0, "path", threading.Event())
        assert res.outcome == "contact" and res.contact.normal_source == "ft"
        assert drv.backend.force_threshold == 4.0
        assert res.contact.normal[2] > 0.9
        old = drv.backend
        drv.begin_session()
        assert old.cid is None and drv.backend.cid is not None
    finally:
        drv.close()
