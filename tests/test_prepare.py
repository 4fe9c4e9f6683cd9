"""Compilation and geometry builds happen before the clock starts, never inside a run."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

TASK = Path(__file__).resolve().parent.parent / "tasks" / "fig8" / "v_block_decoupled.yaml"

SCRIPT = r"""
import json, sys
from actsense.engine.build.loader import load_task
from actsense.engine.run.compose import make_run
from actsense.primitives.geometry import cache, compiled

task, _ = load_task(sys.argv[1], ["subtasks.S2.particles=5000", "limits.max_actions=6"])
run = make_run(task, 4, compute_slowdown=0.0)          # prepares the task
loops = compiled._loops()
def signatures():
    if not loops:
        return {}
    return {n: len(getattr(loops, n).signatures) for n in dir(loops) if hasattr(getattr(loops, n), "signatures")}
before, structures = signatures(), set(cache._MEMORY)
res = run.run()
print(json.dumps({"before": before, "after": signatures(), "new_structures": len(set(cache._MEMORY) - structures),
                  "actions": res.actions, "path": res.path}))
"""


def test_a_run_compiles_and_builds_nothing():
    """In a fresh process: after make_run (which prepares the task) the run itself compiles no
    numba specialisation and builds no geometry structure."""
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(TASK)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["actions"] >= 2 and "S2" in r["path"]  # the run used both subtasks' kernels
    assert r["new_structures"] == 0
    assert r["after"] == r["before"], "a kernel was compiled inside the run"


def test_the_notice_names_what_is_built_once(tmp_path, monkeypatch):
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.prepare import prepare_task
    from actsense.primitives.geometry import cache

    monkeypatch.setenv("ACTSENSE_CACHE_DIR", str(tmp_path))
    cache.clear_memory_cache()
    task, _ = load_task(TASK, ["subtasks.S2.particles=5000"])
    first, second = io.StringIO(), io.StringIO()
    r1 = prepare_task(task, out=first)
    assert "v_block.stl" in first.getvalue() and first.getvalue().count("\n") == 1
    assert r1["built"]
    cache.clear_memory_cache()
    task2, _ = load_task(TASK, ["subtasks.S2.particles=5000"])
    r2 = prepare_task(task2, out=second)  # everything on disk now: silent
    assert second.getvalue() == "" and r2["built"] == [] and not r2["compiled"]


def test_the_decision_kernels_are_compiled_only_for_a_task_that_computes_a_gain(tmp_path, monkeypatch):
    """The fused decision pass takes longer to compile than every other kernel together: a task
    whose selectors compute no information gain neither compiles it nor announces it; the first
    task that does, does both (a marker per group keeps the notice truthful)."""
    from actsense.engine.build.loader import load_task
    from actsense.engine.run import prepare
    from actsense.primitives.geometry import compiled

    root = TASK.parent.parent
    random_task = load_task(root / "table2" / "v_block.yaml", ["subtasks.S.particles=2000"])[0]
    gain_task = load_task(root / "table3" / "v_block_entropy.yaml")[0]
    assert prepare.kernel_groups(random_task) == ("geometry",)
    assert prepare.kernel_groups(gain_task) == ("geometry", "decision")

    monkeypatch.setenv("ACTSENSE_CACHE_DIR", str(tmp_path))  # no marker: nothing compiled yet
    monkeypatch.setattr(prepare, "_WARM", set())
    warmed = []
    real = compiled.warm_up
    # the groups this process warms as a whole (a compiling process's share, loaded as it ends, is not one)
    monkeypatch.setattr(
        compiled,
        "warm_up",
        lambda groups=compiled.GROUPS, kernels=None: (
            (kernels is None and warmed.append(groups)) or real(groups, kernels)
        ),
    )
    first, second, third = io.StringIO(), io.StringIO(), io.StringIO()
    prepare.prepare_task(random_task, out=first)
    assert warmed == [("geometry",)]
    assert "the numba geometry kernels" in first.getvalue() and "decision" not in first.getvalue()
    prepare.prepare_task(gain_task, out=second)
    assert warmed[1:] == [("decision",)] and "the numba decision kernels" in second.getvalue()
    monkeypatch.setattr(prepare, "_WARM", set())  # a new process: the markers say it is all done
    r = prepare.prepare_task(gain_task, out=third)
    assert warmed[2:] == [("geometry", "decision")] and not r["compiled"] and "numba" not in third.getvalue()


def test_the_rotations_of_tilted_poses_are_compiled_only_for_a_task_that_can_tilt(tmp_path):
    """A part resting flat (yaw-only frames in every space) neither compiles nor announces the
    rotations of roll and pitch; a task with a 6-DOF space or a face DOF asks for them, and
    a flat run never calls them (their dispatchers stay without a compiled version there)."""
    import subprocess
    import sys

    from actsense.engine.build.loader import load_task
    from actsense.engine.run import prepare

    root = TASK.parent.parent
    flat = load_task(root / "table2" / "v_block.yaml", ["subtasks.S.particles=2000"])[0]
    decoupled = load_task(root / "fig8" / "v_block_decoupled.yaml")[0]
    tilted = load_task(root / "examples" / "tilted_6dof_flat.yaml")[0]
    any_face = load_task(root / "examples" / "any_face_v_block.yaml")[0]
    assert prepare.kernel_groups(flat) == ("geometry",)
    assert "tilted" not in prepare.kernel_groups(decoupled)
    assert "tilted" in prepare.kernel_groups(tilted) and "tilted" in prepare.kernel_groups(any_face)
    probe = (
        "import sys; from actsense.engine.cli.main import main; "
        "main(['run', sys.argv[1], '--seed', '1', '--quiet', '--log', sys.argv[2], "
        "'--set', 'subtasks.S.particles=2000', '--set', 'limits.max_actions=4']); "
        "from actsense.primitives.geometry import compiled; loops = compiled._loops(); "
        "print([len(loops._rotation_fill.signatures), len(loops._frame_rotate.signatures), "
        "len(loops._weighted_sum.signatures)])"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe, str(root / "table2" / "v_block.yaml"), str(tmp_path / "run.jsonl")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[0, 0, 1]"
