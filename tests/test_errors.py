"""Bad input gives one clear message naming the file, line and field; never a traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from actsense.engine.cli.main import EXIT_INVALID, main
from conftest import TASKS

GOOD = (TASKS / "table2" / "v_block.yaml").read_text()


def _write(tmp_path, text, name="task.yaml"):
    (tmp_path / "meshes").mkdir(exist_ok=True)
    src = TASKS / "meshes" / "v_block.stl"
    (tmp_path / "meshes" / "v_block.stl").write_bytes(src.read_bytes())
    p = tmp_path / "sub" / name
    p.parent.mkdir(exist_ok=True)
    p.write_text(text)
    return p


def test_corrupt_mesh_gives_clear_message(tmp_path, capsys):
    p = _write(tmp_path, GOOD)
    (tmp_path / "meshes" / "v_block.stl").write_bytes(b"solid broken\n facet normal 0 0 1\n garbage garbage\n")
    code = main(["run", str(p), "--quiet"])
    err = capsys.readouterr().err
    assert code != 0
    assert "v_block.stl" in err and "Traceback" not in err
    assert f"{p}:9:" in err  # the mesh: line of the task file


def test_empty_mesh_file(tmp_path, capsys):
    p = _write(tmp_path, GOOD)
    (tmp_path / "meshes" / "v_block.stl").write_bytes(b"")
    code = main(["validate", str(p)])
    out = capsys.readouterr().out
    assert code == EXIT_INVALID and "v_block.stl" in out


def test_malformed_yaml_names_line_and_column(tmp_path, capsys):
    p = _write(tmp_path, GOOD.replace("probe: {radius", "probe: {radius: [", 1))
    code = main(["validate", str(p)])
    out = capsys.readouterr().out
    assert code == EXIT_INVALID
    assert out.startswith(f"{p}:")
    line = int(out.split(":")[1])
    assert 13 <= line <= 15


def test_wrong_field_names_file_line_col_and_suggests(tmp_path, capsys):
    p = _write(tmp_path, GOOD.replace("sigma_p:", "sigmap:"))
    code = main(["run", str(p), "--quiet"])
    err = capsys.readouterr().err
    assert code == EXIT_INVALID
    assert f"{p}:25:" in err and "did you mean 'sigma_p'" in err


def test_missing_file_exit_2(tmp_path, capsys):
    code = main(["validate", str(tmp_path / "nope.yaml")])
    assert code == EXIT_INVALID
    assert "nope.yaml" in capsys.readouterr().err


def test_no_traceback_from_the_console_script(tmp_path):
    p = _write(tmp_path, GOOD.replace("version: 1", "version: 7"))
    proc = subprocess.run(
        [sys.executable, "-m", "actsense.engine.cli.main", "run", str(p)], capture_output=True, text=True
    )
    assert proc.returncode == EXIT_INVALID
    assert "Traceback" not in proc.stderr
    assert ":6:" in proc.stderr and "version" in proc.stderr


@pytest.mark.parametrize("pose", ["x=abc", "x0.5", "q=1"])
def test_bad_true_pose(pose, capsys):
    code = main(["run", str(TASKS / "table2" / "v_block.yaml"), "--true-pose", pose, "--quiet"])
    assert code == EXIT_INVALID
    assert "--true-pose" in capsys.readouterr().err
