"""The golden runs: every bundled task x 3 seeds, the fig8 graph on the physics probe and a run
over the TCP link reproduce, move for move, what this machine's record in tests/golden/records/
holds (tests/golden/golden.py says how a record is made and when to make it again)."""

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


def test_a_record_holds_every_case_and_none_a_stale_one():
    names = {c["name"] for c in CASES}
    recs = golden.records()
    assert recs, "no golden record"
    assert any(set(r["runs"]) == names for r in recs.values())
    for file, r in recs.items():
        assert set(r["runs"]) <= names, f"{file}: cases no task makes: {sorted(set(r['runs']) - names)}"


def test_each_record_names_its_machine():
    for file, r in golden.records().items():
        assert set(r["machine"]) == set(golden.machine()), file
        assert golden.record_path(r["machine"]).name == file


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
    if case["name"] not in WANT:  # a task added on another machine: `golden.py record --missing` here
        pytest.skip(f"{case['name']} is not in this machine's golden record yet")
    assert golden.differences(case["name"], got, WANT[case["name"]]) == []
