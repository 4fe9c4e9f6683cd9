"""Two-pass loading (STYLE 3): structure (pydantic), then meaning; every problem collected.

``check_file`` returns every diagnostic of a file (for ``actsense validate``); ``load_task``
raises SpecError on any error and returns the built TaskGraph otherwise.
"""
from __future__ import annotations

from pathlib import Path

import pydantic

from actsense.primitives.errors import MeshError
from actsense.primitives.object_model import ObjectModel

from .build import TaskGraph, build_task
from .diagnostics import Diagnostic, did_you_mean, pydantic_errors_to_diagnostics, sort_diagnostics
from .errors import ActsenseError, SpecError
from .spec import TERMINALS, TaskGraphSpec
from .yamlio import LoadedYaml, apply_overrides, load_yaml


class _Checker:
    """The meaning pass over a structurally valid spec."""

    def __init__(self, spec: TaskGraphSpec, loaded: LoadedYaml) -> None:
        self.spec = spec
        self.loaded = loaded
        self.out: list[Diagnostic] = []

    def add(self, path: tuple, message: str, severity: str = "error", which: str = "auto") -> None:
        file, line, col = self.loaded.marks.locate(path, which)
        self.out.append(Diagnostic(file, line, col, severity, message, path))

    def unknown(self, path: tuple, what: str, name: str, choices) -> None:
        hint = did_you_mean(name, choices)
        choices = sorted(choices)
        tail = f" (did you mean '{hint}'?)" if hint else f"; known: {', '.join(choices) or 'none'}"
        self.add(path, f"unknown {what} '{name}'{tail}", which="value")

    def run(self) -> list[Diagnostic]:
        s = self.spec
        for name, sp in s.spaces.items():
            ranges = sp.ranges()
            if not ranges:
                self.add(("spaces", name), f"space {name} has no DOF: give at least one of x, y, z, roll, pitch, yaw")
            for dof, (lo, hi) in ranges.items():
                if not hi > lo:
                    word = "empty" if hi == lo else "inverted"
                    self.add(("spaces", name, dof), f"{word} range for {dof}: [{lo}, {hi}] needs low < high", which="value")
            for dof in sp.fixed:
                if dof in ranges:
                    self.add(("spaces", name, "fixed", dof), f"{dof} is both a DOF of {name} and fixed")
        states = set(s.subtasks) | set(TERMINALS) | set(s.terminals)
        for name, st in s.subtasks.items():
            if st.space not in s.spaces:
                self.unknown(("subtasks", name, "space"), "space", st.space, s.spaces)
        if s.start is None and len(s.subtasks) > 1:
            self.add(("subtasks",), "several subtasks: say which one comes first with `start:`")
        elif s.start is not None and s.start not in s.subtasks:
            self.unknown(("start",), "start subtask", s.start, s.subtasks)
        for i, arc in enumerate(s.arcs or []):
            if arc.from_ != "*" and arc.from_ not in s.subtasks:
                self.unknown(("arcs", i, "from"), "subtask", arc.from_, s.subtasks)
            if arc.to not in states:
                self.unknown(("arcs", i, "to"), "state", arc.to, states)
        ws = s.scene.workspace
        for axis in ("x", "y", "z"):
            lo, hi = getattr(ws, axis)
            if not hi > lo:
                self.add(("scene", "workspace", axis), f"workspace {axis} range [{lo}, {hi}] needs low < high", which="value")
        if ws.z[1] < s.scene.table_height + s.probe.radius:
            self.add(("scene", "workspace", "z"), "the workspace lies below the table surface plus the probe radius")
        for name, sp in s.spaces.items():
            for axis in ("x", "y"):
                r = getattr(sp, axis)
                wr = getattr(ws, axis)
                if r is not None and (r[0] < wr[0] or r[1] > wr[1]):
                    self.add(("spaces", name, axis), f"the object's {axis} range {list(r)} leaves the workspace {list(wr)}",
                             "warning", which="value")
        self.check_mesh()
        return self.out

    def check_mesh(self) -> None:
        path = (Path(self.loaded.file).parent / self.spec.object.mesh)
        try:
            model = ObjectModel.from_file(path)
        except MeshError as exc:
            self.add(("object", "mesh"), str(exc), which="value")
            return
        for note in model.notes:
            self.add(("object", "mesh"), note, "warning", which="value")
        b = model.mesh.bounds
        t = self.spec.object.target
        slack = 0.01
        if any(t[i] < b[0][i] - slack or t[i] > b[1][i] + slack for i in range(3)):
            self.add(("object", "target"), f"the target {list(t)} lies outside the mesh's bounds "
                     f"{b[0].round(4).tolist()} .. {b[1].round(4).tolist()}", "warning", which="value")


def _structure(loaded: LoadedYaml) -> tuple[TaskGraphSpec | None, list[Diagnostic]]:
    if not isinstance(loaded.data, dict):
        return None, [Diagnostic(loaded.file, 1, 1, "error", "a task file holds a mapping (version, object, ...)")]
    try:
        return TaskGraphSpec.model_validate(loaded.data), []
    except pydantic.ValidationError as exc:
        return None, pydantic_errors_to_diagnostics(exc, loaded.marks, loaded.file, model=TaskGraphSpec)


def check_file(path: str | Path, overrides: list[str] | None = None) -> tuple[TaskGraphSpec | None, list[Diagnostic]]:
    """Every diagnostic of a task file (warnings too), sorted; the spec when it is valid.

    Raises ActsenseError (not SpecError) only when the file cannot be read at all.
    """
    try:
        loaded = load_yaml(path)
    except SpecError as exc:
        return None, sort_diagnostics(exc.diagnostics)
    if overrides:
        apply_overrides(loaded.data, loaded.marks, overrides, loaded.warnings)
    spec, diags = _structure(loaded)
    diags = list(loaded.warnings) + diags
    if spec is not None:
        diags += _Checker(spec, loaded).run()
    has_error = any(d.severity == "error" for d in diags)
    return (None if has_error else spec), sort_diagnostics(diags)


def load_task(path: str | Path, overrides: list[str] | None = None) -> tuple[TaskGraph, list[Diagnostic]]:
    """A built TaskGraph and its warnings; SpecError listing every problem otherwise."""
    spec, diags = check_file(path, overrides)
    if spec is None:
        raise SpecError([d for d in diags if d.severity == "error"] or diags)
    try:
        return build_task(spec, path), [d for d in diags if d.severity == "warning"]
    except ActsenseError:
        raise
    except (ValueError, KeyError) as exc:  # a builder refused a combination the checks let through
        raise ActsenseError(f"{path}: cannot build the task: {exc}") from None
