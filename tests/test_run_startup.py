"""`actsense run` on the simulator imports what the run needs and nothing of the other
commands: not the bench's planning and Dask, the reports' plotting, the robot server's drivers,
the physics backend or the benchmarks (each costs start-up time a run does not use). And the
console script ends a run's process without the interpreter's teardown, losing nothing."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import TASKS

#: modules (and their submodules) a simulated run must not import
NOT_FOR_A_RUN = (
    "actsense.engine.cli.bench",
    "actsense.engine.cli.serve",
    "actsense.engine.experiments",
    "actsense.engine.tools",
    "dask",
    "distributed",
    "matplotlib",
    "pybullet",
)

PROBE = """
import json, sys
from actsense.engine.cli.main import main
code = main(["run", sys.argv[1], "--seed", "1", "--quiet", "--log", sys.argv[2],
             "--set", "subtasks.S.particles=2000", "--set", "limits.max_actions=3"])
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""


def test_run_imports_nothing_of_the_other_commands(tmp_path):
    task = TASKS / "table2" / "v_block.yaml"
    out = subprocess.run(
        [sys.executable, "-c", PROBE, str(task), str(tmp_path / "run.jsonl")], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["code"] in (0, 1)  # localized or not within 3 actions: the run ran
    assert "actsense.engine.run.loop" in r["modules"] and "numba" in r["modules"]  # it did run a filter
    loaded = [m for m in r["modules"] if any(m == n or m.startswith(n + ".") for n in NOT_FOR_A_RUN)]
    assert loaded == []


#: ``entry`` (the console script) running a short run; an object whose finaliser writes to
#: stderr stands for the interpreter's teardown, and argv[3] == "keep" holds a file open with
#: bytes in its buffer
ENTRY = """
import sys
class Teardown:
    def __del__(self):
        sys.stderr.write("teardown ran\\n")
marker = Teardown()
kept = open(sys.argv[3], "w") if sys.argv[4] == "keep" else None
if kept is not None:
    kept.write("bytes only the teardown writes")
from actsense.engine.cli.main import entry
sys.argv = ["actsense", "run", sys.argv[1], "--seed", "1", "--log", sys.argv[2],
            "--set", "subtasks.S.particles=2000", "--set", "limits.max_actions=3"]
entry()
"""


def _entry(tmp_path, keep: str):
    task = TASKS / "table2" / "v_block.yaml"
    log, kept = tmp_path / f"{keep}.jsonl", tmp_path / f"{keep}.txt"
    out = subprocess.run(
        [sys.executable, "-c", ENTRY, str(task), str(log), str(kept), keep], capture_output=True, text=True
    )
    return out, log, kept


def test_the_console_script_ends_a_run_without_the_teardown_and_loses_nothing(tmp_path):
    out, log, _ = _entry(tmp_path, "none")
    assert out.returncode == 1, out.stderr  # 3 actions: not localized, and the status says so
    assert "teardown ran" not in out.stderr
    assert out.stdout.startswith("NOT LOCALIZED") and f"log           {log}" in out.stdout
    assert out.stderr.startswith("[S] action   1")  # the progress line on stderr, flushed
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert records[-1]["type"] == "end" and records[-1]["actions"] == 3


def test_a_file_still_open_for_writing_keeps_the_usual_ending(tmp_path):
    out, log, kept = _entry(tmp_path, "keep")
    assert out.returncode == 1, out.stderr
    assert "teardown ran" in out.stderr
    assert kept.read_text() == "bytes only the teardown writes"
