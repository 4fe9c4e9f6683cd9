"""Hostile task files: alias bombs, deep nesting, huge files, nested-file fan-out, unsafe names.

Each must be refused with one clear `file:line:col` error (never a hang, never an OOM). The
"under 1 s" figures are asserted loosely here (a generous bound on a loaded 2-core machine);
`python -m tests.fuzz.fuzz_tasks` prints the real timings.
"""

from __future__ import annotations

import re
import shutil
import time
from pathlib import Path

import pytest

from actsense.engine.spec import yamlio
from actsense.engine.cli.main import main
from actsense.engine.errors import ConfigError, SpecError
from actsense.engine.build.loader import MAX_GRAPH_FILE_DEPTH, MAX_GRAPH_FILES, check_file
from actsense.engine.spec.safe_names import log_path_in, name_problem
from actsense.engine.spec.yamlio import apply_overrides, load_yaml, load_yaml_text

ROOT = Path(__file__).resolve().parent.parent

BOMB = (
    "\n".join(
        ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
        + [f"{c}: &{c} [{', '.join(['*' + p] * 10)}]" for p, c in zip("abcdefgh", "bcdefghi")]
    )
    + "\n"
)


def _error(exc: SpecError):
    errors = exc.errors
    assert len(errors) == 1, errors
    return errors[0]


def test_alias_bomb_refused_fast_at_the_alias_line():
    assert len(BOMB.encode()) < 1024
    t0 = time.process_time()
    with pytest.raises(SpecError) as info:
        load_yaml_text(BOMB, "bomb.yaml")
    elapsed = time.process_time() - t0
    d = _error(info.value)
    assert "alias" in d.message and f"{yamlio.MAX_NODES:,}" in d.message
    # a..d hold 10 + 101 + 1011 + 10111 values; the expansion crosses 20,000 inside e (line 5)
    assert (d.file, d.line, d.col) == ("bomb.yaml", 5, 1)
    assert elapsed < 1.0, elapsed


def test_alias_bomb_through_validate_cli(tmp_path, capsys):
    p = tmp_path / "bomb.yaml"
    p.write_text(BOMB)
    t0 = time.process_time()
    assert main(["validate", str(p)]) == 2  # an invalid task
    assert time.process_time() - t0 < 1.0
    out = capsys.readouterr().out
    assert re.match(rf"{re.escape(str(p))}:5:1: error: more than", out)


def test_merge_key_bomb_refused():
    lines = ["x: &x {a: 1, b: 2}", "x1: &x1 {<<: [*x, *x]}"]
    lines += [f"x{i}: &x{i} {{<<: [{', '.join([f'*x{i - 1}'] * 4)}]}}" for i in range(2, 60)]
    with pytest.raises(SpecError) as info:
        load_yaml_text("\n".join(lines), "m.yaml")
    assert "alias" in _error(info.value).message


def test_merge_chain_too_deep():
    lines = ["x0: &x0 {a: 1}"] + [f"x{i}: &x{i} {{<<: *x{i - 1}, k{i}: 1}}" for i in range(1, 200)]
    with pytest.raises(SpecError) as info:
        load_yaml_text("\n".join(lines), "m.yaml")
    d = _error(info.value)
    assert "merge keys" in d.message and d.line == yamlio.MAX_DEPTH + 3


def test_a_few_aliases_still_work():
    data = load_yaml_text("a: &a {x: [1, 2]}\nb: *a\nc: {<<: *a, y: 3}\n").data
    assert data == {"a": {"x": [1, 2]}, "b": {"x": [1, 2]}, "c": {"x": [1, 2], "y": 3}}


@pytest.mark.parametrize("depth", [yamlio.MAX_DEPTH + 1, 999, 5000])
def test_deep_flow_nesting(depth):
    text = "a: " + "[" * depth + "]" * depth + "\n"
    with pytest.raises(SpecError) as info:
        load_yaml_text(text, "deep.yaml")
    d = _error(info.value)
    assert "nest" in d.message and d.line == 1


def test_deep_block_nesting_points_at_the_line():
    text = "".join(" " * i + f"k{i}:\n" for i in range(100)) + " " * 100 + "v: 1\n"
    with pytest.raises(SpecError) as info:
        load_yaml_text(text, "deep.yaml")
    d = _error(info.value)
    assert f"more than {yamlio.MAX_DEPTH}" in d.message and d.line == yamlio.MAX_DEPTH + 2


def test_file_too_large(tmp_path):
    p = tmp_path / "big.yaml"
    line = "# " + "x" * 98 + "\n"
    p.write_text("a: 1\n" + line * (yamlio.MAX_FILE_BYTES // len(line) + 10))
    with pytest.raises(SpecError) as info:
        load_yaml(p)
    d = _error(info.value)
    assert "larger than" in d.message and d.line == 1 + (yamlio.MAX_FILE_BYTES - 5) // len(line) + 1


def test_not_a_regular_file():
    from actsense.engine.errors import ActsenseError

    with pytest.raises(ActsenseError, match="not a regular file"):
        load_yaml("/dev/zero")


def test_override_value_is_bounded_too():
    loaded = load_yaml_text("a: 1\n")
    with pytest.raises(SpecError, match="nested more than"):
        apply_overrides(loaded.data, loaded.marks, ["a=" + "[" * 100 + "]" * 100])


# --- nested graph files --------------------------------------------------------------------


def _chain(tmp_path: Path, n: int, fanout: int) -> Path:
    """f0 -> f1 -> ... -> f{n}: each file a one-subtask task whose subtask is a nested graph
    using the next file `fanout` times (the last is a plain subtask)."""
    shutil.copy(ROOT / "tasks" / "meshes" / "v_block.stl", tmp_path / "v_block.stl")
    head = """version: 1
object: {mesh: v_block.stl, target: [0.0, 0.0, 0.025]}
scene: {workspace: {x: [0.0, 1.0], y: [-0.5, 0.5], z: [0.0, 0.4]}}
spaces:
  C1: {x: [0.45, 0.55], y: [-0.05, 0.05]}
"""
    leaf = (
        head
        + """subtasks:
  S: {space: C1, particles: 2000, model: {bounding_cylinder: object}, actions: zigzag, selection: sequential}
arcs:
  - {from: S, to: localized, when: {actions_over: 3}}
"""
    )
    (tmp_path / f"f{n}.yaml").write_text(leaf)
    for i in range(n - 1, -1, -1):
        subs = "".join(f"  G{k}: {{graph: {{file: f{i + 1}.yaml}}}}\n" for k in range(fanout))
        arcs = "".join(
            f"  - {{from: G{k}, to: {'G%d' % (k + 1) if k + 1 < fanout else 'localized'}, "
            f"when: {{finished: localized}}}}\n"
            for k in range(fanout)
        )
        (tmp_path / f"f{i}.yaml").write_text(head + "start: G0\nsubtasks:\n" + subs + "arcs:\n" + arcs)
    return tmp_path / "f0.yaml"


def test_nested_chain_within_limits_is_valid(tmp_path):
    spec, diags = check_file(_chain(tmp_path, 2, 2))
    assert spec is not None, [d.format() for d in diags if d.severity == "error"]


def test_nested_files_too_deep(tmp_path):
    spec, diags = check_file(_chain(tmp_path, MAX_GRAPH_FILE_DEPTH + 3, 1))
    assert spec is None
    msgs = [d for d in diags if "more than" in d.message and "deep" in d.message]
    assert msgs and msgs[0].file.endswith(f"f{MAX_GRAPH_FILE_DEPTH}.yaml")


def test_nested_files_fan_out_bounded(tmp_path):
    # 6 levels of 10 references each would be 10**6 files to load
    t0 = time.process_time()
    spec, diags = check_file(_chain(tmp_path, 6, 10))
    assert time.process_time() - t0 < 20
    assert spec is None
    assert any(f"more than {MAX_GRAPH_FILES} nested graph files" in d.message for d in diags)


# --- names and log paths -------------------------------------------------------------------


@pytest.mark.parametrize(
    "name", ["../../../tmp/x", "a/b", "..", ".hidden", "a\\b", "x" * 65, "", "tab\tname", "nul\x00", "ünïcode"]
)
def test_unsafe_names(name):
    assert name_problem(name)


@pytest.mark.parametrize("name", ["table2_v_block", "fig8-v.2", "_x", "A1"])
def test_safe_names(name):
    assert name_problem(name) is None


def test_escaping_name_refused_by_validate_and_run(tmp_path, capsys, monkeypatch):
    (tmp_path / "t").mkdir()
    shutil.copytree(ROOT / "tasks" / "meshes", tmp_path / "meshes")
    text = (ROOT / "tasks" / "table2" / "v_block.yaml").read_text()
    p = tmp_path / "t" / "v.yaml"
    p.write_text(re.sub(r"(?m)^name:.*$", "name: ../../../tmp/x", text))
    monkeypatch.chdir(tmp_path)
    main(["validate", str(ROOT / "tasks" / "table2" / "v_block.yaml")])  # imports and caches, as in a CLI
    capsys.readouterr()
    t0 = time.process_time()
    assert main(["validate", str(p)]) == 2  # an invalid task
    assert time.process_time() - t0 < 1.0  # the bound (CPU time; typically ~0.05 s)
    assert main(["run", str(p), "--quiet"]) == 2  # an invalid task: the run does not start
    err = capsys.readouterr()
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("name:"))
    assert f"{p}:{line}:7: error: name: the task name '../../../tmp/x'" in err.out
    assert f"{p}:{line}:7: error: name:" in err.err
    assert not (tmp_path / "runs").exists()


def test_escaping_name_through_set(capsys):
    task = str(ROOT / "tasks" / "table2" / "v_block.yaml")
    assert main(["validate", task, "--set", "name=../x"]) == 2  # an invalid task
    assert "<--set name>:1:1: error: name:" in capsys.readouterr().out


def test_log_path_stays_in_folder(tmp_path):
    for name in ["../../../tmp/x", "..", "/etc/passwd", "a\\..\\b", "x" * 300]:
        p = log_path_in(tmp_path / "runs", name, 3, "20260101-000000", 42)
        assert p.resolve().parent == (tmp_path / "runs").resolve()
        assert p.name.endswith("-seed3-20260101-000000-42.jsonl")


def test_log_path_refuses_a_symlinked_escape(tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "runs" / "t-seed0-s-1.jsonl").symlink_to(tmp_path / "elsewhere" / "x.jsonl")
    with pytest.raises(ConfigError, match="would leave the log folder"):
        log_path_in(tmp_path / "runs", "t", 0, "s", 1)


def test_override_path_too_deep():
    from actsense.engine.errors import ActsenseError

    loaded = load_yaml_text("a: 1\n")
    with pytest.raises(ActsenseError, match="at most"):
        apply_overrides(loaded.data, loaded.marks, [".".join(["k"] * 500) + "=1"])
