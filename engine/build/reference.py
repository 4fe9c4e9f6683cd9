"""docs/reference.md, the YAML reference, generated from the spec model of the built-in choices
(``registry.spec_model(False)``; never edited by hand)."""

from __future__ import annotations

import types
import typing
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from actsense.engine.build.registry import spec_model
from actsense.engine.spec import models as S

HEADER = """# Task file reference

Generated from the spec models by `actsense schema` (do not edit by hand). Every mapping rejects
unknown keys. A primitive is chosen by a one-key mapping, `{name: {settings}}`; one that needs no
settings may be written as its bare name (`selection: random`). Lengths are metres, angles radians,
times seconds.
"""


def _sections(parts: S.SpecParts, spec: type[S.TaskGraphSpec]) -> list[tuple[str, type[BaseModel], str]]:
    return [
        ("Task graph (top level)", spec, ""),
        ("object", S.ObjectSpec, ""),
        ("scene", S.SceneSpec, ""),
        ("scene.workspace", S.WorkspaceSpec, ""),
        ("probe", S.ProbeSpec, ""),
        ("tolerance", S.ToleranceSpec, "Also the settings of the `mass_within` event."),
        (
            "limits",
            S.LimitsSpec,
            "Checked after every action, in every subtask; exceeding one ends the run in `failed`.",
        ),
        ("spaces.NAME", S.SpaceSpec, "A configuration space: give a `[low, high]` range for each DOF it holds."),
        ("subtasks.NAME", parts.subtask, "A subtask: the six primitives on one configuration space."),
        (
            "subtasks.NAME.graph",
            parts.graph,
            "A nested task graph instead of a subtask (`{graph: {...}}`). Its "
            "terminal states fire the parent's `finished` arcs; without one, the parent ends in the same terminal.",
        ),
        ("arcs[]", parts.arc, 'Checked in order after every action; `from: "*"` is any subtask of the same graph.'),
        ("log", S.LogSpec, "What the run log records besides every move, observation and arc (docs/runlog.md)."),
    ]


def _type(tp: Any) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Annotated:
        return _type(args[0])
    if origin in (typing.Union, types.UnionType):
        return " \\| ".join(_type(a) for a in args)
    if origin is typing.Literal:
        return " \\| ".join(f"`{a}`" for a in args)
    if origin in (list,):
        return f"list of {_type(args[0])}"
    if origin in (dict,):
        return f"mapping {_type(args[0])} → {_type(args[1])}"
    if origin is tuple:
        return "[" + ", ".join(_type(a) for a in args) + "]"
    if tp is type(None):
        return "null"
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _default(field) -> str:
    if field.is_required():
        return "**required**"
    d = field.default
    if d is PydanticUndefined:
        d = field.default_factory() if field.default_factory else None
    if isinstance(d, BaseModel):
        kind = next(iter(type(d).model_fields), "")
        return f"`{kind}`" if isinstance(d, S.Choice) else "(defaults)"
    if d in ({}, []):
        return "empty"
    return f"`{d}`"


def _table(model: type[BaseModel]) -> list[str]:
    rows = ["| key | type | default | meaning |", "|---|---|---|---|"]
    for name, f in model.model_fields.items():
        key = f.alias or name
        desc = (f.description or "").replace("|", "\\|")
        rows.append(f"| `{key}` | {_type(f.annotation)} | {_default(f)} | {desc} |")
    return rows


def _choices(title: str, members: Any, intro: str) -> list[str]:
    out = [f"## {title}", "", intro, ""]
    for model in members:
        ((name, f),) = model.model_fields.items()
        body = typing.get_args(f.annotation)[0] if typing.get_origin(f.annotation) is typing.Annotated else f.annotation
        if isinstance(body, type) and issubclass(body, BaseModel) and body.model_fields:
            out += [f"### `{name}`", "", (body.__doc__ or "").strip().split("\n")[0], ""] + _table(body) + [""]
        elif isinstance(body, type) and issubclass(body, BaseModel):
            out += [f"### `{name}`", "", "No settings: write `" + name + "`.", ""]
        else:
            desc = f.description or ""
            out += [f"### `{name}`", "", f"`{{{name}: {_type(f.annotation)}}}` — {desc}", ""]
    return out


def reference_markdown(spec: type[S.TaskGraphSpec] | None = None) -> str:
    """The reference of ``spec`` (default: the built-in choices only, as committed)."""
    spec = spec or spec_model(False)
    parts = spec.parts
    out = [HEADER]
    for title, model, note in _sections(parts, spec):
        out += [f"## {title}", ""]
        if note:
            out += [note, ""]
        out += _table(model) + [""]
    out += _choices(
        "Object models (`subtasks.NAME.model`)",
        parts.members["models"].values(),
        "`object` is the mesh itself; the others are shapes derived from it.",
    )
    out += _choices("Action spaces (`subtasks.NAME.actions`)", parts.members["actions"].values(), "")
    out += _choices("Inference schemes (`subtasks.NAME.inference`)", parts.members["inference"].values(), "")
    out += _choices("Action selection (`subtasks.NAME.selection`)", parts.members["selection"].values(), "")
    out += _choices("Events (`arcs[].when`)", parts.members["events"].values(), "Evaluated after every action.")
    out += _choices("Backends (`backend`)", S.choice_members(S.BackendChoice), "Defaults for the backend a run uses.")
    out += ["## backend.sim.true_pose", ""] + _table(S.PoseSpec) + [""]
    out += ["## backend.remote.timeouts", ""] + _table(S.RemoteTimeoutsSpec) + [""]
    return "\n".join(out).rstrip() + "\n"
