"""The golden runs: every bundled task x 3 seeds, the fig8 graph on the physics probe and a run
over the TCP link reproduce, move for move, what tests/golden/runs.json recorded
(tests/golden/golden.py says how it was recorded and when to record it again)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "golden"))
import golden  # noqa: E402

WANT = golden.load()
CASES = golden.cases()
#: the tasks whose runs take longest: marked slow, so pytest-xdist starts them first
LONG_TASKS = {
    "tasks/examples/tilted_6dof_flat.yaml",
    "tasks/fig8/v_block_flat.yaml",
    "tasks/examples/any_face_v_block.yaml",
    "tasks/physics/fig8_v_block_decoupled.yaml",
}


def test_golden_file_holds_every_case():
    assert sorted(WANT) == sorted(c["name"] for c in CASES)


def test_the_recorded_machine_is_named():
    want = golden.recorded_machine()
    assert want is not None and set(want) == set(golden.machine())


@pytest.mark.parametrize(
    "case", [pytest.param(c, id=c["name"], marks=[pytest.mark.slow] if c["task"] in LONG_TASKS else []) for c in CASES]
)
def test_golden_run_is_unchanged(case):
    if case["task"].startswith("tasks/physics/"):
        pytest.importorskip("pybullet")
    got = golden.run_case(case)
    assert got["steps"], "the run made no move"
    end = got["end"]
    assert end["path"][-1] == end["final_state"] and end["localized"] == (end["final_state"] == "localized")
    why = golden.other_machine()
    if why:  # the run still ran and ended consistently; bit-exactness holds only where it was recorded
        pytest.skip(f"{why}: not compared bit for bit")
    assert golden.differences(case["name"], got, WANT[case["name"]]) == []
