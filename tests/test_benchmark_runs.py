"""`actsense benchmark runs`: fresh `actsense run` processes timed per task and seed, and with
--against REV the same runs of another commit from a temporary worktree, alternated, with the
paired difference and whether the summaries stayed the same."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TASK = "tasks/table2/v_block.yaml"
SMALL = ["--set", "subtasks.S.particles=500", "--set", "limits.max_actions=3"]


def _bench(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "actsense.engine.cli.main", "benchmark", "runs", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def _git_ok() -> bool:
    out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True)
    return out.returncode == 0


@pytest.mark.slow
def test_against_head_times_both_sides_and_finds_the_same_runs():
    if not _git_ok():
        pytest.skip("not a git checkout")
    # the numpy path on both sides: nothing to compile in the other side's fresh caches
    env = dict(os.environ, ACTSENSE_NUMBA="0")
    out = _bench(TASK, "--seeds", "2", *SMALL, "--against", "HEAD", "--json", env=env)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["sides"] == ["this tree", "HEAD"]
    assert [(r["seed"], r["same_summary"], r["only"]) for r in res["runs"]] == [(0, True, {}), (1, True, {})]
    assert all(set(r["wall_s"]) == {"this tree", "HEAD"} and min(r["wall_s"].values()) > 0 for r in res["runs"])
    (entry,) = res["by_task"].values()
    walls = [r["wall_s"] for r in res["runs"]]
    want = sum(w["this tree"] - w["HEAD"] for w in walls) / 2
    assert entry["same_summaries"] == 2 and entry["difference_s"] == pytest.approx(want)
    worktrees = subprocess.run(["git", "-C", str(ROOT), "worktree", "list"], capture_output=True, text=True).stdout
    assert "actsense-runs-" not in worktrees  # the temporary worktree is gone


def test_an_unknown_revision_or_task_is_one_line():
    if not _git_ok():
        pytest.skip("not a git checkout")
    out = _bench(TASK, "--seeds", "1", "--against", "no-such-revision-here")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().count("\n") == 0 and "no-such-revision-here" in out.stderr, out.stderr
    out = _bench("nowhere.yaml")
    assert out.returncode == 2 and out.stderr.strip() == "actsense: error: no such task file: nowhere.yaml"


NOW = """LOCALIZED (localized) after 14 actions, 12 contacts
  estimate      x=0.5344, y=-0.0415, yaw=0.1194
  target error  0.51 mm
  refined       x=0.5339, y=-0.0417, yaw=0.1099 (12 contacts)
  path          S -> localized"""


def test_a_line_one_side_alone_prints_is_named_not_a_change():
    """A line added to the summary since the other commit ("refined") leaves the runs the same;
    a changed figure in a line both print, a changed headline, or a line printed twice do not."""
    from actsense.engine.tools.benchmarks.runs import compare_summaries

    before = "\n".join(line for line in NOW.splitlines() if "refined" not in line)
    assert compare_summaries({"this tree": NOW, "HEAD~5": before}) == (True, {"this tree": ["refined"]})
    assert compare_summaries({"this tree": NOW, "HEAD": NOW}) == (True, {})
    moved = before.replace("0.51 mm", "0.52 mm")
    assert compare_summaries({"this tree": NOW, "HEAD~5": moved}) == (False, {"this tree": ["refined"]})
    headline = before.replace("after 14 actions", "after 15 actions")
    assert compare_summaries({"this tree": NOW, "HEAD~5": headline})[0] is False
    twice = before + "\n  path          S -> localized"
    assert compare_summaries({"this tree": before, "HEAD~5": twice})[0] is False
