"""Nothing lost: `actsense run` killed by SIGKILL at random moments leaves a valid log.

A driver process imports actsense and runs the task once (imports, JIT compilation and
geometry caches warm), times one whole run in a child, then forks the real CLI entry
(`actsense.engine.cli.main.main(["run", ...])`) again and again and kills each child with SIGKILL
after a seeded random delay, one in each of equal slices of the run's lifetime (so kills land
while loading, while moving, while updating, while writing, however the run's time is shared
between them). Two more cases kill the `actsense` console script
itself (a fresh interpreter, so imports are killed too). Each log must be strict JSONL up to
its last whole line, start with `start`, and hold every executed action (its `executed`
record) numbered 1..k without a gap, each `action` record after its `executed` record.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from actsense.engine.runlog.jsonl import read_records

ROOT = Path(__file__).resolve().parent.parent
TASK = ROOT / "tasks" / "table2" / "v_block.yaml"
ARGS = ["--quiet", "--set", "subtasks.S.particles=800", "--set", "limits.max_actions=30"]
KILLS = 22

DRIVER = textwrap.dedent("""
    import json, os, signal, sys, time
    import numpy as np
    from actsense.engine.cli.main import main

    task, out, kills, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    args = json.loads(sys.argv[5])

    def child(log, s):
        pid = os.fork()
        if pid == 0:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1); os.dup2(devnull, 2)
            code = 3
            try:
                code = main(["run", task, "--log", log, "--seed", str(s), *args])
            finally:
                os._exit(code)
        return pid

    devnull = os.open(os.devnull, os.O_WRONLY)
    saved = os.dup(1)
    os.dup2(devnull, 1)
    main(["run", task, "--log", os.path.join(out, "warm.jsonl"), *args])  # imports, compiles, caches
    os.dup2(saved, 1)
    t0 = time.perf_counter()
    pid = child(os.path.join(out, "whole.jsonl"), 0)
    _, status = os.waitpid(pid, 0)
    whole = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    cases = []
    for k in range(2 * kills):  # the same run (seed 0) each time, killed at a random moment
        if sum(c["killed"] for c in cases) >= kills:
            break
        delay = whole * ((k % kills) + float(rng.uniform())) / kills  # one kill per slice of the run
        log = os.path.join(out, f"kill{k}.jsonl")
        pid = child(log, 0)
        time.sleep(delay)
        os.kill(pid, signal.SIGKILL)
        _, st = os.waitpid(pid, 0)
        cases.append({"log": log, "delay": delay, "killed": os.WIFSIGNALED(st)})
    print(json.dumps({"whole_s": whole, "whole_status": os.waitstatus_to_exitcode(status), "cases": cases}))
""")


def check_log(path: Path) -> dict:
    """Assert the log is whole up to its last line; return counts."""
    if not path.exists():
        return {"records": 0, "executed": 0, "torn": False}
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    tail = lines.pop()
    for n, line in enumerate(lines, 1):  # every whole line: strict JSON (no NaN), one object
        rec = json.loads(line, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
        assert isinstance(rec, dict), (path, n)
    records = read_records(path)
    assert len(records) in (len(lines), len(lines) + 1)
    if records:
        assert records[0].type == "start", path
    types = [r.type for r in records]
    if "end" in types:
        assert types.index("end") == len(types) - 1
    executed = [r.i for r in records if r.type == "executed"]
    actions = [r.i for r in records if r.type == "action"]
    assert executed == list(range(1, len(executed) + 1)), (path, executed)
    for r_i, rec in enumerate(records):  # every action record follows its executed record
        if rec.type == "action":
            assert any(p.type == "executed" and p.i == rec.i for p in records[:r_i])
    assert set(actions) <= set(executed)
    return {"records": len(records), "executed": len(executed), "torn": bool(tail)}


def test_sigkill_at_random_points_leaves_a_valid_log(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", DRIVER, str(TASK), str(tmp_path), str(KILLS), "20261216", json.dumps(ARGS)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "NUMBA_THREADING_LAYER": "workqueue"},  # GNU OpenMP refuses fork()
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["whole_status"] in (0, 1)
    whole = check_log(tmp_path / "whole.jsonl")
    assert whole["executed"] >= 3 and read_records(tmp_path / "whole.jsonl")[-1].type == "end"
    killed = [c for c in report["cases"] if c["killed"]]
    assert len(killed) >= 20, report
    stats = [check_log(Path(c["log"])) for c in report["cases"]]
    assert all(s["executed"] <= whole["executed"] for s in stats)
    print(
        f"\nsigkill: {len(killed)} kills over a {report['whole_s']:.2f} s run of {whole['executed']} actions; "
        f"actions in each killed log: {[s['executed'] for s in stats]}; torn last lines: "
        f"{sum(s['torn'] for s in stats)}; every log valid"
    )
    # the kills spread over the run: some before the first action, some in the middle of it
    assert any(s["executed"] == 0 for s in stats) and any(0 < s["executed"] < whole["executed"] for s in stats)


def test_sigkill_of_the_console_script(tmp_path):
    exe = Path(sys.executable).with_name("actsense")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "actsense.engine.cli.main"]
    rng = np.random.default_rng(7)
    for k in range(2):
        log = tmp_path / f"k{k}.jsonl"
        p = subprocess.Popen(
            [*cmd, "run", str(TASK), "--log", str(log), *ARGS], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (log.exists() and log.stat().st_size > 0):
            time.sleep(0.02)  # wait for the log to start, then kill during the actions
        time.sleep(float(rng.uniform(0.0, 0.5)))
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
        check_log(log)
