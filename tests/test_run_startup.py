"""`actsense run` on the simulator imports what the run needs and nothing of the other
commands: not the bench's planning and Dask, the reports' plotting, the robot server's drivers,
the physics backend or the benchmarks (each costs start-up time a run does not use)."""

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
