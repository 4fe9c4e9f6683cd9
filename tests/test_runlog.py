"""The run log: whole lines, strict JSON, torn last line ignored, broken middle line reported."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from actsense.engine.errors import ActsenseError
from actsense.engine.runlog.jsonl import RunLog, encode_record, read_log


def test_records_round_trip_with_numpy_and_nan(tmp_path):
    p = tmp_path / "r.jsonl"
    with RunLog(p) as log:
        log.write({"type": "start", "a": np.arange(3), "x": np.float32(1.5)})
        log.write({"type": "executed", "i": 1, "point": [math.nan, 1.0, np.inf], "v": np.array([np.nan])})
    raw = p.read_bytes()
    assert raw.count(b"\n") == 2 and b"NaN" not in raw and b"Infinity" not in raw
    recs = read_log(p)
    assert recs[0]["a"] == [0, 1, 2] and recs[0]["x"] == 1.5
    assert recs[1]["point"] == [None, 1.0, None] and recs[1]["v"] == [None]


def test_one_write_per_record(tmp_path, monkeypatch):
    import actsense.engine.runlog.jsonl as runlog

    calls = []
    real = runlog.os.write
    monkeypatch.setattr(runlog.os, "write", lambda fd, data: calls.append(bytes(data)) or real(fd, data))
    log = RunLog(tmp_path / "r.jsonl")
    big = {"type": "action", "sample": np.random.default_rng(0).normal(size=(500, 6))}
    log.write(big)
    log.close()
    assert len(calls) == 1 and calls[0].endswith(b"\n") and calls[0] == encode_record(big)


def test_torn_last_line_is_ignored(tmp_path):
    p = tmp_path / "r.jsonl"
    whole = encode_record({"type": "start"}) + encode_record({"type": "executed", "i": 1})
    last = encode_record({"type": "action", "i": 1})
    for cut in range(1, len(last)):  # every cut; the last one keeps the whole object, newline lost
        p.write_bytes(whole + last[:cut])
        kept = ["action"] if cut == len(last) - 1 else []
        assert [r["type"] for r in read_log(p)] == ["start", "executed"] + kept


def test_broken_middle_line_is_an_error(tmp_path):
    p = tmp_path / "r.jsonl"
    p.write_bytes(b'{"type": "start"}\n{"type": "ex\n{"type": "end"}\n')
    with pytest.raises(ActsenseError, match=r"r.jsonl:2: not a JSON record"):
        read_log(p)
    p.write_bytes(b'{"type": "start"}\n[1, 2]\n')
    with pytest.raises(ActsenseError, match=r"r.jsonl:2: not a JSON object"):
        read_log(p)


def test_write_after_close_is_an_error(tmp_path):
    log = RunLog(tmp_path / "r.jsonl")
    log.close()
    log.close()  # twice is fine
    with pytest.raises(ActsenseError, match="closed"):
        log.write({"type": "end"})
    assert json.loads(encode_record({"a": 1})) == {"a": 1}
