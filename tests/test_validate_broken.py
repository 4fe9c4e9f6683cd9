"""A suite of broken task files: each must be reported at the exact line and column.

Every file's first line says what is expected: `# expect: LINE:COL: SEVERITY: MESSAGE PART`.
"""

from __future__ import annotations

import json
import re

import pytest

from actsense.engine.cli.main import main
from actsense.engine.build.loader import check_file
from conftest import ROOT

BROKEN = sorted((ROOT / "tests" / "broken").glob("*.yaml"))
EXPECT = re.compile(r"# expect: (\d+):(\d+): (error|warning): (.+)")


def test_suite_is_large_enough():
    assert len(BROKEN) >= 12


@pytest.mark.parametrize("path", BROKEN, ids=lambda p: p.stem)
def test_reported_at_exact_line_and_column(path):
    m = EXPECT.match(path.read_text().splitlines()[0])
    assert m, f"{path.name}: first line must say '# expect: LINE:COL: SEVERITY: MESSAGE'"
    line, col, severity, part = int(m[1]), int(m[2]), m[3], m[4]
    spec, diags = check_file(path)
    hits = [d for d in diags if part in d.message]
    assert hits, [d.format() for d in diags]
    d = hits[0]
    assert (d.line, d.col, d.severity) == (line, col, severity), d.format()
    assert d.file == str(path)
    if severity == "error":
        assert spec is None


def test_validate_exit_codes_and_json(capsys):
    good = str(ROOT / "tasks" / "fig8" / "v_block_decoupled.yaml")
    assert main(["validate", good]) == 0
    capsys.readouterr()
    bad = str(ROOT / "tests" / "broken" / "unknown_space.yaml")
    assert main(["validate", good, bad, "--format", "json"]) == 2
    report = json.loads(capsys.readouterr().out)
    assert [f["valid"] for f in report["files"]] == [True, False]
    (diag,) = [d for d in report["files"][1]["diagnostics"] if d["severity"] == "error"]
    assert (diag["line"], diag["col"]) == (13, 15)
    assert main(["validate", str(ROOT / "tests" / "broken" / "no_such_file.yaml")]) == 2


def test_set_override_is_reported_as_such(capsys):
    good = str(ROOT / "tasks" / "fig8" / "v_block_decoupled.yaml")
    assert main(["validate", good, "--set", "subtasks.S2.particles=-3"]) == 2
    out = capsys.readouterr().out
    assert "<--set subtasks.S2.particles>" in out
