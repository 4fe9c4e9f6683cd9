"""`actsense validate` imports no numerical stack once the mesh's facts are cached (what keeps
it fast enough for an editor or a pre-commit hook; `actsense benchmark validate` times it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import TASKS

PROBE = """
import json, sys
from actsense.engine.cli.main import main
code = main(["validate", sys.argv[1]])
print(json.dumps({"code": code, "heavy": sorted(m for m in ("numpy", "trimesh", "scipy", "igl", "fcl")
                                                 if m in sys.modules)}))
"""


def _validate(path, cache):
    env = {**os.environ, "ACTSENSE_CACHE_DIR": str(cache)}
    proc = subprocess.run([sys.executable, "-c", PROBE, str(path)], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_second_validate_loads_no_mesh_library(tmp_path):
    task = TASKS / "table2" / "v_block.yaml"
    first = _validate(task, tmp_path)
    assert first["code"] == 0 and "trimesh" in first["heavy"]  # it had to load the mesh once
    assert len(list((tmp_path / "mesh-facts").glob("*.json"))) == 1
    second = _validate(task, tmp_path)
    assert second == {"code": 0, "heavy": []}
