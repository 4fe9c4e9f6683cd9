"""The verified variant of a task (tests/studies/verified_variant.py), built from its own YAML:
it validates, its graph enters a confirm subtask before ``localized`` and goes back when refuted,
and on the fig8 graph it is the bundled tasks/fig8/v_block_verified.yaml but for the name."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import yaml

from actsense.engine.build.loader import check_file, load_graph

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "studies"))
from verified_variant import CONFIRM, VariantError, verified_spec, write_verified  # noqa: E402


def _arcs(graph) -> list[tuple[str, str, str]]:
    """(from, to, event kind) of every arc of a resolved graph's spec, in file order."""
    out = []
    for arc in graph.spec.arcs:
        when = arc.when if isinstance(arc.when, str) else next(iter(arc.when.model_dump(exclude_none=True)))
        out.append((arc.from_, arc.to, str(when)))
    return out


def _errors(path: Path) -> list:
    return [d for d in check_file(path)[1] if d.severity == "error"]


@pytest.mark.parametrize("task", ["table2/cylinder_box", "physics/fig8_v_block_decoupled", "examples/angle_block_6dof"])
def test_variant_validates_and_verifies_before_localized(task, tmp_path):
    out = write_verified(ROOT / "tasks" / f"{task}.yaml", tmp_path)
    assert _errors(out) == []
    graph, _ = load_graph(out)
    spec = graph.spec
    assert spec.subtasks["V"].selection.model_dump(exclude_none=True)["confirm"].items() >= CONFIRM["confirm"].items()
    arcs = _arcs(graph)
    into_v = [a for a in arcs if a[1] == "V"]
    assert into_v and all(a[2] == "mass_within" for a in into_v)
    assert not [a for a in arcs if a[1] == "localized" and a[0] != "V"]  # only V says localized
    assert ("V", "localized", "confirmed") in arcs
    source = into_v[0][0]
    assert ("V", source, "refuted") in arcs
    # V is a copy of the subtask it verifies: the belief passes into it unchanged
    src, v = spec.subtasks[source], spec.subtasks["V"]
    assert (v.space, v.particles) == (src.space, src.particles)
    assert v.inference.model_dump() == src.inference.model_dump()


def test_fig8_variant_is_the_bundled_verified_graph(tmp_path):
    made = yaml.safe_load(write_verified(ROOT / "tasks" / "fig8" / "v_block_decoupled.yaml", tmp_path).read_text())
    bundled = yaml.safe_load((ROOT / "tasks" / "fig8" / "v_block_verified.yaml").read_text())
    assert made["name"] == "fig8_v_block_decoupled_verified"
    assert Path(made["object"]["mesh"]) == (ROOT / "tasks" / "meshes" / "v_block.stl").resolve()
    for key in ("name", "object"):
        made.pop(key), bundled.pop(key)
    made.pop("start"), bundled.pop("start")
    assert made == bundled


def test_default_arc_is_spelled_out_and_the_input_left_alone():
    data = {"name": "t", "subtasks": {"S": {"space": "C", "selection": "random"}}}
    out = verified_spec(data)
    assert "arcs" not in data and "V" not in data["subtasks"]
    assert out["arcs"] == [
        {"from": "S", "to": "V", "when": "mass_within"},
        {"from": "V", "to": "localized", "when": "confirmed"},
        {"from": "V", "to": "S", "when": "refuted"},
    ]
    assert out["start"] == "S" and out["subtasks"]["V"] == {"space": "C", "selection": CONFIRM}


def test_two_subtasks_reaching_localized_get_one_verifier_each():
    data = {
        "subtasks": {"A": {"space": "C"}, "B": {"space": "D"}},
        "arcs": [{"from": "*", "to": "localized", "when": "mass_within"}],
        "start": "A",
    }
    out = verified_spec(data)
    assert set(out["subtasks"]) == {"A", "B", "V_A", "V_B"}
    assert {"from": "V_B", "to": "B", "when": "refuted"} in out["arcs"]


@pytest.mark.parametrize(
    "data, field",
    [
        ({"subtasks": {}}, "'subtasks'"),
        ({"subtasks": {"S": {"graph": {"file": "x.yaml"}}}}, "'subtasks.S'"),
        ({"subtasks": {"S": {}}, "arcs": [{"from": "S", "to": "failed", "when": "contact"}]}, "'arcs'"),
        (
            {"subtasks": {"S": {}, "V": {}}, "arcs": [{"from": "S", "to": "localized", "when": "contact"}]},
            "'subtasks.V'",
        ),
    ],
)
def test_refusals_name_the_file_and_field(data, field):
    with pytest.raises(VariantError, match=rf"^my\.yaml: field {field}"):
        verified_spec(data, "my.yaml")
