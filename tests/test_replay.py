"""`--backend replay:RUN.jsonl`: the recorded moves and observations, other inference settings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from actsense.engine.backends.table import BACKENDS, parse_backend
from actsense.engine.backends.replay import ReplayBackend
from actsense.engine.cli.main import main
from actsense.engine.errors import ActsenseError
from actsense.engine.build.loader import load_task
from actsense.engine.runlog.recording import read_recording
from actsense.engine.runlog.jsonl import read_records
from actsense.engine.run.compose import make_run
from conftest import TASKS

TASK = TASKS / "table2" / "v_block.yaml"
SEED = 5


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    task, _ = load_task(TASK, ["subtasks.S.particles=3000"])
    run = make_run(task, SEED, log_path=d / "rec.jsonl")
    res = run.run()
    run.log.close()
    assert res.localized
    return d / "rec.jsonl", res


def _replay(log, sets, seed=SEED, log_path=None):
    task, _ = load_task(TASK, sets)
    run = make_run(task, seed, backend_factory=parse_backend(f"replay:{log}"), log_path=log_path)
    res = run.run()
    if run.log is not None:
        run.log.close()
    return res


def test_replay_is_registered():
    assert "replay" in BACKENDS


def test_same_settings_reproduce_the_recorded_belief(recorded):
    log, orig = recorded
    res = _replay(log, ["subtasks.S.particles=3000"])
    assert res.localized and res.actions == orig.actions
    # the executed records hold full precision: the same filter draws give the same belief
    assert res.estimate == orig.estimate
    assert res.mass_within == orig.mass_within
    assert res.true_pose == orig.true_pose and res.target_error_m == orig.target_error_m


def test_replay_with_another_seed_keeps_the_recorded_truth_and_a_robot_log_claims_none(recorded, tmp_path):
    log, orig = recorded
    res = _replay(log, ["subtasks.S.particles=3000"], seed=SEED + 1)
    assert res.true_pose == orig.true_pose  # not the truth seed 6 would draw
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    lines[0]["true_pose"] = None  # as a real robot's log has it
    robot = tmp_path / "robot.jsonl"
    robot.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    res = _replay(robot, ["subtasks.S.particles=3000"])
    assert res.true_pose is None and res.target_error_m is None and res.actions >= 1


def test_other_settings_take_the_moves_from_the_log(recorded, tmp_path):
    log, orig = recorded
    res = _replay(
        log,
        ["subtasks.S.particles=1500", "subtasks.S.inference.particle_filter.sigma_p=0.008"],
        log_path=tmp_path / "re.jsonl",
    )
    assert 1 <= res.actions <= orig.actions
    new = [r for r in read_records(tmp_path / "re.jsonl") if r.type == "executed"]
    old = [r for r in read_records(log) if r.type == "executed"]
    assert len(new) == res.actions
    for a, b in zip(new, old):  # in order, the recorded moves and their observations
        assert a.move == b.move and a.observation == b.observation
    acts = [r for r in read_records(tmp_path / "re.jsonl") if r.type == "action"]
    assert all(r.selection.info.get("replayed") for r in acts)
    start = read_records(tmp_path / "re.jsonl")[0]
    assert start.backend.kind == "replay" and start.backend.settings["log"] == str(log)


def test_a_replay_that_runs_out_of_observations_fails_saying_so(recorded):
    log, orig = recorded
    res = _replay(log, ["subtasks.S.particles=3000", "tolerance.at_least=0.999"])
    assert not res.localized and res.final_state == "failed"
    assert res.actions == orig.actions
    assert f"{orig.actions} observations are used up" in res.reason


def test_replay_backend_refuses_a_move_that_is_not_the_logged_one(recorded):
    log, _ = recorded
    rec = read_recording(log)
    b = ReplayBackend(rec)
    move, _ = b.next_move()
    other = type(move)(move.waypoints + 0.01, move.speeds)
    with pytest.raises(ActsenseError, match="replay takes moves from the log"):
        b.execute(other)
    assert b.execute(move).contact == rec.steps[0].obs.contact


def test_bad_logs_are_one_line_errors(recorded, tmp_path):
    task, _ = load_task(TASK)
    with pytest.raises(ActsenseError, match="no such run log"):
        make_run(task, 0, backend_factory=parse_backend(f"replay:{tmp_path / 'none.jsonl'}"))
    start = recorded[0].read_text().splitlines()[0]
    bad = tmp_path / "bad.jsonl"
    bad.write_text(start + '\nnot json\n{"type": "end"}\n')
    with pytest.raises(ActsenseError, match=r"bad.jsonl:2: not a JSON record"):
        read_recording(bad)
    bad.write_text('{"type": "start"}\n' + start + "\n")
    with pytest.raises(ActsenseError, match=r"bad.jsonl:1: not a run-log record"):
        read_recording(bad)
    torn = tmp_path / "torn.jsonl"
    torn.write_text(start + '\n{"type": "exec')  # killed mid-write: ignored
    assert read_recording(torn).torn


def _cli_wires_backends() -> bool:
    from actsense.engine.cli.main import build_parser

    try:
        build_parser().parse_args(["run", "t.yaml", "--backend", "replay:r.jsonl"])
    except SystemExit:
        return False
    return True


@pytest.mark.skipif(not _cli_wires_backends(), reason="`run --backend` is wired by the link engineer's branch")
def test_cli_replay_with_other_particles(recorded, capsys):
    log, orig = recorded
    code = main(
        [
            "run",
            str(TASK),
            "--backend",
            f"replay:{log}",
            "--seed",
            str(SEED),
            "--json",
            "--quiet",
            "--set",
            "subtasks.S.particles=2000",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code in (0, 1) and 1 <= out["actions"] <= orig.actions
    assert np.isfinite(list(out["estimate"].values())).all()
