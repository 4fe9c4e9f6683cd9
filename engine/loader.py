"""Two-pass loading (STYLE 3): structure (pydantic), then meaning; every problem collected.

``check_file`` returns every diagnostic of a file (for ``actsense validate``); ``load_task``
raises SpecError on any error and returns the built TaskGraph otherwise. Nested graph files
are checked too, their problems reported against their own lines.
"""
from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import pydantic

from actsense.primitives.errors import MeshError
from actsense.primitives.object_model import ObjectModel

from .build import TaskGraph, build_task
from .diagnostics import Diagnostic, did_you_mean, pydantic_errors_to_diagnostics, sort_diagnostics
from .errors import ActsenseError, SpecError
from .sweep_check import check_sweep_height, sweep_heights
from .spec import TERMINALS, NestedSubtaskSpec, TaskGraphSpec
from .yamlio import LoadedYaml, apply_overrides, load_yaml


class _Checker:
    """The meaning pass over a structurally valid spec."""

    def __init__(self, spec: TaskGraphSpec, loaded: LoadedYaml, stack: tuple[Path, ...]) -> None:
        self.spec = spec
        self.loaded = loaded
        self.stack = stack
        self.dir = Path(loaded.file).parent
        self.out: list[Diagnostic] = []
        self.model: ObjectModel | None = None
        self.terminals = set(TERMINALS) | set(spec.terminals)
        self.nested_specs: dict[Path, TaskGraphSpec] = {}

    def add(self, path: tuple, message: str, severity: str = "error", which: str = "auto") -> None:
        file, line, col = self.loaded.marks.locate(path, which)
        self.out.append(Diagnostic(file, line, col, severity, message, path))

    def unknown(self, path: tuple, what: str, name: str, choices) -> None:
        hint = did_you_mean(name, choices)
        choices = sorted(choices)
        tail = f" (did you mean '{hint}'?)" if hint else f"; known: {', '.join(choices) or 'none'}"
        self.add(path, f"unknown {what} '{name}'{tail}", which="value")

    # ------------------------------------------------------------------ whole file

    def run(self) -> list[Diagnostic]:
        s = self.spec
        self.check_mesh()
        self.check_scene()
        self.check_spaces(s.spaces, ("spaces",))
        self.check_graph((), s.spaces, s.subtasks, s.arcs, s.start, outer_exits=False)
        self.check_policies()
        return self.out

    def check_scene(self) -> None:
        s = self.spec
        ws = s.scene.workspace
        for axis in ("x", "y", "z"):
            lo, hi = getattr(ws, axis)
            if not hi > lo:
                self.add(("scene", "workspace", axis), f"workspace {axis} range [{lo}, {hi}] needs low < high", which="value")
        if ws.z[1] < s.scene.table_height + s.probe.radius:
            self.add(("scene", "workspace", "z"), "the workspace lies below the table surface plus the probe radius")

    def check_spaces(self, spaces: dict, at: tuple) -> None:
        ws = self.spec.scene.workspace
        for name, sp in spaces.items():
            ranges = sp.ranges()
            if not ranges:
                self.add((*at, name), f"space {name} has no DOF: give at least one of x, y, z, roll, pitch, yaw")
            for dof, (lo, hi) in ranges.items():
                if not hi > lo:
                    word = "empty" if hi == lo else "inverted"
                    self.add((*at, name, dof), f"{word} range for {dof}: [{lo}, {hi}] needs low < high", which="value")
            for dof in sp.fixed:
                if dof in ranges:
                    self.add((*at, name, "fixed", dof), f"{dof} is both a DOF of space {name} and fixed")
            for axis in ("x", "y"):
                r, wr = getattr(sp, axis), getattr(ws, axis)
                if r is not None and (r[0] < wr[0] or r[1] > wr[1]):
                    self.add((*at, name, axis), f"the object's {axis} range {list(r)} leaves the workspace {list(wr)}",
                             "warning", which="value")

    def check_mesh(self) -> None:
        path = self.dir / self.spec.object.mesh
        try:
            self.model = ObjectModel.from_file(path)
        except MeshError as exc:
            self.add(("object", "mesh"), str(exc), which="value")
            return
        for note in self.model.notes:
            self.add(("object", "mesh"), note, "warning", which="value")
        self.check_symmetry()
        b = self.model.mesh.bounds
        t = self.spec.object.target
        if t is not None and any(t[i] < b[0][i] - 0.01 or t[i] > b[1][i] + 0.01 for i in range(3)):
            self.add(("object", "target"), f"the target {list(t)} lies outside the mesh's bounds "
                     f"{b[0].round(4).tolist()} .. {b[1].round(4).tolist()}", "warning", which="value")

    def check_symmetry(self) -> None:
        """A target off an axis of symmetry cannot be localized when the yaw prior spans the turn."""
        t = self.spec.object.target
        spans = [sp.yaw[1] - sp.yaw[0] for sp in self.spec.spaces.values() if sp.yaw is not None]
        if t is None or not spans or len(self.model.mesh.faces) > 20000:
            return
        radius = self.spec.tolerance.radius
        for turn in self.model.yaw_symmetries:
            if max(spans) < turn:
                continue
            c, s = np.cos(turn), np.sin(turn)
            moved = np.hypot(t[0] * c - t[1] * s - t[0], t[0] * s + t[1] * c - t[1])
            if moved > radius:
                self.add(("object", "target"), f"the mesh looks the same after a {np.degrees(turn):.0f} degree turn about z "
                         f"and the yaw range spans it: touch cannot tell the two poses apart, and this target moves "
                         f"{moved * 1000:.0f} mm between them; put the target on the symmetry axis (x = y = 0)",
                         "warning", which="value")
                return

    # ------------------------------------------------------------------ one graph level

    def nested(self, at: tuple, st: NestedSubtaskSpec):
        """(spaces, subtasks, arcs, start, path prefix or None when from another file) of a nested graph."""
        g = st.graph
        if g.file is None:
            return g.spaces, g.subtasks, g.arcs, g.start, (*at, "graph")
        path = (self.dir / g.file).resolve()
        if path in self.stack:
            self.add((*at, "graph", "file"), f"nested graph file {g.file} includes itself", which="value")
            return None
        try:
            inner, diags = check_file(path, stack=self.stack)
        except ActsenseError as exc:
            self.add((*at, "graph", "file"), str(exc), which="value")
            return None
        self.out += diags
        if inner is None:
            self.add((*at, "graph", "file"), f"nested graph file {g.file} has errors (listed above)", which="value")
            return None
        self.nested_specs[path] = inner
        if inner.object.mesh and (path.parent / inner.object.mesh).resolve() != (self.dir / self.spec.object.mesh).resolve():
            self.add((*at, "graph", "file"), f"{g.file} describes another mesh; the outer task's object is used",
                     "warning", which="value")
        return inner.spaces, inner.subtasks, inner.arcs, inner.start, None

    def check_graph(self, at: tuple, spaces: dict, subtasks: dict, arcs, start, outer_exits: bool,
                    outer_spaces: dict | None = None) -> None:
        """Names, reachability, ways out and events of one graph; recurses into nested ones.

        at : YAML path of the mapping holding this graph's `subtasks` ("" for the top level)
        outer_exits : a parent graph has arcs out of the subtask holding this graph
        """
        all_spaces = dict(outer_spaces or {})
        all_spaces.update(spaces)
        if at:
            self.check_spaces(spaces, (*at, "spaces"))
        states = set(subtasks) | self.terminals
        names = list(subtasks)
        for name, st in subtasks.items():
            if isinstance(st, NestedSubtaskSpec):
                continue
            if st.space not in all_spaces:
                self.unknown((*at, "subtasks", name, "space"), "space", st.space, all_spaces)
            else:
                self.check_fit((*at, "subtasks", name), st, all_spaces[st.space])
                self.check_particles((*at, "subtasks", name), st, all_spaces[st.space])
        if start is None and len(subtasks) > 1:
            self.add((*at, "subtasks"), "several subtasks: say which one comes first with `start:`", which="key")
        elif start is not None and start not in subtasks:
            self.unknown((*at, "start"), "start subtask", start, subtasks)
        edges: dict[str, set[str]] = {n: set() for n in names}
        for i, arc in enumerate(arcs or []):
            here = (*at, "arcs", i)
            if arc.from_ != "*" and arc.from_ not in subtasks:
                self.unknown((*here, "from"), "subtask", arc.from_, subtasks)
                continue
            if arc.to not in states:
                self.unknown((*here, "to"), "state", arc.to, states)
                continue
            sources = names if arc.from_ == "*" else [arc.from_]
            for src in sources:
                edges[src].add(arc.to)
            self.check_event(here, arc, [subtasks[s] for s in sources], all_spaces, subtasks)
        if arcs is None:
            if self.spec.object.target is None:
                self.add(("object",), "no arcs: the default stop rule (mass within the tolerance) needs object.target",
                         which="key")
            for n in names:
                edges[n].add("localized")
        first = start if start in subtasks else (names[0] if len(subtasks) == 1 else None)
        if first is not None:
            seen, todo = {first}, deque([first])
            while todo:
                for nxt in edges.get(todo.popleft(), ()):
                    if nxt not in seen:
                        seen.add(nxt)
                        todo.append(nxt)
            for n in names:
                if n not in seen:
                    self.add((*at, "subtasks", n), f"subtask {n} is unreachable from the start {first}", "warning", "key")
            if not (seen & self.terminals) and not outer_exits:
                self.add((*at, "start") if start else (*at, "subtasks"),
                         f"no path from the start {first} to a terminal state ({', '.join(sorted(self.terminals))})",
                         which="key")
        for n in names:
            if not edges[n] and not outer_exits:
                self.add((*at, "subtasks", n), f"subtask {n} has no way out: no arc leaves it", which="key")
        for name, st in subtasks.items():
            if isinstance(st, NestedSubtaskSpec):
                inner = self.nested((*at, "subtasks", name), st)
                if inner is None:
                    continue
                g_spaces, g_subtasks, g_arcs, g_start, g_at = inner
                if g_at is None:
                    continue  # checked as its own file
                self.check_graph(g_at, g_spaces, g_subtasks, g_arcs, g_start, bool(edges[name]), all_spaces)

    def check_particles(self, at: tuple, st, space) -> None:
        """Warn when the particles are too few for the space's complexity (Eq. 1): below one per
        twenty grid cells the filter collapses onto a few particles and the stop rule is met
        by a belief narrower than the evidence."""
        from actsense.primitives.spaces import DEFAULT_RESOLUTION

        ranges = space.ranges()
        if not ranges or any(hi <= lo for lo, hi in ranges.values()):
            return
        cells = float(np.prod([(hi - lo) / space.resolution.get(d, DEFAULT_RESOLUTION[d]) for d, (lo, hi) in ranges.items()]))
        if st.particles < 0.05 * cells:
            self.add((*at, "particles"), f"{st.particles} particles for space {st.space}, whose complexity (Eq. 1) is "
                     f"{cells:,.0f} cells: fewer than one particle per 20 cells makes the belief overconfident; "
                     f"use at least {int(np.ceil(0.05 * cells)):,}", "warning", which="value")

    def check_fit(self, at: tuple, st, space) -> None:
        kind = st.model.kind
        dofs = set(space.ranges())
        if kind == "bounding_cylinder" and "yaw" in dofs:
            self.add((*at, "model"), "the bounding cylinder is the same at every yaw: yaw cannot be observed in this "
                     f"space ({st.space}); drop yaw or use the mesh", "warning", which="value")
        if kind != "bounding_cylinder" and "yaw" not in dofs:
            self.add((*at, "model"), f"the {kind} model is not rotation-invariant but space {st.space} has no yaw: "
                     "the object's yaw is taken as known; use bounding_cylinder if it is not", "warning", which="value")
        if st.actions.kind == "zigzag" and self.model is not None:
            self.check_sweeps(at, st, space)

    def check_sweeps(self, at: tuple, st, space) -> None:
        z = st.actions.body
        ws = self.spec.scene.workspace
        reach = self.model.radius_xy + self.spec.probe.radius + z.margin
        axis = z.axis
        r = getattr(space, axis)
        if r is None:
            return
        lo, hi = r[0] - reach, r[1] + reach
        wlo, whi = getattr(ws, axis)
        if lo < wlo or hi > whi:
            self.add((*at, "actions"), f"zig-zag sweeps along {axis} span [{lo:.3f}, {hi:.3f}] m but the workspace "
                     f"is [{wlo}, {whi}]: they are cut at the workspace's edge", "warning", which="key")
        height = sweep_heights(self.model, self.spec.probe.radius, z.height)[0][0]
        if self.spec.scene.table_height + height > ws.z[1]:
            self.add((*at, "actions"), "the sweep height lies above the workspace", which="key")
        check_sweep_height(self.add, at, z, self.model, self.spec.probe.radius)

    def check_event(self, at: tuple, arc, sources: list, spaces: dict, subtasks: dict) -> None:
        kind = arc.when.kind
        if kind == "mass_within" and self.spec.object.target is None:
            self.add((*at, "when"), "mass_within cannot fire: the object has no target point (object.target)", which="value")
        if kind == "finished":
            if any(not isinstance(s, NestedSubtaskSpec) for s in sources):
                self.add((*at, "when"), "finished fires only for a subtask that holds a nested graph", which="value")
            if arc.when.body not in self.terminals:
                self.unknown((*at, "when", "finished"), "terminal state", arc.when.body, self.terminals)
        if kind == "entropy_below":
            for s in sources:
                if isinstance(s, NestedSubtaskSpec) or s.space not in spaces:
                    continue
                ranges = spaces[s.space].ranges()
                if ranges:
                    h0 = float(np.sum(np.log([hi - lo for lo, hi in ranges.values() if hi > lo] or [1.0])))
                    if arc.when.body >= h0:
                        self.add((*at, "when"), f"entropy_below {arc.when.body} fires at once: a uniform belief over "
                                 f"{s.space} has entropy {h0:.2f}", "warning", which="value")
        if arc.transfer in ("lift", "project") and arc.to in subtasks:
            dest = subtasks[arc.to]
            for s in sources:
                if isinstance(s, NestedSubtaskSpec) or isinstance(dest, NestedSubtaskSpec):
                    continue
                a, b = set(spaces.get(s.space, _Empty()).ranges()), set(spaces.get(dest.space, _Empty()).ranges())
                if arc.transfer == "lift" and not a <= b:
                    self.add((*at, "transfer"), f"lift needs {dest.space} to hold every DOF of {s.space}", which="value")
                if arc.transfer == "project" and not b <= a:
                    self.add((*at, "transfer"), f"project needs {dest.space} to be a subset of {s.space}", which="value")

    def check_policies(self) -> None:
        s = self.spec
        names = set(s.subtasks)
        for pname, path in s.policies.items():
            for i, n in enumerate(path):
                if n.split(".")[0] not in names:
                    self.unknown(("policies", pname, i), "subtask", n, names)
        if s.default_policy is not None and s.default_policy != "random" and s.default_policy not in s.policies:
            self.unknown(("default_policy",), "policy", s.default_policy, list(s.policies) + ["random"])


class _Empty:
    def ranges(self) -> dict:
        return {}


def _structure(loaded: LoadedYaml) -> tuple[TaskGraphSpec | None, list[Diagnostic]]:
    if not isinstance(loaded.data, dict):
        return None, [Diagnostic(loaded.file, 1, 1, "error", "a task file holds a mapping (version, object, ...)")]
    try:
        return TaskGraphSpec.model_validate(loaded.data), []
    except pydantic.ValidationError as exc:
        return None, pydantic_errors_to_diagnostics(exc, loaded.marks, loaded.file, model=TaskGraphSpec)


def check_file(path: str | Path, overrides: list[str] | None = None,
               stack: tuple[Path, ...] = ()) -> tuple[TaskGraphSpec | None, list[Diagnostic]]:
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
        diags += _Checker(spec, loaded, (*stack, Path(path).resolve())).run()
    has_error = any(d.severity == "error" for d in diags)
    return (None if has_error else spec), sort_diagnostics(diags)


def _resolve_nested(path: Path) -> TaskGraphSpec:
    spec, diags = check_file(path)
    if spec is None:
        raise SpecError([d for d in diags if d.severity == "error"])
    return spec


def load_task(path: str | Path, overrides: list[str] | None = None) -> tuple[TaskGraph, list[Diagnostic]]:
    """A built TaskGraph and its warnings; SpecError listing every problem otherwise."""
    spec, diags = check_file(path, overrides)
    if spec is None:
        raise SpecError([d for d in diags if d.severity == "error"] or diags)
    try:
        return build_task(spec, path, _resolve_nested), [d for d in diags if d.severity == "warning"]
    except ActsenseError:
        raise
    except (ValueError, KeyError) as exc:  # a builder refused a combination the checks let through
        raise ActsenseError(f"{path}: cannot build the task: {exc}") from None
