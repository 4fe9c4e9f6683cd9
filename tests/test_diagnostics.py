"""Diagnostic formatting, did-you-mean, and pydantic errors placed at YAML lines."""

import textwrap
from typing import Annotated, Literal, Optional, Union

import pytest
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from actsense.engine.spec.diagnostics import Diagnostic, did_you_mean, format_path, pydantic_errors_to_diagnostics
from actsense.engine.errors import ActsenseError, BackendError, ConfigError, MeshError, SpecError, WorkspaceError
from actsense.engine.spec.yamlio import apply_overrides, load_yaml_text

# --- Diagnostic, did_you_mean, errors ----------------------------------------------------


def test_diagnostic_format_and_dict():
    d = Diagnostic("task.yaml", 3, 7, "error", "boom", ("a", 0))
    assert d.format() == "task.yaml:3:7: error: boom" == str(d)
    assert d.to_dict() == {
        "file": "task.yaml",
        "line": 3,
        "col": 7,
        "severity": "error",
        "message": "boom",
        "path": ["a", 0],
    }


def test_format_path():
    assert format_path(("subtasks", "S1", "probes", 0)) == "subtasks.S1.probes.0"
    assert format_path(()) == ""


@pytest.mark.parametrize(
    "name, expected",
    [
        ("sigmap", "sigma_p"),
        ("Sigma_P", "sigma_p"),
        ("particle", "particles"),
        ("zzz", None),
    ],
)
def test_did_you_mean(name, expected):
    assert did_you_mean(name, ["sigma_p", "particles", "kind"]) == expected


def test_did_you_mean_no_choices():
    assert did_you_mean("x", []) is None


def test_exception_family():
    for cls in (SpecError, MeshError, BackendError, WorkspaceError, ConfigError):
        assert issubclass(cls, ActsenseError)
    import actsense.primitives.errors as perrors

    assert ActsenseError is perrors.ActsenseError  # one family across engine and primitives
    assert MeshError is perrors.MeshError and WorkspaceError is perrors.WorkspaceError
    assert str(ActsenseError("cannot read x.yaml")) == "cannot read x.yaml"
    d1 = Diagnostic("f", 1, 1, "error", "a")
    d2 = Diagnostic("f", 2, 1, "warning", "b")
    s = SpecError([d1, d2])
    assert str(s) == "f:1:1: error: a\nf:2:1: warning: b"
    assert s.errors == [d1] and s.diagnostics == [d1, d2]


# --- pydantic mapping -----------------------------------------------------------------------

FORBID = ConfigDict(extra="forbid")


class Particle(BaseModel):
    model_config = FORBID
    kind: Literal["particle"]
    sigma_p: float = Field(gt=0)
    particles: int = 1000


class Grid(BaseModel):
    model_config = FORBID
    kind: Literal["grid"]
    step: float


Inference = Annotated[Union[Particle, Grid], Field(discriminator="kind")]


class Subtask(BaseModel):
    model_config = FORBID
    inference: Inference
    probes: list[Inference] = []
    dof: Union[int, list[int]] = 0


class Spec(BaseModel):
    model_config = FORBID
    name: str
    subtasks: dict[str, Subtask]
    backend: Optional[Grid] = None


SPEC = """\
name: demo
subtasks:
  S1:
    inference:
      kind: particle
      sigma_p: -1
      sigmap: 2
    probes:
      - kind: gird
      - step: 1
      - {kind: grid}
    dof: x
  S2:
    inference: {kind: particle, sigma_p: 1, particles: many}
backend:
  kind: grid
  stepp: 1
namez: a
"""


def diagnose(text, model=Spec, overrides=()):
    y = load_yaml_text(textwrap.dedent(text), "t.yaml")
    apply_overrides(y.data, y.marks, list(overrides))
    with pytest.raises(ValidationError) as info:
        model.model_validate(y.data)
    return pydantic_errors_to_diagnostics(info.value, y.marks, "t.yaml", model=model)


def test_pydantic_errors_full_listing():
    assert [d.format() for d in diagnose(SPEC)] == [
        "t.yaml:6:16: error: subtasks.S1.inference.sigma_p: Input should be greater than 0",
        "t.yaml:7:7: error: subtasks.S1.inference: unknown key 'sigmap' (did you mean 'sigma_p'?)",
        "t.yaml:9:15: error: subtasks.S1.probes.0: unknown kind 'gird' (did you mean 'grid'?); "
        "expected one of: particle, grid",
        "t.yaml:10:9: error: subtasks.S1.probes.1: missing key 'kind' (one of: particle, grid)",
        "t.yaml:11:9: error: subtasks.S1.probes.2: missing required key 'step'",
        "t.yaml:12:10: error: subtasks.S1.dof: Input should be a valid integer, unable to parse string as an integer",
        "t.yaml:12:10: error: subtasks.S1.dof: Input should be a valid list",
        "t.yaml:14:56: error: subtasks.S2.inference.particles: Input should be a valid integer, "
        "unable to parse string as an integer",
        "t.yaml:15:1: error: backend: missing required key 'step'",
        "t.yaml:17:3: error: backend: unknown key 'stepp' (did you mean 'step'?)",
        "t.yaml:18:1: error: unknown key 'namez' (did you mean 'name'?)",
    ]


def test_pydantic_errors_paths_drop_union_tags():
    paths = {d.path for d in diagnose(SPEC)}
    assert ("subtasks", "S1", "inference", "sigma_p") in paths  # not (..., "particle", "sigma_p")
    assert ("subtasks", "S1", "dof") in paths  # not (..., "dof", "int")
    assert all("particle" not in p and "grid" not in p for p in paths)


def test_pydantic_errors_without_model_still_place_and_strip():
    y = load_yaml_text(SPEC, "t.yaml")
    with pytest.raises(ValidationError) as info:
        Spec.model_validate(y.data)
    got = {d.format() for d in pydantic_errors_to_diagnostics(info.value, y.marks)}
    assert "t.yaml:6:16: error: subtasks.S1.inference.sigma_p: Input should be greater than 0" in got
    assert "t.yaml:7:7: error: subtasks.S1.inference: unknown key 'sigmap'" in got  # no model: no hint
    assert "t.yaml:11:9: error: subtasks.S1.probes.2: missing required key 'step'" in got
    assert any(s.startswith("t.yaml:12:10: error: subtasks.S1.dof: Input should be a valid list") for s in got)


def test_unknown_key_without_near_match_lists_allowed_keys():
    [d] = diagnose("name: n\nsubtasks: {}\nwhatever: 1\n")
    assert d.format() == "t.yaml:3:1: error: unknown key 'whatever'; allowed keys: name, subtasks, backend"


def test_missing_top_level_key_at_1_1():
    [d] = diagnose("subtasks: {}\n")
    assert d.format() == "t.yaml:1:1: error: missing required key 'name'"
    assert d.path == ("name",)


def test_override_errors_report_set_origin():
    [d] = diagnose(
        "name: n\nsubtasks:\n  S1:\n    inference: {kind: particle, sigma_p: 1}\n",
        overrides=["subtasks.S1.inference.sigma_p=-2"],
    )
    assert d.format() == (
        "<--set subtasks.S1.inference.sigma_p>:1:1: error: "
        "subtasks.S1.inference.sigma_p: Input should be greater than 0"
    )


def test_override_int_value_passes_validation():
    y = load_yaml_text("name: n\nsubtasks:\n  S1:\n    inference: {kind: particle, sigma_p: 1}\n")
    apply_overrides(y.data, y.marks, ["subtasks.S1.inference.particles=5000"])
    assert Spec.model_validate(y.data).subtasks["S1"].inference.particles == 5000


class Kinded(BaseModel):
    """A union member whose tag equals a real key of its parent: only the model can tell."""

    model_config = FORBID
    kind: Literal["grid"]
    grid: dict[str, float] = {}
    rate: float = 1.0


class Holder(BaseModel):
    model_config = FORBID
    b: Annotated[Union[Kinded, Particle], Field(discriminator="kind")]


def test_tag_equal_to_a_real_key_is_resolved_by_the_model():
    text = "b:\n  kind: grid\n  grid: {x: 1}\n  rate: fast\n"
    [d] = diagnose(text, model=Holder)
    assert d.path == ("b", "rate")
    assert (d.line, d.col) == (4, 9)


def test_value_error_prefix_is_stripped():
    from pydantic import field_validator

    class M(BaseModel):
        model_config = FORBID
        mesh: str

        @field_validator("mesh")
        @classmethod
        def stl(cls, v):
            if not v.endswith(".stl"):
                raise ValueError("mesh must be an .stl file")
            return v

    [d] = diagnose("mesh: part.obj\n", model=M)
    assert d.format() == "t.yaml:1:7: error: mesh: mesh must be an .stl file"


def test_block_mapping_value_error_points_at_key():
    got = diagnose("name: n\nsubtasks:\n  - a\n")
    assert [x.format() for x in got] == ["t.yaml:2:1: error: subtasks: Input should be a valid dictionary"]


# --- the built-ins' check hooks, placed like any plugin's ------------------------------------


def test_built_in_event_checks_land_on_their_settings(tmp_path):
    """finished's and entropy_below's checks are their entries' hooks (engine/build/builtins/)."""
    from conftest import ROOT

    from actsense.engine.build.loader import check_file

    broken = ROOT / "tests" / "broken"
    text = (broken / "finished_on_plain_subtask.yaml").read_text().replace("v_block.stl", str(broken / "v_block.stl"))
    text = text.replace("when: {finished: localized}", "when: {finished: localised}")
    text = text.replace("when: {mass_within: {radius: 0.005, at_least: 0.8}}", "when: {entropy_below: 50}")
    path = tmp_path / "t.yaml"
    path.write_text(text)
    _, diags = check_file(path)
    lines = text.splitlines()
    where = {d.message: (d.line, d.col) for d in diags}
    row = next(i for i, t in enumerate(lines, 1) if "localised" in t)
    unknown = "finished: unknown terminal state 'localised' (did you mean 'localized'?)"
    assert where[unknown] == (row, lines[row - 1].index("localised") + 1)
    row = next(i for i, t in enumerate(lines, 1) if "entropy_below" in t)
    msg = next(d for d in diags if d.message.startswith("entropy_below 50.0 fires at once"))
    assert (msg.line, msg.col, msg.severity) == (row, lines[row - 1].index("{entropy_below") + 1, "warning")
