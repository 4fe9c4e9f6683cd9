"""An out-of-tree plugin, pip-installed: named in a task file, validated with line-accurate
errors for its own settings, in `schema --with-plugins`, and run (docs/examples/)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from pydantic import BaseModel

from actsense.engine.build import registry as R
from actsense.engine.build.registry import spec_model
from conftest import ROOT

EXAMPLE = ROOT / "docs" / "examples" / "actsense-closest-first"
MESH = ROOT / "tasks" / "meshes" / "v_block.stl"

TASK = f"""version: 1
object:
  mesh: {MESH}
  target: [0.0875, 0.075, 0.05]
scene:
  workspace: {{x: [0.1, 0.9], y: [-0.4, 0.4], z: [0.0, 0.4]}}
limits: {{max_actions: 4}}
spaces:
  C: {{x: [0.45, 0.55], y: [-0.05, 0.05], yaw: [-0.5, 0.5]}}
subtasks:
  S:
    space: C
    particles: 2000
    selection:
      closest_first:
        candidates: 6
        max_time: 6.0
"""


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The example package installed with pip into its own folder (put on PYTHONPATH), plus a
    second distribution whose entry point tries to shadow the built-in `random`."""
    target = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(EXAMPLE)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    shadow = target / "actsense_shadow-0.1.dist-info"
    shadow.mkdir()
    (shadow / "METADATA").write_text("Metadata-Version: 2.1\nName: actsense-shadow\nVersion: 0.1\n")
    (shadow / "entry_points.txt").write_text("[actsense.selection]\nrandom = actsense_closest_first:CLOSEST_FIRST\n")
    return target


def actsense(site, *args, cwd=None):
    # the site ahead of what this process imports from, so the command runs the actsense under test
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), *filter(None, [os.environ.get("PYTHONPATH")])])}
    return subprocess.run(
        [sys.executable, "-m", "actsense.engine.cli.main", *args], capture_output=True, text=True, env=env, cwd=cwd
    )


def task_file(tmp_path, text=TASK):
    path = tmp_path / "task.yaml"
    path.write_text(text)
    return path


def test_the_plugin_validates_and_a_shadowing_one_is_refused(site, tmp_path):
    proc = actsense(site, "validate", str(task_file(tmp_path)))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().endswith("task.yaml: ok")
    assert "'random' is a built-in action selection; a plugin may not shadow it" in proc.stderr


def test_its_own_bad_setting_is_reported_at_its_line(site, tmp_path):
    path = task_file(tmp_path, TASK.replace("candidates: 6", "candidatez: 6"))
    proc = actsense(site, "validate", str(path))
    assert proc.returncode == 2  # an invalid task
    assert (
        f"{path}:16:9: error: subtasks.S.selection.closest_first: unknown key 'candidatez' (did you mean 'candidates'?)"
    ) in proc.stdout
    path = task_file(tmp_path, TASK.replace("candidates: 6", "candidates: 0"))
    assert (
        f"{path}:16:21: error: subtasks.S.selection.closest_first.candidates: "
        in actsense(site, "validate", str(path)).stdout
    )


def test_its_check_hook_reports_a_build_error_at_the_line(site, tmp_path):
    path = task_file(tmp_path, TASK.replace("max_time: 6.0", "max_time: 0.2"))
    proc = actsense(site, "validate", str(path))
    assert proc.returncode == 2  # an invalid task
    assert f"{path}:17:19: error: closest_first: max_time 0.2 s is not more than the probe's overhead" in proc.stdout


def test_schema_with_plugins_holds_it_and_the_committed_one_does_not(site, tmp_path):
    with_plugins = json.loads(actsense(site, "schema", "--with-plugins").stdout)
    names = json.dumps(with_plugins)
    assert "closest_first" in names and "Moves drawn per decision" in names
    plain = actsense(site, "schema", "-o", "-").stdout
    assert plain == (ROOT / "schemas" / "taskgraph.schema.json").read_text()


@pytest.mark.slow
def test_it_runs(site, tmp_path):
    log = tmp_path / "run.jsonl"
    proc = actsense(site, "run", str(task_file(tmp_path)), "--seed", "3", "--quiet", "--json", "--log", str(log))
    assert proc.returncode in (0, 1), proc.stderr  # localized or not: both are a finished run
    result = json.loads(proc.stdout)
    assert result["actions"] == 4
    actions = [json.loads(line) for line in log.read_text().splitlines() if '"action"' in line]
    picked = [a for a in actions if a.get("type") == "action"]
    assert len(picked) == 4
    assert all("t_exec" in json.dumps(a) for a in picked)  # the plugin's own selection info


# ---------------------------------------------------------------- in-process registry rules


class _Knobs(BaseModel):
    k: int


def test_register_refuses_a_built_in_name_and_a_wrong_base_class():
    with pytest.raises(ValueError, match="may not shadow"):
        R.SELECTORS.register("act_reason", R.Entry(lambda s, c: None))
    R.SELECTORS.register("wrong_base", R.Entry(lambda s, c: object(), _Knobs))
    try:
        with pytest.raises(TypeError, match="built a object, not a ActionSelector"):
            R.SELECTORS.build("wrong_base", _Knobs(k=1), None)
        model = spec_model()
        assert model.__name__ == "TaskGraphSpec" and model is not spec_model(False)
        sub = model.model_fields["subtasks"]
        assert "wrong_base" in json.dumps(model.model_json_schema()) and sub.description
    finally:
        R.SELECTORS._plugins.pop("wrong_base")
        spec_model.cache_clear()
    assert spec_model() is spec_model(False)


def test_the_spec_unions_are_made_from_the_registries():
    """Built-ins and plugins alike: a registered name is in the spec's union, in order."""
    for kind, registry in R.REGISTRIES.items():
        members = spec_model(False).parts.members[kind]
        assert list(members) == list(registry.ordered(with_plugins=False))
    R.SELECTORS.register("zz_probe", R.Entry(lambda s, c: None, _Knobs))
    try:
        members = spec_model().parts.members["selection"]
        assert list(members)[-1] == "zz_probe" and list(members)[:-1] == list(R.SELECTORS.ordered(False))
        sub = spec_model().parts.subtask.model_validate({"space": "C", "selection": {"zz_probe": {"k": 2}}})
        assert sub.selection.kind == "zz_probe" and sub.selection.body.k == 2
    finally:
        R.SELECTORS._plugins.pop("zz_probe")
        spec_model.cache_clear()


def test_a_builders_refusal_is_reported_at_the_choices_line(tmp_path):
    """No check hook: the builder's ValueError still lands on the line of the choice."""
    from actsense.engine.errors import SpecError
    from actsense.engine.build.loader import load_task

    def refuse(settings, ctx):
        raise ValueError(f"k={settings.k} is more than this selector can take")

    R.SELECTORS.register("refusing", R.Entry(refuse, _Knobs))
    try:
        path = task_file(
            tmp_path,
            TASK.replace(
                "      closest_first:\n        candidates: 6\n        max_time: 6.0\n", "      refusing: {k: 3}\n"
            ),
        )
        with pytest.raises(SpecError) as err:
            load_task(path)
        (d,) = err.value.diagnostics
        assert (d.line, d.col) == (15, 7)
        assert d.format() == f"{path}:15:7: error: refusing: k=3 is more than this selector can take"
    finally:
        R.SELECTORS._plugins.pop("refusing")
        spec_model.cache_clear()


def test_a_check_hooks_problems_land_where_they_say(tmp_path):
    """field: at that setting; None: at the choice as written; key: at the key holding it."""
    from actsense.engine.build.loader import check_file

    def check(settings, ctx):
        assert ctx.subtask.space == "C" and ctx.space.x == (0.45, 0.55) and ctx.facts is not None
        return [
            R.Problem("too many", field="k"),
            R.Problem("wrong as a whole"),
            R.Problem("used wrongly", severity="warning", key=True),
        ]

    R.SELECTORS.register("placed", R.Entry(lambda s, c: None, _Knobs, check=check))
    try:
        line = "    selection: {placed: {k: 1}}"
        text = TASK.replace(TASK[TASK.index("    selection:") : TASK.index("max_time: 6.0\n") + 14], line + "\n")
        _, diags = check_file(task_file(tmp_path, text))
        found = {d.message: (d.line, d.col, d.severity) for d in diags if d.message.startswith("placed: ")}
        row = text.splitlines().index(line) + 1
        assert found == {
            "placed: too many": (row, line.index("1") + 1, "error"),
            "placed: wrong as a whole": (row, line.index("{") + 1, "error"),
            "placed: used wrongly": (row, line.index("selection") + 1, "warning"),
        }
    finally:
        R.SELECTORS._plugins.pop("placed")
        spec_model.cache_clear()
