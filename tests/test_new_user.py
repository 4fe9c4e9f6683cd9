"""What a new user trips on first: the command's version, a folder to validate, one `--json`,
shell habits (`--log /dev/null`, `| head`), Ctrl-C, a typo'd `--set`, a wrong `units:`, a
plugin's own bug, the graph's labels, and bench, report and plot output."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest


from actsense.engine.backends.sim import SimBackend
from actsense.engine.cli import main as cli
from conftest import ROOT, TASKS

FAST = ["--set", "subtasks.S.particles=2000", "--quiet"]
V_BLOCK = str(TASKS / "table2" / "v_block.yaml")
ACTSENSE = [sys.executable, "-m", "actsense.engine.cli.main"]


def test_version_prints_the_package_version(capsys):
    from importlib.metadata import version

    assert cli.main(["--version"]) == cli.EXIT_OK
    assert capsys.readouterr().out.strip() == f"actsense {version('actsense')}"


def test_validate_walks_a_folder(tmp_path, capsys):
    (tmp_path / "deep" / "er").mkdir(parents=True)
    good = (TASKS / "table2" / "v_block.yaml").read_text().replace("../meshes/", str(TASKS / "meshes") + "/")
    (tmp_path / "a.yaml").write_text(good)
    (tmp_path / "deep" / "er" / "b.yaml").write_text(good.replace("particles: 20000", "particles: -1"))
    (tmp_path / "notes.txt").write_text("not a task")
    assert cli.main(["validate", str(tmp_path)]) == cli.EXIT_INVALID
    out = capsys.readouterr().out
    assert f"{tmp_path / 'a.yaml'}: ok" in out
    assert f"{tmp_path / 'deep' / 'er' / 'b.yaml'}:" in out and "particles" in out
    assert "notes.txt" not in out
    (tmp_path / "empty").mkdir()
    assert cli.main(["validate", str(tmp_path / "empty")]) == cli.EXIT_INVALID
    assert "no *.yaml task file in this folder" in capsys.readouterr().err


def test_every_command_that_prints_a_result_takes_json(capsys):
    parser = cli.build_parser()
    for words in (["run", "t.yaml"], ["bench", "t.yaml"], ["validate", "t.yaml"], ["calibrate", "r.jsonl"]):
        assert parser.parse_args([*words, "--json"]).json is True, words
    assert cli.main(["validate", V_BLOCK, "--json"]) == cli.EXIT_OK
    by_json = json.loads(capsys.readouterr().out)
    assert cli.main(["validate", V_BLOCK, "--format", "json"]) == cli.EXIT_OK  # the old spelling stays
    assert json.loads(capsys.readouterr().out) == by_json
    assert by_json["files"][0]["valid"] is True


def test_a_log_to_dev_null_runs(capsys):
    code = cli.main(["run", V_BLOCK, *FAST, "--set", "limits.max_actions=2", "--log", os.devnull])
    err = capsys.readouterr().err
    assert code == cli.EXIT_NOT_LOCALIZED, err
    assert "Errno" not in err


def test_a_closed_stdout_is_no_fault():
    """`actsense ... | head -1`: the reader goes away; no traceback, no fault line, 128 + SIGPIPE."""
    # ~250 kB of JSON, several times a pipe's buffer: the writer is still writing when the reader goes
    script = (
        "import sys; from actsense.engine.cli.main import main; "
        "sys.exit(main(['validate', '--json'] + [sys.argv[1]] * 2000))"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script, V_BLOCK], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT
    )
    proc.stdout.read(10)
    proc.stdout.close()  # as head does after its lines
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == cli.EXIT_CLOSED_STDOUT == 141
    assert err == ""


def test_ctrl_c_names_the_log_and_how_to_resume(tmp_path, monkeypatch, capsys):
    real, calls = SimBackend.execute, []

    def interrupted_on_the_third(self, move):
        calls.append(move)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, move)

    monkeypatch.setattr(SimBackend, "execute", interrupted_on_the_third)
    log = tmp_path / "r.jsonl"
    assert cli.main(["run", V_BLOCK, *FAST, "--log", str(log)]) == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert "actsense: interrupted" in err
    assert f"actsense: the run log is {log}" in err
    line = next(x for x in err.splitlines() if x.startswith("actsense: carry on with: "))
    resume = line.removeprefix("actsense: carry on with: ")
    assert resume == f"actsense run {V_BLOCK} --resume {log} --set subtasks.S.particles=2000"
    monkeypatch.setattr(SimBackend, "execute", real)
    words = resume.split()[1:] + ["--quiet", "--log", str(tmp_path / "carried.jsonl")]
    assert cli.main(words) in (cli.EXIT_OK, cli.EXIT_NOT_LOCALIZED)


def test_a_plugins_own_bug_names_the_plugin(tmp_path, monkeypatch, capsys):
    """An event reading a field RunState does not have: the message blames the plugin, not actsense."""
    from actsense.engine.build import registry as R

    def build(settings, ctx):
        return lambda state: state.contacts_so_far > 3  # RunState has no such field

    R.EVENT_REGISTRY.register("contacts_over_three", R.Entry(build))
    monkeypatch.delenv("ACTSENSE_DEBUG", raising=False)
    try:
        text = (TASKS / "table2" / "v_block.yaml").read_text().replace("../meshes/", str(TASKS / "meshes") + "/")
        text += "arcs:\n  - {from: S, to: localized, when: contacts_over_three}\n"
        (tmp_path / "t.yaml").write_text(text)
        code = cli.main(["run", str(tmp_path / "t.yaml"), *FAST, "--log", str(tmp_path / "r.jsonl")])
        err = capsys.readouterr().err
    finally:
        R.EVENT_REGISTRY._plugins.pop("contacts_over_three")
        R.spec_model.cache_clear()
    assert code == cli.EXIT_INTERNAL
    assert (
        "actsense: error in the plugin event 'contacts_over_three' (test_new_user:test_a_plugins_own_bug_names_the_plugin.<locals>.build): AttributeError"
        in err
    ), err
    assert "'RunState' object has no attribute 'contacts_so_far'" in err
    assert "a bug in that plugin, not in actsense" in err


def test_a_set_into_a_subtask_that_does_not_exist_is_refused(capsys):
    from actsense.engine.build.loader import check_file

    assert cli.main(["validate", V_BLOCK, "--set", "subtasks.S9.particles=3"]) == cli.EXIT_INVALID
    err = capsys.readouterr().err
    assert "--set 'subtasks.S9.particles=3': there is no subtasks entry 'S9'; did you mean 'S'? (known: S)" in err
    assert cli.main(["validate", V_BLOCK, "--set", "spaces.Q.x=[0,1]"]) == cli.EXIT_INVALID
    assert "there is no spaces entry 'Q' (known: C)" in capsys.readouterr().err
    # new optional fields the spec allows, and a whole new entry, are still set
    spec, diags = check_file(
        V_BLOCK,
        [
            "backend.sim.true_pose.x=0.5",
            "subtasks.S.geometry=grid",
            "spaces.D={x: [0.4, 0.6]}",
        ],
    )
    assert not [d for d in diags if d.severity == "error"], diags
    assert spec.backend.sim.true_pose.x == 0.5 and spec.subtasks["S"].geometry == "grid"
    assert set(spec.spaces) == {"C", "D"}


def test_the_named_mappings_are_the_specs_named_entries():
    import typing

    from actsense.engine.spec import models as S
    from actsense.engine.spec.yamlio import NAMED_ENTRIES

    named = {
        name
        for model in (S.TaskGraphSpec, S.GraphSpec)
        for name, f in model.model_fields.items()
        if typing.get_origin(f.annotation) is dict
    }
    assert named == NAMED_ENTRIES


def _task_with_mesh(tmp_path, mesh_lines: str, extents=None) -> str:
    """v_block's task with its object's mesh lines replaced (and a box mesh of ``extents`` units)."""
    text = (TASKS / "table2" / "v_block.yaml").read_text().replace("../meshes/", str(TASKS / "meshes") + "/")
    if extents is not None:
        import trimesh

        trimesh.creation.box(extents=extents).apply_translation((0, 0, extents[2] / 2)).export(tmp_path / "box.stl")
    text = text.replace(f"  mesh: {TASKS / 'meshes'}/v_block.stl\n", mesh_lines)
    (tmp_path / "t.yaml").write_text(text)
    return str(tmp_path / "t.yaml")


def _diags(path, *sets):
    from actsense.engine.build.loader import check_file

    return check_file(path, list(sets))[1]


def test_a_metre_mesh_declared_mm_is_an_error_at_its_units(tmp_path):
    path = _task_with_mesh(tmp_path, f"  mesh: {TASKS / 'meshes'}/v_block.stl\n  units: mm\n")
    errors = [d for d in _diags(path) if d.severity == "error"]
    assert [(d.line, d.col) for d in errors] == [(10, 10)]  # the `mm` of `units: mm`
    msg = errors[0].message
    assert msg.startswith("object.units is mm: the mesh v_block.stl is then 175 µm across"), msg
    assert "smaller than the probe's radius (5 mm)" in msg and msg.endswith(
        "if the file is in other units, write `units: m` (it is then 175 mm)"
    )
    assert "give its `units:`" not in " ".join(d.message for d in _diags(path))


def test_the_unit_hint_names_every_plausible_unit(tmp_path):
    """A 7.25-unit part with no `units:` is 7.25 m: inches and centimetres fit the workspace
    (millimetres would make it smaller than the probe)."""
    path = _task_with_mesh(tmp_path, f"  mesh: {tmp_path / 'box.stl'}\n", extents=(7.25, 4.0, 2.0))
    (d,) = [d for d in _diags(path, "object.target=[0,0,0]") if "object.units" in d.message]
    assert d.severity == "warning" and (d.line, d.col) == (9, 9)
    assert d.message.startswith("object.units is m (the default): the mesh box.stl is then 7.25 m across")
    assert d.message.endswith(
        "add the line `units: cm` (it is then 72.5 mm) or `units: in` (it is then 184 mm) under `object:`"
    ), d.message
    assert "`units: mm`" not in d.message
    inches = _task_with_mesh(tmp_path, f"  mesh: {tmp_path / 'box.stl'}\n  units: in\n", extents=(7.25, 4.0, 2.0))
    assert not [d for d in _diags(inches, "object.target=[0,0,0]") if "units" in d.message]


def test_a_space_wholly_outside_the_workspace_is_an_error(capsys):
    assert cli.main(["validate", V_BLOCK, "--set", "spaces.C.x=[1.45, 1.55]"]) == cli.EXIT_INVALID
    out = capsys.readouterr().out
    assert (
        "<--set spaces.C.x>:1:1: error: space C: the object's x range [1.45, 1.55] lies wholly outside the "
        "workspace's x range [0.1, 0.9] (scene.workspace.x): no move can reach the object"
    ) in out
    assert cli.main(["validate", V_BLOCK, "--set", "spaces.C.x=[0.05, 0.55]"]) == cli.EXIT_OK  # partly: a warning
    assert "leaves the workspace" in capsys.readouterr().out


def test_a_true_pose_outside_its_space_is_an_error(tmp_path, capsys):
    code = cli.main(["run", V_BLOCK, *FAST, "--true-pose", "x=2.0", "--log", str(tmp_path / "r.jsonl")])
    assert code == cli.EXIT_INVALID
    err = capsys.readouterr().err
    assert (
        f"actsense: error: {V_BLOCK}:18:10: --true-pose x: x=2 lies outside the x range of space C [0.45, 0.55]" in err
    )
    assert not (tmp_path / "r.jsonl").exists()
    (d,) = [d for d in _diags(V_BLOCK, "backend.sim.true_pose.yaw=3") if d.severity == "error"]
    assert d.message.startswith("backend.sim.true_pose.yaw: yaw=3 lies outside the yaw range of space C [-0.5, 0.5]")


def test_the_graph_labels_a_bare_mass_within_with_the_tolerance_it_uses(tmp_path, capsys):
    text = (TASKS / "table2" / "v_block.yaml").read_text().replace("../meshes/", str(TASKS / "meshes") + "/")
    text += "arcs:\n  - {from: S, to: localized, when: mass_within}\n  - {from: S, to: failed, when: {mass_within: {radius: 0.01}}}\n"
    (tmp_path / "t.yaml").write_text(text)
    assert cli.main(["graph", str(tmp_path / "t.yaml")]) == cli.EXIT_OK
    out = capsys.readouterr().out
    assert "S --> localized : mass_within: radius=0.005, at_least=0.8" in out
    assert "S --> failed : mass_within: radius=0.01, at_least=0.8" in out
    assert "None" not in out
    assert cli.main(["graph", V_BLOCK]) == cli.EXIT_OK  # no arcs: the default stop rule
    assert "S --> localized : mass_within (tolerance): radius=0.005, at_least=0.8" in capsys.readouterr().out


def test_bench_logs_and_run_logs_are_named_by_the_task(tmp_path, monkeypatch):
    from actsense.engine.experiments.trials import Trial

    trial = Trial(file=V_BLOCK, seed=10, base_overrides=("subtasks.S.particles=2000",))
    stem, digest, seed = trial.name.rsplit("-", 2)
    assert stem == "table2_v_block" and len(digest) == 8 and seed == "seed10"
    renamed = Trial(file=V_BLOCK, seed=10, base_overrides=("name=my part",))
    assert renamed.name.startswith("my_part-")
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", V_BLOCK, *FAST, "--set", "limits.max_actions=1"]) == cli.EXIT_NOT_LOCALIZED
    (log,) = (tmp_path / "runs").iterdir()
    assert log.name.startswith("table2_v_block-seed0-")


def test_pybullet_is_imported_without_its_banner():
    pytest.importorskip("pybullet")
    script = "from actsense.engine.backends.physics import import_pybullet; import_pybullet(); print('imported')"
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "imported\n" and "pybullet build time" not in proc.stderr, (proc.stdout, proc.stderr)


def test_the_gif_delays_are_milliseconds(tmp_path):
    pytest.importorskip("imageio")
    from PIL import Image

    import imageio.v2 as imageio
    from actsense.engine.experiments.plot import gif_durations_ms

    assert gif_durations_ms(3, 2.0) == [500, 500, 3000]
    frames = [np.full((8, 8, 3), 60 * i, np.uint8) for i in range(3)]
    imageio.mimsave(tmp_path / "g.gif", frames, duration=gif_durations_ms(3, 5.0), loop=0)
    with Image.open(tmp_path / "g.gif") as gif:
        delays = []
        for k in range(gif.n_frames):
            gif.seek(k)
            delays.append(gif.info["duration"])
    assert delays == [200, 200, 3000]


def test_fig9_reaches_the_slowest_localized_trial():
    from actsense.engine.experiments.report import fig9_end

    quick = [(np.array([0.0, t]), np.array([0.0, 0.9])) for t in np.linspace(10, 20, 19)]
    slow = (np.array([0.0, 95.0]), np.array([0.0, 0.9]))
    series = {"random": [*quick, slow]}
    assert fig9_end(series) < 95.0  # the 90th percentile alone stops before it
    assert fig9_end(series, slowest_localized=95.0) >= 95.0


def test_every_page_the_docs_and_tasks_cite_exists():
    """A page named in a doc, the README or a task file's comments (`docs/x.md`, `[..](x.md)`,
    `DESIGN.md`) is there; the physics tasks point at the physics page."""
    import re

    missing = set()
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "tasks").rglob("*.yaml"))]:
        for name in re.findall(r"(?<![\w/.-])([\w/.-]*\w\.md)\b", path.read_text(encoding="utf-8")):
            if "://" in name or name.startswith("/") or any(part.isupper() for part in name.split("/")[:-1]):
                continue  # a URL, an absolute path, or a placeholder such as DIR/report.md
            if not any((base / name).exists() for base in (path.parent, ROOT, ROOT / "docs")):
                missing.add(f"{path.relative_to(ROOT)} -> {name}")
    assert not missing, sorted(missing)
    for task in (ROOT / "tasks" / "physics").glob("*.yaml"):
        head = "".join(task.read_text().splitlines(keepends=True)[:4])
        assert "docs/physics.md" in head and "docs/backends.md" not in head, task.name


def test_the_readme_says_which_extras_the_bench_report_and_plot_want():
    text = (ROOT / "README.md").read_text()
    commands = text.split("```bash\n", 1)[1].split("```", 1)[0]
    ci_line = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert "pytest" in ci_line and ci_line in commands.splitlines()  # CI runs exactly the README's command
    said = text.split("```", 2)[2].split("##", 1)[0]
    assert re.search(r"takes about \d+ minutes on 2 cores", said), said  # how long the newcomer waits
    assert "`dask` extra" in said and "`report` extra" in said and "'.[dask,report]'" in said


def test_the_cli_page_lists_every_command():
    parser = cli.build_parser()
    (sub,) = [a for a in parser._actions if a.dest == "command"]
    page = (ROOT / "docs" / "cli.md").read_text()
    usage = page.split("```console\n", 1)[1].split("```", 1)[0]
    table = page.split("| command | what it does |", 1)[1].split("\n\n", 1)[0]
    for name in sub.choices:
        assert name in usage, name
        assert f"[`{name}`]" in table or f"| `{name}` |" in table, name
    assert len(sub.choices) == 13


def test_the_reference_has_a_log_section_and_every_key_a_meaning():
    from actsense.engine.build.reference import reference_markdown

    text = reference_markdown()
    assert "\n## log\n" in text and "| `particles` | int | `200` |" in text.split("\n## log\n", 1)[1]
    empty = [row for row in text.splitlines() if row.startswith("| `") and row.endswith("|  |")]
    assert not empty, empty
    assert (ROOT / "docs" / "reference.md").read_text() == text  # committed as generated


def test_run_help_names_the_default_log_as_it_is_made():
    help_text = cli.build_parser("run")._subparsers._group_actions[0].choices["run"].format_help()
    assert "runs/<task>-seed<N>-<date>-<time>-<pid>.jsonl" in " ".join(help_text.split())
