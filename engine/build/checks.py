"""The meaning pass, the second of loading's two (structure, then meaning), over a structurally valid spec and its resolved graph.

Every check reads the :class:`ResolvedGraph` (engine/build/graph.py) and the mesh's cached facts
(engine/build/mesh_facts.py); nothing here walks the spec's graph or loads a mesh itself. Each
problem becomes a Diagnostic at its YAML line.

What concerns one choice's settings is that choice's entry's check hook (engine/build/builtins/
for the built-ins, and plugins'), run here for every choice a subtask or arc names; what
concerns the graph (spaces, names, reachability, transfers) is checked here.
"""

from __future__ import annotations

import math
from collections import deque

from actsense.primitives.errors import MeshError
from actsense.primitives.complexity import DEFAULT_RESOLUTION, complexity

from actsense.engine.build.entry import CheckContext, Entry, Problem
from actsense.engine.build.graph import Edge, Level, ResolvedGraph
from actsense.engine.build.faces import face_choice, weights_note
from actsense.engine.build.mesh_facts import (
    UNIT_M,
    MeshFacts,
    is_size_note,
    mesh_facts,
    rest_index,
    stable_pose_probabilities,
)
from actsense.engine.build.registry import ACTION_SPACES, EVENT_REGISTRY, INFERENCE, MODELS, SELECTORS
from actsense.engine.spec.diagnostics import Diagnostic, did_you_mean
from actsense.engine.spec.models import Choice, NestedSubtaskSpec, SubtaskSpec
from actsense.engine.spec.safe_names import name_diagnostics
from actsense.engine.spec.yamlio import LoadedYaml


def _length(m: float) -> str:
    """A length in the unit a person would say it in."""
    if m >= 1.0:
        return f"{m:.3g} m"
    if m >= 0.001:
        return f"{m * 1000:.3g} mm"
    return f"{m * 1e6:.3g} µm"


def pose_outside_spaces(pose: dict, spaces: dict[str, dict]) -> list[tuple[str, str]]:
    """[(dof, why)] for each DOF of ``pose`` (dof -> value or None) that lies outside the range of
    every space having it (``spaces``: name -> {dof: (low, high)}); DOFs no space has are fine."""
    out = []
    for dof, v in pose.items():
        if v is None:
            continue
        having = {name: r[dof] for name, r in spaces.items() if dof in r}
        if having and not any(lo <= v <= hi for lo, hi in having.values()):
            ranges = ", ".join(f"space {n} [{lo:g}, {hi:g}]" for n, (lo, hi) in having.items())
            out.append(
                (
                    dof,
                    f"{dof}={v:g} lies outside the {dof} range of {ranges}: the belief is drawn inside the "
                    "spaces, so it never holds this pose and the run cannot localize",
                )
            )
    return out


class Checker:
    """Collects the diagnostics of one file: scene, spaces, mesh, every graph level, policies."""

    def __init__(self, graph: ResolvedGraph, loaded: LoadedYaml) -> None:
        self.graph = graph
        self.spec = graph.spec
        self.loaded = loaded
        self.out: list[Diagnostic] = []
        self.facts: MeshFacts | None = None
        self.terminals = set(graph.terminals)
        self._carried_cache: dict[str, dict[str, set[str]]] = {}  # level prefix -> carried_in

    def add(self, path: tuple, message: str, severity: str = "error", which: str = "auto") -> None:
        file, line, col = self.loaded.marks.locate(path, which)
        self.out.append(Diagnostic(file, line, col, severity, message, path))

    def unknown(self, path: tuple, what: str, name: str, choices) -> None:
        hint = did_you_mean(name, choices)
        tail = f" (did you mean '{hint}'?)" if hint else f"; known: {', '.join(sorted(choices)) or 'none'}"
        self.add(path, f"unknown {what} '{name}'{tail}", which="value")

    def run(self) -> list[Diagnostic]:
        self.out += name_diagnostics(self.spec, self.loaded)
        for issue in self.graph.issues:
            self.add(issue.at, issue.message, issue.severity, issue.which)
        self.check_mesh()
        self.check_scene()
        for level in self.graph.levels.values():
            if level.at is not None:
                self.check_level(level)
        self.check_policies()
        self.check_true_pose()
        return self.out

    # ------------------------------------------------------------------ object and scene

    def check_scene(self) -> None:
        s = self.spec
        ws = s.scene.workspace
        for axis in ("x", "y", "z"):
            lo, hi = getattr(ws, axis)
            if not hi > lo:
                self.add(
                    ("scene", "workspace", axis), f"workspace {axis} range [{lo}, {hi}] needs low < high", which="value"
                )
        if ws.z[1] < s.scene.table_height + s.probe.radius:
            self.add(("scene", "workspace", "z"), "the workspace lies below the table surface plus the probe radius")

    def check_mesh(self) -> None:
        o = self.spec.object
        path = self.graph.file.parent / o.mesh
        try:
            self.facts = mesh_facts(path, o.units, o.up, rest_index(self.spec))
        except MeshError as exc:
            self.add(("object", "mesh"), str(exc), which="value")
            return
        for note in self.facts.notes:
            if not is_size_note(note):  # the size is judged against the declared units below
                self.add(("object", "mesh"), note, "warning", which="value")
        self.check_units(path)
        self.check_symmetry()
        lo, hi = self.facts.bounds
        t = o.target
        if t is not None and any(t[i] < lo[i] - 0.01 or t[i] > hi[i] + 0.01 for i in range(3)):
            self.add(
                ("object", "target"),
                f"the target {list(t)} lies outside the mesh's bounds "
                f"{[round(v, 4) for v in lo]} .. {[round(v, 4) for v in hi]}",
                "warning",
                which="value",
            )

    def check_units(self, path) -> None:
        """The mesh's size read in its `units:` against the probe and the workspace: smaller than the
        probe's radius it cannot be localized (an error); under 2 mm or over 5 m it is suspicious
        (a warning). Either names the units that give a plausible part, each with its size."""
        o, s = self.spec.object, self.spec
        lo, hi = self.facts.bounds
        size = max(h - low for low, h in zip(lo, hi))  # m, as read in o.units
        if 0.002 <= size <= 5.0:
            return
        raw = size / UNIT_M[o.units]
        ws = s.scene.workspace
        reach = max(ws.x[1] - ws.x[0], ws.y[1] - ws.y[0], ws.z[1] - ws.z[0])
        others = [
            f"`units: {u}` (it is then {_length(raw * m)})"
            for u, m in UNIT_M.items()
            if u != o.units and 2.0 * s.probe.radius <= raw * m <= reach
        ]
        given = "units" in o.model_fields_set
        told = (
            f"object.units is {o.units}{'' if given else ' (the default)'}: the mesh {path.name} is then "
            f"{_length(size)} across ({raw:.4g} units)"
        )
        hint = ""
        if others:
            fix = f"write {' or '.join(others)}" if given else f"add the line {' or '.join(others)} under `object:`"
            hint = f"; if the file is in other units, {fix}"
        at = ("object", "units") if given else ("object", "mesh")
        if size < s.probe.radius:
            why = f"smaller than the probe's radius ({_length(s.probe.radius)}), so no touch can localize it"
            self.add(at, f"{told}, {why}{hint}", which="value")
        else:
            self.add(at, f"{told}, {'under 2 mm' if size < 0.002 else 'over 5 m'}{hint}", "warning", which="value")

    def check_true_pose(self) -> None:
        """A simulated backend's `true_pose` outside every space with that DOF: the belief never
        holds it (particles are drawn inside the spaces), so the run cannot localize."""
        b = self.spec.backend
        pose = getattr(b.body, "true_pose", None) if b.kind in ("sim", "physics") else None
        if pose is None:
            return
        spaces = {name: sp.ranges() for name, sp in self.all_spaces().items()}
        for dof, message in pose_outside_spaces(pose.model_dump(), spaces):
            self.add(("backend", b.kind, "true_pose", dof), f"backend.{b.kind}.true_pose.{dof}: {message}")

    def all_spaces(self) -> dict:
        out = {}
        for level in self.graph.levels.values():
            out.update(level.spaces)
        return out

    def check_symmetry(self) -> None:
        """A target off an axis of symmetry cannot be localized when the yaw prior spans the turn."""
        t = self.spec.object.target
        spans = [sp.yaw[1] - sp.yaw[0] for sp in self.spec.spaces.values() if sp.yaw is not None]
        if t is None or not spans:
            return
        for turn in self.facts.yaw_symmetries:
            if max(spans) < turn:
                continue
            c, s = math.cos(turn), math.sin(turn)
            moved = math.hypot(t[0] * c - t[1] * s - t[0], t[0] * s + t[1] * c - t[1])
            if moved > self.spec.tolerance.radius:
                self.add(
                    ("object", "target"),
                    f"the mesh looks the same after a {math.degrees(turn):.0f} degree turn about z "
                    f"and the yaw range spans it: touch cannot tell the two poses apart, and this target moves "
                    f"{moved * 1000:.0f} mm between them; put the target on the symmetry axis (x = y = 0)",
                    "warning",
                    which="value",
                )
                return

    # ------------------------------------------------------------------ one graph level

    def check_level(self, level: Level) -> None:
        """Spaces, subtasks, start, arcs, reachability and ways out of one graph."""
        at = level.at
        if not level.subtasks:
            self.add((*at, "subtasks"), "no subtasks: a graph needs at least one", which="key")
            return
        self.check_spaces(level.own_spaces, (*at, "spaces"))
        for name, st in level.subtasks.items():
            if isinstance(st, SubtaskSpec):
                self.check_subtask(level, name, st)
        if level.start is None and len(level.subtasks) > 1:
            self.add((*at, "subtasks"), "several subtasks: say which one comes first with `start:`", which="key")
        elif level.start is not None and level.start not in level.subtasks:
            self.unknown((*at, "start"), "start subtask", level.start, level.subtasks)
        self.check_arcs(level)
        self.check_paths(level)

    def check_spaces(self, spaces: dict, at: tuple) -> None:
        ws = self.spec.scene.workspace
        for name, sp in spaces.items():
            ranges = sp.ranges()
            if not ranges and sp.face is None:
                self.add((*at, name), f"space {name} has no DOF: give at least one of x, y, z, roll, pitch, yaw")
            if sp.face is not None:
                self.check_face(name, sp, (*at, name))
            for dof, (lo, hi) in ranges.items():
                if not hi > lo:
                    word = "empty" if hi == lo else "inverted"
                    self.add((*at, name, dof), f"{word} range for {dof}: [{lo}, {hi}] needs low < high", which="value")
            for dof in sp.fixed:
                if dof in ranges:
                    self.add((*at, name, "fixed", dof), f"{dof} is both a DOF of space {name} and fixed")
            for axis in ("x", "y"):
                r, wr = getattr(sp, axis), getattr(ws, axis)
                if r is not None and (r[1] < wr[0] or r[0] > wr[1]):
                    self.add(
                        (*at, name, axis),
                        f"space {name}: the object's {axis} range {list(r)} lies wholly outside the workspace's "
                        f"{axis} range {list(wr)} (scene.workspace.{axis}): no move can reach the object",
                        which="value",
                    )
                elif r is not None and (r[0] < wr[0] or r[1] > wr[1]):
                    self.add(
                        (*at, name, axis),
                        f"the object's {axis} range {list(r)} leaves the workspace {list(wr)}",
                        "warning",
                        which="value",
                    )

    def face_count(self, face) -> int:
        """How many values a space spec's face DOF has: 1 without one, the mesh's stable poses
        for `any` (2, their least, when the mesh did not load), else the numbers given."""
        if face is None:
            return 1
        if face != "any":
            return max(len(face), 1)
        if self.facts is None:
            return 2
        o = self.spec.object
        try:
            probs = stable_pose_probabilities(self.graph.file.parent / o.mesh, o.units, o.up, rest_index(self.spec))
        except MeshError:
            return 2
        return max(len(probs), 1)

    def check_face(self, name: str, sp, at: tuple) -> None:
        """The face DOF: z, roll and pitch come from the face; its numbers name stable poses of
        the part; a choice needs more than one stable pose; user weights are sensible."""
        for dof in ("z", "roll", "pitch"):
            if getattr(sp, dof) is not None:
                self.add((*at, dof), f"space {name}: with a face DOF, {dof} comes from the face; leave it out")
            if dof in sp.fixed:
                self.add((*at, "fixed", dof), f"space {name}: with a face DOF, {dof} comes from the face; leave it out")
        if self.facts is None:  # the mesh did not load (reported there)
            return
        o = self.spec.object
        try:
            probs = stable_pose_probabilities(self.graph.file.parent / o.mesh, o.units, o.up, rest_index(self.spec))
            face_choice(sp.face, probs)
        except (MeshError, ValueError) as exc:
            self.add((*at, "face"), f"space {name}: {exc}", which="value")
            return
        note = weights_note(sp.face)
        if note:
            self.add((*at, "face"), f"space {name}: {note}", "warning", which="value")

    def check_subtask(self, level: Level, name: str, st: SubtaskSpec) -> None:
        at = (*level.at, "subtasks", name)
        space = level.spaces.get(st.space)
        if space is None:
            self.unknown((*at, "space"), "space", st.space, level.spaces)
        known = set() if space is None else self.carried_in(level).get(name, set())
        if space is not None:
            self.check_particles(at, st, space, known)
        left_out = frozenset(known - set(space.ranges())) if space is not None else frozenset()
        self.check_choices(at, level, level.q(name), st, space, left_out)

    def carried_in(self, level: Level) -> dict[str, set[str]]:
        """Per subtask of ``level``, the DOFs whose estimate every way into it brings along: a
        subtask entered only by `carry` arcs (never the start) holds, from each source, that
        source's DOFs and what was carried into it. The greatest fixed point, so a loop of carry
        arcs keeps what its way in from the start brings. Computed once per graph level."""
        if level.prefix not in self._carried_cache:
            self._carried_cache[level.prefix] = self._carried_in(level)
        return self._carried_cache[level.prefix]

    def _carried_in(self, level: Level) -> dict[str, set[str]]:
        dofs = {}
        for n, st in level.subtasks.items():
            sp = level.spaces.get(st.space) if isinstance(st, SubtaskSpec) else None
            dofs[n] = set() if sp is None or sp.face is not None else set(sp.ranges())
        into: dict[str, list] = {n: [] for n in level.subtasks}
        for e in self.graph.edges:
            if e.scope == level.prefix and e.local_dest in into:
                into[e.local_dest].append(e)
        everything = {"x", "y", "z", "roll", "pitch", "yaw"}
        base = {n for n, es in into.items() if n == level.first or not es or any(e.transfer != "carry" for e in es)}
        est = {n: set() if n in base else set(everything) for n in level.subtasks}
        changed = True
        while changed:
            changed = False
            for n in level.subtasks:
                if n in base:
                    continue
                new = set(everything)
                for e in into[n]:
                    new &= dofs[e.local_source] | est[e.local_source] if dofs[e.local_source] else set()
                if new != est[n]:
                    est[n], changed = new, True
        return est

    def check_particles(self, at: tuple, st, space, carried: set[str] = frozenset()) -> None:
        """Warn when the particles are too few for the space's complexity (Eq. 1): below one per
        twenty grid cells the filter collapses onto a few particles and the stop rule is met
        by a belief narrower than the evidence. The cells are counted over the DOFs the belief
        draws over their whole range: not those a `carry` arc always brings an estimate of."""
        ranges = {d: r for d, r in space.ranges().items() if d not in carried}
        if not ranges or any(hi <= lo for lo, hi in ranges.values()):
            return
        cells = complexity(
            [hi - lo for lo, hi in ranges.values()], [space.resolution.get(d, DEFAULT_RESOLUTION[d]) for d in ranges]
        ) * self.face_count(space.face)
        if not math.isfinite(cells) or cells > 1e18:  # ranges far beyond any workspace (warned there)
            self.add(
                (*at, "particles"),
                f"space {st.space} has a complexity (Eq. 1) beyond 10^18 cells: no particle "
                "count can cover it; narrow its ranges",
                "warning",
                which="value",
            )
            return
        if st.particles < 0.05 * cells:
            self.add(
                (*at, "particles"),
                f"{st.particles} particles for space {st.space}, whose complexity (Eq. 1) is "
                f"{cells:,.0f} cells: fewer than one particle per 20 cells makes the belief overconfident; "
                f"use at least {math.ceil(0.05 * cells):,}",
                "warning",
                which="value",
            )

    def check_choices(
        self, at: tuple, level: Level, qname: str, st: SubtaskSpec, space, carried: frozenset = frozenset()
    ) -> None:
        """Run the check hook of every choice the subtask names."""
        ctx = CheckContext(
            self.spec,
            qname,
            st,
            space,
            spaces=level.spaces,
            terminals=tuple(self.graph.terminals),
            file=self.graph.file,
            facts=self.facts,
            carried=carried,
        )
        for key, registry in (
            ("model", MODELS),
            ("actions", ACTION_SPACES),
            ("inference", INFERENCE),
            ("selection", SELECTORS),
        ):
            chosen = getattr(st, key)
            self.run_hook(registry.entry(chosen.kind), chosen, (*at, key), ctx)

    def run_hook(self, entry: Entry, chosen: Choice, at: tuple, ctx: CheckContext) -> None:
        """Place each Problem of ``entry.check`` at its line (``at``: the YAML path of the key
        holding the choice); a message that does not start with the choice's name gets it as a
        prefix, so every problem says which choice it is about."""
        if entry.check is None:
            return
        try:
            problems = list(entry.check(chosen.body, ctx) or ())
        except (ValueError, TypeError) as exc:
            problems = [Problem(str(exc))]
        except Exception as exc:  # the plugin's bug, reported as the plugin's
            problems = [Problem(f"the check of {chosen.kind} ({entry.origin}) failed: {type(exc).__name__}: {exc}")]
        for p in problems:
            p = Problem(p) if isinstance(p, str) else p
            message = p.message if p.message.startswith(chosen.kind) else f"{chosen.kind}: {p.message}"
            if p.key:
                self.add(at, message, p.severity, which="key")
            elif p.field is None:
                self.add(at, message, p.severity, which="value")
            else:
                path = (*at, chosen.kind, *(p.field.split(".") if p.field else ()))
                self.add(path, message, p.severity, which="value")

    # ------------------------------------------------------------------ arcs and paths

    def check_arcs(self, level: Level) -> None:
        """Event checks of each written arc (all its sources at once)."""
        if level.arcs is None and self.spec.object.target is None:
            self.add(
                ("object",),
                "no arcs: the default stop rule (mass within the tolerance) needs object.target",
                which="key",
            )
        groups: dict[int, list[Edge]] = {}
        for e in self.graph.edges:
            if e.scope == level.prefix and not e.default:
                groups.setdefault(e.index, []).append(e)
        for i, edges in sorted(groups.items()):
            self.check_event(
                (*level.at, "arcs", i), level.arcs[i], [level.subtasks[e.local_source] for e in edges], level
            )

    def check_paths(self, level: Level) -> None:
        """Every subtask reachable from the start, a terminal reachable, a way out of each subtask."""
        at = level.at
        edges = self.graph.out_of(level)
        first = level.first
        if first is not None:
            seen, todo = {first}, deque([first])
            while todo:
                for nxt in edges.get(todo.popleft(), ()):
                    if nxt not in seen:
                        seen.add(nxt)
                        todo.append(nxt)
            for n in level.subtasks:
                if n not in seen:
                    self.add(
                        (*at, "subtasks", n), f"subtask {n} is unreachable from the start {first}", "warning", "key"
                    )
            if not (seen & self.terminals) and not level.exits:
                self.add(
                    (*at, "start") if level.start else (*at, "subtasks"),
                    f"no path from the start {first} to a terminal state ({', '.join(sorted(self.terminals))})",
                    which="key",
                )
        for n in level.subtasks:
            if not edges[n] and not level.exits:
                self.add((*at, "subtasks", n), f"subtask {n} has no way out: no arc leaves it", which="key")

    def check_event(self, at: tuple, arc, sources: list, level: Level) -> None:
        """The event's own check hook (it sees the arc's sources), and the arc's transfer."""
        ctx = CheckContext(
            self.spec,
            level.q(arc.from_),
            sources=tuple(sources),
            spaces=level.spaces,
            terminals=tuple(self.graph.terminals),
            file=self.graph.file,
            facts=self.facts,
        )
        self.run_hook(EVENT_REGISTRY.entry(arc.when.kind), arc.when, (*at, "when"), ctx)
        if arc.transfer in ("lift", "project", "carry") and arc.to in level.subtasks:
            self.check_transfer(at, arc, sources, level)

    def check_transfer(self, at: tuple, arc, sources: list, level: Level) -> None:
        dest = level.subtasks[arc.to]
        if isinstance(dest, NestedSubtaskSpec) or dest.space not in level.spaces:
            return
        b = set(level.spaces[dest.space].ranges())
        for s in sources:
            if isinstance(s, NestedSubtaskSpec) or s.space not in level.spaces:
                continue
            a = set(level.spaces[s.space].ranges())
            if arc.transfer == "carry":
                face = next((n for n in (s.space, dest.space) if level.spaces[n].face is not None), None)
                if face is not None:
                    self.add(
                        (*at, "transfer"),
                        f"carry cannot move a face DOF (space {face} has one: its face sets z, roll and pitch); "
                        "use auto",
                        which="value",
                    )
                    return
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
