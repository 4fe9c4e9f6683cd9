"""The run log: typed records, whole lines, strict JSON, torn last line ignored, broken middle
line reported; the committed schema and docs/runlog.md are the ones the models generate."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from actsense.primitives.actions import GuardedMove, Observation

from actsense.engine.errors import ActsenseError
from actsense.engine.runlog.jsonl import RunLog, encode_record, read_records
from actsense.engine.runlog.records import (
    ArcRecord,
    BackendInfo,
    EndRecord,
    ExecutedRecord,
    Move,
    ObservationRecord,
    StartRecord,
    runlog_schema,
)
from actsense.engine.runlog.runlog_doc import runlog_markdown
from conftest import ROOT


def _start(**kw) -> StartRecord:
    base = dict(
        task="t",
        file="t.yaml",
        start="S",
        policy=None,
        true_pose=[0.5, 0.0, 0.0, 0.0, 0.0, 0.1],
        seed=3,
        task_fingerprint="ab" * 32,
        backend=BackendInfo(kind="sim", settings={"point_noise": np.float32(0.001)}),
    )
    return StartRecord(**{**base, **kw})


def _move() -> GuardedMove:
    rng = np.random.default_rng(0)
    w = rng.normal(size=(3, 3)) / 7.0
    return GuardedMove(w, np.array([0.25, 1 / 3]), label="touch face 3", aim={"face": np.int64(3)}, retract="up")


def _executed(i: int = 1, obs: Observation | None = None) -> ExecutedRecord:
    move = _move()
    if obs is None:
        obs = Observation(True, move.waypoints[-1] / 3, np.array([0.1, 0.2, 1 / 3]), np.array([0.0, 0.6, 0.8]), 0.01)
    return ExecutedRecord(i=i, subtask="S", move=Move.of(move), observation=ObservationRecord.of(obs), t=1.25)


def test_a_move_and_an_observation_round_trip_exactly(tmp_path):
    p = tmp_path / "r.jsonl"
    with RunLog(p) as log:
        log.write(_start())
        log.write(_executed())
    start, ex = read_records(p)
    assert start == _start() and start.backend.settings["point_noise"] == pytest.approx(0.001)
    move, want = ex.move.to_move(), _move()
    assert np.array_equal(move.waypoints, want.waypoints) and np.array_equal(move.speeds, want.speeds)
    assert (move.label, move.aim, move.retract) == ("touch face 3", {"face": 3}, "up")
    obs = ex.observation.to_observation()
    assert obs.point[2] == 1 / 3 and np.array_equal(obs.stop, want.waypoints[-1] / 3)


def test_nan_and_inf_are_written_as_null_and_read_as_nan(tmp_path):
    p = tmp_path / "r.jsonl"
    bad = Observation(True, np.array([math.nan, 1.0, np.inf]), None, None, math.nan, 1.0)
    with RunLog(p) as log:
        log.write(_start())
        log.write(_executed(obs=bad))
    raw = p.read_bytes()
    assert raw.count(b"\n") == 2 and b"NaN" not in raw and b"Infinity" not in raw
    line = json.loads(raw.splitlines()[1])
    assert line["observation"]["stop"] == [None, 1.0, None] and line["observation"]["travelled"] is None
    ex = read_records(p)[1]
    assert math.isnan(ex.observation.stop[0]) and ex.observation.stop[1] == 1.0 and math.isnan(ex.observation.travelled)


def test_one_write_per_record(tmp_path, monkeypatch):
    import actsense.engine.runlog.jsonl as runlog

    calls = []
    real = runlog.os.write
    monkeypatch.setattr(runlog.os, "write", lambda fd, data: calls.append(bytes(data)) or real(fd, data))
    log = RunLog(tmp_path / "r.jsonl")
    big = _start(backend=BackendInfo(kind="x", settings={"sample": np.random.default_rng(0).normal(size=(500, 6))}))
    log.write(big)
    log.close()
    assert len(calls) == 1 and calls[0].endswith(b"\n") and calls[0] == encode_record(big)


def test_torn_last_line_is_ignored(tmp_path):
    p = tmp_path / "r.jsonl"
    whole = encode_record(_start()) + encode_record(_executed())
    last = encode_record(ArcRecord(from_="S", to="localized", event="contact", t=2.0))
    for cut in range(1, len(last)):  # every cut; the last one keeps the whole object, newline lost
        p.write_bytes(whole + last[:cut])
        kept = ["arc"] if cut == len(last) - 1 else []
        assert [r.type for r in read_records(p)] == ["start", "executed"] + kept


def test_broken_middle_line_is_an_error(tmp_path):
    p = tmp_path / "r.jsonl"
    start = encode_record(_start())
    p.write_bytes(start + b'{"type": "ex\n' + start)
    with pytest.raises(ActsenseError, match=r"r.jsonl:2: not a JSON record"):
        read_records(p)
    p.write_bytes(start + b"[1, 2]\n")
    with pytest.raises(ActsenseError, match=r"r.jsonl:2: not a JSON object"):
        read_records(p)
    p.write_bytes(start + b'{"type": "executed", "i": 1}\n' + start)
    with pytest.raises(ActsenseError, match=r"r.jsonl:2: not a run-log record"):
        read_records(p)
    p.write_bytes(start.replace(b'"seed":3', b'"seed":3,"extra":1') + start)
    with pytest.raises(ActsenseError, match=r"r.jsonl:1: not a run-log record.*extra"):
        read_records(p)


def test_write_after_close_is_an_error(tmp_path):
    log = RunLog(tmp_path / "r.jsonl")
    log.close()
    log.close()  # twice is fine
    with pytest.raises(ActsenseError, match="closed"):
        log.write(_start())


def test_an_end_record_takes_a_run_result():
    from actsense.engine.run.loop import RunResult

    res = RunResult(
        localized=False,
        final_state="failed",
        estimate={"x": math.nan},
        true_pose=None,
        target_estimate=None,
        target_error_m=None,
        mass_within=0.0,
        actions=0,
        contacts=0,
        time={"total_s": 0.0, "execution_s": 0.0, "compute_s": 0.0},
        path=["S", "failed"],
        log=None,
    )
    end = EndRecord(**res.to_dict())
    assert json.loads(encode_record(end))["estimate"] == {"x": None}


def test_committed_runlog_schema_is_fresh():
    committed = json.loads((ROOT / "schemas" / "runlog.schema.json").read_text())
    assert committed == runlog_schema(), "run `actsense schema` and commit schemas/runlog.schema.json"


def test_committed_runlog_doc_is_fresh():
    assert (ROOT / "docs" / "runlog.md").read_text() == runlog_markdown(), "run `actsense schema`"
