"""The task-graph engine: arcs, backtracking, nested graphs, policies, signals, 6 DOF, drawing."""

from __future__ import annotations

import numpy as np
import pytest

from actsense.engine.cli.main import main
from actsense.engine.build.loader import load_task
from actsense.engine.runlog.jsonl import read_records
from actsense.engine.run.compose import make_run
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transfer import transfer
from conftest import TASKS

DECOUPLED = TASKS / "fig8" / "v_block_decoupled.yaml"
FAST = ["subtasks.S2.particles=30000"]


def test_decoupled_run_goes_s1_s2_and_localizes():
    task, _ = load_task(DECOUPLED, FAST)
    res = make_run(task, seed=3).run()
    assert res.path[0] == "S1" and res.path[-1] == "localized" and "S2" in res.path
    assert res.localized and res.target_error_m < 0.01


def test_backtracking_s2_s1_s2(tmp_path):
    """An operator signal sends S2 back to S1; S1's next contact brings it back to S2."""
    task, _ = load_task(
        DECOUPLED,
        FAST
        + [
            "arcs=[{from: S1, to: S2, when: contact, transfer: lift},"
            " {from: S2, to: S1, when: {signal: recheck}, transfer: project},"
            " {from: S2, to: localized, when: {mass_within: {radius: 0.005, at_least: 0.8}}},"
            " {from: '*', to: failed, when: {time_over: 400}}]",
        ],
    )
    run = make_run(task, seed=2, log_path=tmp_path / "r.jsonl", signals=[(0.0, "recheck")])
    res = run.run()
    run.log.close()
    assert res.path[:4] == ["S1", "S2", "S1", "S2"], res.path
    assert res.final_state == "localized"
    arcs = [r for r in read_records(tmp_path / "r.jsonl") if r.type == "arc"]
    assert [(a.from_, a.to) for a in arcs][:3] == [("S1", "S2"), ("S2", "S1"), ("S1", "S2")]
    assert arcs[1].event == "signal=recheck"


def test_backtracking_on_misses_in_a_row():
    """A touch budget of one miss forces S2 -> S1 whenever S2 misses."""
    task, _ = load_task(DECOUPLED, FAST + ["arcs.2.when={misses_in_a_row: 1}"])
    for seed in range(6):
        res = make_run(task, seed=seed).run()
        if "S1" in res.path[1:]:
            i = res.path.index("S1", 1)
            assert res.path[i - 1] == "S2"
            return
    pytest.fail("no seed missed in S2")


def test_six_dof_run():
    path = TASKS / "examples" / "angle_block_6dof.yaml"
    task, _ = load_task(path, ["subtasks.S6.particles=30000"])
    res = make_run(task, seed=1).run()
    assert "S6" in res.path
    assert set(res.estimate) == {"x", "y", "z", "roll", "pitch", "yaw"}
    assert res.final_state in ("localized", "failed")
    assert res.localized and res.target_error_m < 0.008


def _nested_text(inner: str) -> str:
    return f"""version: 1
object: {{mesh: ../../tasks/meshes/v_block.stl, target: [0.0, 0.0, 0.025]}}
scene: {{workspace: {{x: [0.0, 1.0], y: [-0.5, 0.5], z: [0.0, 0.4]}}}}
spaces:
  C1: {{x: [0.45, 0.55], y: [-0.05, 0.05]}}
  C2: {{x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-0.5, 0.5]}}
subtasks:
  COARSE: {{space: C1, model: {{bounding_cylinder: object}}, actions: zigzag, selection: sequential}}
  FINE:
    graph:
{inner}
arcs:
  - {{from: COARSE, to: FINE, when: contact}}
  - {{from: FINE, to: localized, when: {{finished: localized}}}}
  - {{from: "*", to: failed, when: {{actions_over: 60}}}}
start: COARSE
"""


INNER = """      subtasks:
        A: {space: C2, particles: 10000, actions: {face_touches: {faces: 6}}}
        B: {space: C2, particles: 10000, actions: {face_touches: {faces: 6}}}
      arcs:
        - {from: A, to: B, when: {actions_over: 2}}
        - {from: B, to: localized, when: {mass_within: {radius: 0.005, at_least: 0.8}}}
      start: A"""


def test_nested_graph_inline(tmp_path):
    d = tmp_path / "a" / "b"
    d.mkdir(parents=True)
    p = d / "nested.yaml"
    p.write_text(_nested_text(INNER).replace("../../tasks", str(TASKS)))
    task, _ = load_task(p)
    assert set(task.subtasks) == {"COARSE", "FINE.A", "FINE.B"}
    res = make_run(task, seed=4).run()
    assert res.path[:3] == ["COARSE", "FINE.A", "FINE.B"]
    assert res.path[-2:] == ["FINE.localized", "localized"]
    assert res.localized


def test_nested_graph_from_file_and_its_errors(tmp_path, capsys):
    inner = tmp_path / "inner.yaml"
    inner.write_text(f"""version: 1
object: {{mesh: {TASKS}/meshes/v_block.stl, target: [0.0, 0.0, 0.025]}}
scene: {{workspace: {{x: [0.0, 1.0], y: [-0.5, 0.5], z: [0.0, 0.4]}}}}
spaces:
  C2: {{x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-0.5, 0.5]}}
subtasks:
  A: {{space: C2, particles: 10000, actions: {{face_touches: {{faces: 6}}}}}}
""")
    outer = tmp_path / "outer.yaml"
    outer.write_text(_nested_text("      file: inner.yaml").replace("../../tasks", str(TASKS)))
    task, _ = load_task(outer)
    assert "FINE.A" in task.subtasks
    assert make_run(task, seed=1).run().localized
    inner.write_text(inner.read_text().replace("space: C2", "space: C9"))
    assert main(["validate", str(outer)]) == 2
    out = capsys.readouterr().out
    assert f"{inner}:7:" in out and "unknown space 'C9'" in out


def test_policies_restrict_the_path(tmp_path):
    p = tmp_path / "p.yaml"
    text = (TASKS / "fig8" / "v_block_decoupled.yaml").read_text().replace("../meshes", str(TASKS / "meshes"))
    text += "policies:\n  coarse_only: [S1]\n  full: [S1, S2]\ndefault_policy: full\n"
    p.write_text(text)
    task, _ = load_task(p, FAST + ["limits.max_actions=8"])
    res = make_run(task, seed=1, policy="coarse_only").run()
    assert res.policy == "coarse_only" and "S2" not in res.path and res.final_state == "failed"
    res = make_run(task, seed=1).run()
    assert res.policy == "full" and "S2" in res.path
    assert main(["run", str(p), "--policy", "nope", "--quiet"]) == 2


def test_transfer_lift_and_project_keep_shared_marginals(rng):
    c2 = ConfigurationSpace("C2", ("x", "y"), np.array([0.0, 0.0]), np.array([1.0, 1.0]))
    c3 = ConfigurationSpace("C3", ("x", "y", "yaw"), np.array([0.0, 0.0, -np.pi]), np.array([1.0, 1.0, np.pi]))
    parts = np.column_stack([rng.normal(0.3, 0.01, 20000), rng.normal(0.7, 0.02, 20000)])
    b2 = ParticleBelief(c2, parts, np.zeros(20000))
    b3 = transfer(b2, c3, 30000, rng, "lift")
    assert b3.particles.shape == (30000, 3)
    assert b3.estimate()[:2] == pytest.approx([0.3, 0.7], abs=2e-3)
    assert np.std(b3.particles[:, 2]) == pytest.approx(2 * np.pi / np.sqrt(12), rel=0.03)  # uniform yaw
    back = transfer(b3, c2, 10000, rng, "project")
    assert back.estimate() == pytest.approx([0.3, 0.7], abs=2e-3)
    assert np.std(back.particles[:, 1]) == pytest.approx(0.02, rel=0.1)
    with pytest.raises(ValueError):
        transfer(b3, c2, 100, rng, "lift")


def test_zigzag_sweeps_stay_in_the_workspace_and_cover_the_region():
    task, _ = load_task(DECOUPLED)
    s1 = task.subtasks["S1"]
    lines = s1.actions.lines
    assert len(lines) >= 3
    for move in lines:
        task.workspace.check(move)
        assert move.retract == "up"
    offsets = sorted(m.aim["offset"] for m in lines)
    spacing = np.diff(offsets)
    assert np.all(spacing <= task.object_model.min_width + 2 * task.probe.radius)


@pytest.mark.parametrize("fmt", ["mermaid", "dot"])
def test_graph_command_marks_the_path(fmt, tmp_path, capsys):
    task, _ = load_task(DECOUPLED, FAST)
    run = make_run(task, seed=3, log_path=tmp_path / "r.jsonl")
    run.run()
    run.log.close()
    assert main(["graph", str(DECOUPLED), "--format", fmt, "--log", str(tmp_path / "r.jsonl")]) == 0
    out = capsys.readouterr().out
    if fmt == "mermaid":
        assert out.startswith("stateDiagram-v2") and "S1 --> S2 : contact [lift]" in out
        assert "class S2 visited" in out
    else:
        assert "digraph taskgraph" in out
        assert 'S1 -> S2 [label="contact [lift]", color="#c07000"' in out
        assert 'S2 -> S1 [label="misses_in_a_row: 4 [project]"]' in out


def test_graph_png(tmp_path):
    import shutil

    if shutil.which("dot") is None:
        pytest.skip("Graphviz's dot is not installed")
    out = tmp_path / "g.png"
    assert main(["graph", str(DECOUPLED), "--format", "png", "-o", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_building_decides_the_kernel_without_changing_the_shared_model():
    """The grid a subtask asks for is on the model its primitives share, not on the task's object
    (nor on the next task loaded from the same mesh)."""
    from actsense.engine.build.task import Kernel, choose_kernel

    grid, _ = load_task(DECOUPLED, [*FAST, "subtasks.S2.geometry=grid", "subtasks.S2.grid_resolution=64"])
    s2 = grid.subtasks["S2"]
    assert s2.geometry == "grid" and s2.model.grid_resolution == 64
    assert grid.object_model.grid_resolution is None and s2.model is not grid.object_model
    assert choose_kernel(grid.spec.subtasks["S2"], grid.object_model) == Kernel("grid", 64)
    exact, _ = load_task(DECOUPLED, [*FAST, "subtasks.S2.geometry=exact"])
    assert exact.subtasks["S2"].geometry == "exact" and exact.subtasks["S2"].model.grid_resolution is None
    assert choose_kernel(exact.spec.subtasks["S2"], exact.object_model) == Kernel("exact")


def test_a_run_an_arc_sends_to_failed_names_the_arc(tmp_path):
    """A run that ends `failed` by a graph arc (here: more than two actions) says which, and from
    which subtask, in its reason; it is not an empty reason."""
    text = (TASKS / "table2" / "v_block.yaml").read_text().replace("../meshes/", f"{TASKS / 'meshes'}/")
    text += (
        "arcs:\n"
        "  - {from: S, to: localized, when: {mass_within: {radius: 0.005, at_least: 0.8}}}\n"
        '  - {from: "*", to: failed, when: {actions_over: 2}}\n'
        "start: S\n"
    )
    path = tmp_path / "short.yaml"
    path.write_text(text)
    res = make_run(load_task(path, ["subtasks.S.particles=5000"])[0], seed=1).run()
    assert res.final_state == "failed" and res.actions == 2
    assert res.reason == "subtask S: actions_over=2 (arc S -> failed)"
