"""Seeded end-to-end runs in the simulator, and every bundled task file."""

from __future__ import annotations

import json

import pytest

from actsense.engine.cli.main import main
from actsense.engine.build.loader import check_file, load_task
from actsense.engine.runlog.jsonl import read_records
from actsense.engine.run.compose import make_run
from conftest import TASKS

TASK_FILES = sorted(p for p in TASKS.rglob("*.yaml"))


def test_seeded_run_localizes_v_block(tmp_path):
    task, _ = load_task(TASKS / "table2" / "v_block.yaml")
    run = make_run(task, seed=1, log_path=tmp_path / "run.jsonl")
    result = run.run()
    run.log.close()
    assert result.localized
    assert result.target_error_m < 0.005
    assert result.mass_within >= 0.8
    records = read_records(tmp_path / "run.jsonl")
    actions = [r for r in records if r.type == "action"]
    assert len(actions) == result.actions == len([r for r in records if r.type == "executed"])
    assert records[0].type == "start" and records[-1].type == "end"
    assert records[0].backend.kind == "sim" and records[0].backend.settings["point_noise"] > 0
    for r in actions:
        assert 1.0 <= r.belief.ess <= task.subtasks["S"].particles


def test_same_seed_same_run():
    task, _ = load_task(TASKS / "table2" / "v_block.yaml", ["subtasks.S.particles=3000"])
    a = make_run(task, seed=7).run()
    task, _ = load_task(TASKS / "table2" / "v_block.yaml", ["subtasks.S.particles=3000"])
    b = make_run(task, seed=7).run()
    assert a.estimate == b.estimate
    assert a.actions == b.actions and a.true_pose == b.true_pose
    assert a.time["execution_s"] == b.time["execution_s"]


def test_given_true_pose_is_used():
    task, _ = load_task(TASKS / "table2" / "solid_rectangle.yaml")
    run = make_run(task, seed=2, true_pose={"x": 0.52, "y": -0.01, "yaw": 0.2})
    res = run.run()
    assert res.true_pose["x"] == 0.52 and res.true_pose["yaw"] == 0.2
    assert res.localized and res.target_error_m < 0.005


@pytest.mark.parametrize("path", TASK_FILES, ids=lambda p: str(p.relative_to(TASKS)))
def test_every_task_file_validates(path):
    """Every bundled task validates clean; tests/test_golden.py runs each on three seeds."""
    text = path.read_text()
    assert text.startswith("# yaml-language-server: $schema=")
    spec, diags = check_file(path)
    assert spec is not None and not diags, [d.format() for d in diags]


def test_cli_run_json(tmp_path, capsys):
    log = tmp_path / "r.jsonl"
    code = main(
        [
            "run",
            str(TASKS / "table2" / "v_block.yaml"),
            "--backend",
            "sim",
            "--seed",
            "1",
            "--true-pose",
            "x=0.51,y=0.01,yaw=0.1",
            "--json",
            "--quiet",
            "--log",
            str(log),
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    for key in (
        "localized",
        "final_state",
        "estimate",
        "true_pose",
        "target_error_m",
        "mass_within",
        "actions",
        "contacts",
        "time",
        "path",
        "log",
    ):
        assert key in out
    assert set(out["time"]) >= {"total_s", "execution_s", "compute_s"}
    assert out["true_pose"]["x"] == 0.51
    assert out["path"] == ["S", "localized"]
    assert log.exists()


def test_cli_bench_json(tmp_path, capsys):
    code = main(
        [
            "bench",
            str(TASKS / "table2" / "solid_rectangle.yaml"),
            "--seeds",
            "2",
            "--json",
            "--quiet",
            "--set",
            "subtasks.S.particles=5000",
            "--log-dir",
            str(tmp_path / "bench"),
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0  # every trial localized
    (row,) = out["tasks"]
    assert row["trials"] == 2 and row["localized"] == 2 and row["success_rate"] == 1.0
    assert row["failed_seeds"] == [] and len(list((tmp_path / "bench").glob("*.jsonl"))) == 2
