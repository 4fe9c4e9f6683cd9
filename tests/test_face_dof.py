"""The resting face as a discrete DOF: the space, the belief, the transfer, validate's checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from actsense.engine.build import mesh_facts
from actsense.engine.build.faces import face_choice
from actsense.engine.build.loader import check_file, load_task
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.spaces import ConfigurationSpace, Faces
from actsense.primitives.transfer import transfer
from actsense.primitives.transforms import pose_matrices, to_world_frame
from conftest import ROOT

MESH = ROOT / "tasks" / "meshes" / "v_block.stl"

TASK = """\
version: 1
name: face_test
object:
  mesh: {mesh}
  target: [0.0, 0.0, 0.025]
scene:
  table_height: 0.02
  workspace: {{x: [0.1, 0.9], y: [-0.4, 0.4], z: [0.0, 0.4]}}
spaces:
  C: {{x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-3.1416, 3.1416], face: {face}}}
subtasks:
  S:
    space: C
    particles: 40000
    model: object
    actions: {{face_touches: {{faces: 6}}}}
    inference: {{particle_filter: {{sigma_p: 0.005, sigma_n: 0.1}}}}
    selection: random
arcs:
  - {{from: S, to: localized, when: mass_within}}
"""


@pytest.fixture(scope="module")
def model() -> ObjectModel:
    return ObjectModel.from_file(MESH)


def _space(model: ObjectModel, numbers=None, table: float = 0.0) -> ConfigurationSpace:
    transforms, probs = model.stable_poses
    numbers = np.arange(1, len(probs) + 1) if numbers is None else np.asarray(numbers)
    faces = Faces(numbers, probs[numbers - 1], transforms[numbers - 1], model.face_groups[numbers - 1] + 1)
    low = np.array([0.4, -0.1, -np.pi, numbers.min() - 0.5])
    high = np.array([0.6, 0.1, np.pi, numbers.max() + 0.5])
    return ConfigurationSpace("C", ("x", "y", "yaw", "face"), low, high, fixed={"z": table}, faces=faces)


def _write(tmp_path, face: str) -> str:
    path = tmp_path / "task.yaml"
    path.write_text(TASK.format(mesh=MESH, face=face))
    return str(path)


def test_full_poses_match_the_looped_composition(model):
    """Trans(x, y, z0) Rz(yaw) S_f, vectorised, against a loop over particles; the part rests on
    the table with its centre of mass over (x, y)."""
    space = _space(model, table=0.02)
    x = space.sample_uniform(300, np.random.default_rng(1))
    got = pose_matrices(space.full_poses(x))
    transforms = model.stable_poses[0]
    com = model.mesh.center_mass
    for i in range(len(x)):
        c, s = np.cos(x[i, 2]), np.sin(x[i, 2])
        ref = np.array([[c, -s, 0, x[i, 0]], [s, c, 0, x[i, 1]], [0, 0, 1, 0.02], [0, 0, 0, 1]])
        ref = ref @ transforms[int(x[i, 3]) - 1]
        np.testing.assert_allclose(got[i], ref, atol=1e-12)
        np.testing.assert_allclose((ref[:3, :3] @ com + ref[:3, 3])[:2], x[i, :2], atol=1e-9)
    lowest = to_world_frame(model.mesh.vertices, space.full_poses(x))[:, :, 2].min(axis=1)
    np.testing.assert_allclose(lowest, 0.02, atol=1e-9)


def test_from_full_poses_inverts_full_poses(model):
    space = _space(model)
    x = space.sample_uniform(2000, np.random.default_rng(2))
    back = space.from_full_poses(space.full_poses(x))
    np.testing.assert_array_equal(back[:, 3], x[:, 3])
    assert np.abs(space.difference(back, x)).max() < 1e-9


def test_faces_drawn_with_their_prior(model):
    """Seeded: each face's share of 60000 draws within 4 binomial standard deviations."""
    space = _space(model)
    draws = space.sample_uniform(60000, np.random.default_rng(3))[:, 3].astype(int)
    share = np.bincount(draws, minlength=7)[1:] / len(draws)
    prior = space.faces.prior
    assert np.all(np.abs(share - prior) <= 4 * np.sqrt(prior * (1 - prior) / len(draws)) + 1e-12)


def test_restricted_faces_and_complexity(model):
    space = _space(model, [1, 3])
    assert set(space.sample_uniform(500, np.random.default_rng(4))[:, 3]) <= {1.0, 3.0}
    clipped = space.clip(np.array([[0.5, 0.0, 0.0, 2.2], [0.5, 0.0, 0.0, 0.7]]))
    np.testing.assert_array_equal(clipped[:, 3], [3.0, 1.0])
    plain = ConfigurationSpace("P", ("x", "y", "yaw"), space.low[:3], space.high[:3])
    assert space.complexity() == pytest.approx(2 * plain.complexity())


def test_estimate_is_the_weighted_mode_face_and_its_mean(model):
    space = _space(model)
    parts = np.array([[0.50, 0.0, 0.1, 1], [0.52, 0.0, 0.3, 1], [0.45, 0.05, -2.0, 2], [0.46, 0.05, -2.0, 5]])
    belief = ParticleBelief(space, parts, np.log([0.3, 0.3, 0.35, 0.05]))
    est = belief.estimate()
    assert est[3] == 1  # 0.6 on face 1 against 0.35 on face 2
    np.testing.assert_allclose(est[:3], [0.51, 0.0, 0.2], atol=1e-12)
    assert belief.face_estimate() == (1, pytest.approx(0.6))
    assert space.as_dict(est)["face"] == 1


def test_faces_alike_to_touch_count_together(model):
    """The v-block's two side faces (3, 4) are one face turned by its half-turn symmetry: their
    mass adds up, and the stop rule counts both."""
    assert model.face_groups[2] == model.face_groups[3]
    space = _space(model)
    truth = np.array([[0.5, 0.0, 0.4, 3]])
    pose = space.full_poses(truth)
    # the same surface on face 4: find its yaw by matching the target point under a turn
    cand = np.column_stack([np.full(720, 0.5), np.zeros(720), np.linspace(-np.pi, np.pi, 720), np.full(720, 4)])
    pts = model.mesh.vertices[::7]
    err = np.abs(to_world_frame(pts, space.full_poses(cand)) - to_world_frame(pts, pose)).max(axis=(1, 2))
    parts = np.vstack([truth, cand[np.argmin(err)], [[0.45, 0.05, 0.0, 1]]])
    belief = ParticleBelief(space, parts, np.log([0.4, 0.35, 0.25]))
    face, mass = belief.face_estimate()
    assert face == 3 and mass == pytest.approx(0.75)
    target = np.array([0.0, 0.0, 0.025])
    assert belief.mass_within(target, 0.005) == pytest.approx(0.75)


def test_mass_within_counts_only_the_estimated_face(model):
    space = _space(model)
    parts = np.array([[0.5, 0.0, 0.0, 1], [0.5, 0.0, 0.0, 1], [0.5, 0.0, 0.0, 2]])
    belief = ParticleBelief(space, parts, np.log([0.45, 0.3, 0.25]))
    assert belief.mass_within(np.array([0.0, 0.0, 0.025]), 0.005) == pytest.approx(0.75)


def test_jitter_never_moves_the_face(tmp_path):
    task, _ = load_task(_write(tmp_path, "any"))
    sub = task.subtasks["S"]
    rng = np.random.default_rng(5)
    belief = ParticleBelief.uniform(sub.space, 4000, rng)
    belief = ParticleBelief(sub.space, belief.particles, rng.normal(size=belief.n))
    after = sub.inference.resample(belief, rng)
    assert set(np.unique(after.particles[:, 3])) <= set(sub.space.faces.numbers.astype(float))
    moved = sub.inference.predict(after, True, rng)
    np.testing.assert_array_equal(moved.particles[:, 3], after.particles[:, 3])
    assert sub.inference.jitter_sigma(belief, belief.particles)[3] == 0.0


def test_transfer_keeps_restricts_and_marginalises_the_face(model):
    rng = np.random.default_rng(6)
    space = _space(model)
    parts = space.sample_uniform(3000, rng)
    parts[:, 3] = np.where(np.arange(3000) < 2000, 2, 5)
    belief = ParticleBelief(space, parts, np.zeros(3000))
    kept = transfer(belief, space, 1000, rng)
    assert set(kept.particles[:, 3]) == {2.0, 5.0}
    only = transfer(belief, _space(model, [5, 6]), 1000, rng)
    assert set(only.particles[:, 3]) == {5.0}
    plain = ConfigurationSpace("P", ("x", "y"), space.low[:2], space.high[:2])
    flat = transfer(belief, plain, 1000, rng, mode="project")
    assert flat.particles.shape == (1000, 2)
    back = transfer(flat, space, 1000, rng, mode="lift")
    assert set(back.particles[:, 3]) <= set(space.faces.numbers.astype(float))


def test_face_choice_rules():
    probs = [0.5, 0.3, 0.2]
    assert face_choice("any", probs) == ([1, 2, 3], [0.5, 0.3, 0.2])
    numbers, prior = face_choice([3, 1], probs)
    assert numbers == [1, 3] and prior == pytest.approx([0.5 / 0.7, 0.2 / 0.7])
    assert face_choice({2: 3.0, 1: 1.0}, probs) == ([1, 2], [0.25, 0.75])
    with pytest.raises(ValueError, match="face 4 is out of range: the part has 3 stable poses"):
        face_choice([1, 4], probs)
    with pytest.raises(ValueError, match="there is no face to choose"):
        face_choice("any", [1.0])
    with pytest.raises(ValueError, match="sum to 0"):
        face_choice({1: 0.0, 2: 0.0}, probs)


def _diags(path):
    _, diags = check_file(path)
    return [(d.severity, d.line, d.message) for d in diags]


def test_validate_reports_face_problems_at_their_line(tmp_path, monkeypatch):
    assert [d for d in _diags(_write(tmp_path, "any")) if d[0] == "error"] == []
    errors = [d for d in _diags(_write(tmp_path, "[1, 9]")) if d[0] == "error"]
    assert errors == [("error", 10, "space C: face 9 is out of range: the part has 6 stable poses (numbers 1 to 6)")]
    warned = [d for d in _diags(_write(tmp_path, "{1: 3, 2: 1}")) if "face" in d[2]]
    assert warned and warned[0][0] == "warning" and "sum to 4" in warned[0][2]
    path = tmp_path / "task.yaml"
    path.write_text(path.read_text().replace("face: {1: 3, 2: 1}}", "face: any, z: [0, 0.1]}"))
    assert any(d[0] == "error" and "z comes from the face" in d[2] for d in _diags(str(path)))
    monkeypatch.setattr("actsense.engine.build.checks.stable_pose_probabilities", lambda *a: [1.0])
    errors = [d for d in _diags(_write(tmp_path, "any")) if d[0] == "error"]
    assert errors and errors[0][1] == 10 and "1 stable pose: there is no face to choose" in errors[0][2]


def test_stable_pose_probabilities_are_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("ACTSENSE_CACHE_DIR", str(tmp_path))
    first = mesh_facts.stable_pose_probabilities(MESH)
    assert list((tmp_path / "mesh-facts").glob("*.stable.json"))
    monkeypatch.setattr(mesh_facts, "load_object", lambda *a, **k: pytest.fail("loaded again"))
    assert mesh_facts.stable_pose_probabilities(MESH) == first


def test_bundled_any_face_graph_validates_and_ends_on_the_right_face():
    from actsense.engine.run.compose import make_run

    path = ROOT / "tasks" / "examples" / "any_face_v_block.yaml"
    assert [d for d in check_file(path)[1] if d.severity == "error"] == []
    task, _ = load_task(path)
    r = make_run(task, 2).run().to_dict()
    assert r["localized"] and r["path"][0] == "FACE" and "POSE" in r["path"]
    assert r["face"]["right"] and r["face"]["true"] == r["face"]["estimate"]
    assert r["target_error_m"] < 0.005


def test_face_touches_judge_up_in_the_estimated_pose(tmp_path):
    """On a space with a face, a patch is offered by where it looks in the estimated pose: a
    touch never starts below the part's top looking down."""
    task, _ = load_task(_write(tmp_path, "[3]"))
    sub = task.subtasks["S"]
    belief = ParticleBelief.uniform(sub.space, 2000, np.random.default_rng(7))
    moves = sub.actions.candidates(belief, np.random.default_rng(8), 40)
    assert moves
    T = pose_matrices(belief.estimate_pose()[None])[0]
    for m in moves:
        k = m.aim["face"]
        assert (T[:3, :3] @ sub.actions.patches[k].normal)[2] >= -0.3
        assert abs((T[:3, :3] @ sub.actions.patches[k].normal)[2]) <= 0.5  # sides_only by default


def test_bench_summary_counts_wrong_faces():
    from actsense.engine.experiments.summary import face_counts, format_table, summarize

    def run(seed, localized, right):
        face = {"estimate": 1, "right": right}
        t = {"total_s": 10.0, "execution_s": 9.0, "compute_s": 1.0}
        return {
            "seed": seed, "localized": localized, "target_error_m": 0.001, "compute_per_action_s": [0.01],
            "second_contact_s": 2.0, "actions": 5, "contacts": 4, "time": t, "recoveries": 0, "face": face,
        }  # fmt: skip

    runs = [run(0, True, True), run(1, True, False), run(2, False, False)]
    assert face_counts(runs) == {"localized_right_face": 1, "localized_wrong_face": 1, "wrong_face_seeds": [1]}
    assert face_counts([{**r, "face": None} for r in runs]) == {}
    s = summarize({"task": "t", "file": "f", "runs": runs})
    assert "2/3 (1 wrong face)" in format_table([s])


def test_particle_warning_counts_every_face(tmp_path):
    path = tmp_path / "task.yaml"
    path.write_text(TASK.format(mesh=MESH, face="any").replace("particles: 40000", "particles: 5000"))
    warned = [d[2] for d in _diags(str(path)) if d[0] == "warning" and "complexity" in d[2]]
    assert warned and "301,594 cells" in warned[0]  # 20 x 20 x 125.7 (yaw) x 6 faces


def test_the_robot_link_carries_the_face_unchanged(tmp_path):
    """The any-face graph over loopback TCP (serve --driver sim, the face given by --true-pose)
    makes the same run as in process: the wire needs nothing new, its contract is poses."""
    import json
    import subprocess
    import sys

    from actsense.engine.run.compose import make_run
    from serving import serving

    path = ROOT / "tasks" / "examples" / "any_face_v_block.yaml"
    seed, truth = 2, "x=0.49,y=0.02,yaw=0.7,face=3"
    words = ["--seed", str(seed), "--true-pose", truth]
    with serving(["--driver", "sim", "--task", str(path), *words], ROOT) as (address, _):
        out = subprocess.run(
            [sys.executable, "-m", "actsense.engine.cli.main", "run", str(path), "--backend", f"tcp://{address}"]
            + words
            + ["--json", "--quiet", "--log", str(tmp_path / "remote.jsonl")],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=600,
        )
        assert out.returncode == 0, out.stderr
        remote = json.loads(out.stdout)
    local = make_run(load_task(path)[0], seed, true_pose={"x": 0.49, "y": 0.02, "yaw": 0.7, "face": 3}).run().to_dict()
    assert remote["face"]["true"] == 3 and remote["face"] == local["face"]
    assert remote["estimate"] == local["estimate"] and remote["actions"] == local["actions"]
    assert remote["localized"] and remote["face"]["right"]


def test_plot_titles_and_the_report_name_the_face(tmp_path):
    """`actsense plot` frames name the estimated face after each action and, on the last, the
    face the run ended on; `actsense report` has a resting-face table for a task with a face."""
    pytest.importorskip("matplotlib")
    from actsense.engine.experiments import executor
    from actsense.engine.experiments.plot import RunPictures, draw_frame, pyplot
    from actsense.engine.experiments.report import build_report
    from actsense.engine.experiments.results import write_results
    from actsense.engine.experiments.trials import Trial

    path = ROOT / "tasks" / "examples" / "any_face_v_block.yaml"
    fast = ("subtasks.FACE.particles=4000", "subtasks.POSE.particles=8000")
    trials = [
        Trial(file=str(path), seed=s, settings=(("compute_slowdown", 0.0),), base_overrides=fast,
              log_dir=str(tmp_path), index=i)
        for i, s in enumerate((2, 3))
    ]  # fmt: skip
    rows = []
    executor.run(trials, rows.append, workers=1)
    assert all(r["error"] is None for r in rows), [r["error"] for r in rows]
    row = min(rows, key=lambda r: r["seed"])
    plt = pyplot()
    pics = RunPictures(row["log"])
    extent = pics.extent()
    titles = []
    for i in (0, len(pics.actions) - 1):
        fig = draw_frame(plt, pics, i, extent, 0.06)
        titles.append(fig.axes[0].get_title())
        plt.close(fig)
    assert "resting face " in titles[0] and "the run ended" not in titles[0]
    face = pics.end.face
    assert f"the run ended: {pics.end.final_state}, resting face {face.estimate} (" in titles[1]
    assert ("the right face" in titles[1]) == bool(face.right)

    write_results(tmp_path / "r.parquet", rows)
    build_report([str(tmp_path / "r.parquet")], tmp_path / "report")
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## The resting face" in md
    section = md.split("## The resting face", 1)[1]
    line = next(x for x in section.splitlines() if x.startswith("| any_face_v_block"))
    localized = sum(r["localized"] for r in rows)
    faces = [json.loads(r["face"]) if isinstance(r["face"], str) else r["face"] for r in rows]
    right = sum(bool(r["localized"] and f["right"]) for r, f in zip(rows, faces))
    assert f"| 2 | {localized} | {right} | {localized - right} |" in line
