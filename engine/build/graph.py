"""The one walk over a task graph: default arcs, `*` expansion, nested graphs (inline or in
other files), qualified names and terminal states, resolved once.

The checker (engine/build/checks.py), the builder (engine/build/task.py) and the drawing
(engine/tools/drawing.py) all read the same :class:`ResolvedGraph`; none of them walks the spec
itself. Nested graph files are loaded once, through the ``load`` function the caller gives
(the loader passes one that checks the file and reports its problems against its own lines).

Names: a subtask ``B`` of the graph nested in subtask ``A`` is ``A.B``; a terminal state inside
it is ``A.localized``. A problem the walk finds (an unknown name, a file that includes itself) is
an :class:`Issue` at a YAML path of the file being resolved; nested files report their own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from actsense.engine.spec.diagnostics import did_you_mean
from actsense.engine.spec.models import TERMINALS, ArcSpec, NestedSubtaskSpec, SpaceSpec, SubtaskSpec, TaskGraphSpec

SEP = "."

#: load(path, name as written) -> (the file's spec or None when it has errors or may not be
#: loaded, a one-line reason or ""); called for every use of a file (the loader may count uses)
NestedLoader = Callable[[Path, str], "tuple[TaskGraphSpec | None, str]"]


@dataclass(frozen=True)
class Issue:
    """A problem found by the walk: ``at`` is a YAML path in the resolved (outer) file."""

    at: tuple
    message: str
    severity: str = "error"
    which: str = "value"


@dataclass
class Level:
    """One graph of the tree: the top level, or the graph nested in a subtask.

    at : YAML path (in the outer file) of the mapping that holds this graph's ``subtasks``;
         None when the graph comes from another file (checked as that file)
    spaces : every space visible here (the outer graphs' and its own); own_spaces : its own
    """

    prefix: str
    at: tuple | None
    folder: Path
    spaces: dict[str, SpaceSpec]
    own_spaces: dict[str, SpaceSpec]
    subtasks: dict[str, Any]
    arcs: list[ArcSpec] | None
    start: str | None
    parent: str | None = None  # prefix of the graph holding this one (None at the top)
    exits: bool = False  # the parent graph has arcs out of the subtask holding this graph

    def q(self, name: str) -> str:
        return f"{self.prefix}{SEP}{name}" if self.prefix else name

    @property
    def first(self) -> str | None:
        """The start subtask (local name): `start`, else the only one; None when unknown."""
        if self.start is not None:
            return self.start if self.start in self.subtasks else None
        return next(iter(self.subtasks)) if len(self.subtasks) == 1 else None


@dataclass(frozen=True)
class Edge:
    """One arc from one source, after `*` expansion (qualified names) and defaults.

    at : YAML path of the arc in the outer file (None: a default arc, or from another file)
    """

    scope: str
    index: int
    source: str
    dest: str
    when: Any
    transfer: str
    local_source: str
    local_dest: str
    star: bool = False
    default: bool = False
    at: tuple | None = None


@dataclass
class ResolvedGraph:
    """The task graph with every name resolved (qualified), arcs expanded, nested files loaded."""

    spec: TaskGraphSpec
    file: Path
    terminals: list[str]
    levels: dict[str, Level] = field(default_factory=dict)  # prefix -> graph, parents first
    leaves: dict[str, tuple[Level, SubtaskSpec]] = field(default_factory=dict)  # qualified -> (graph, spec)
    graphs: dict[str, str] = field(default_factory=dict)  # qualified nested graph -> qualified start
    edges: list[Edge] = field(default_factory=list)
    issues: list[Issue] = field(default_factory=list)
    nested_files: dict[Path, TaskGraphSpec] = field(default_factory=dict)
    marks: Any = None  # the file's yamlio.Marks, to place a problem found later (a builder's refusal)

    @property
    def start(self) -> str:
        top = self.levels[""]
        return top.q(top.first or next(iter(top.subtasks)))

    def out_of(self, level: Level) -> dict[str, set[str]]:
        """Local source -> local destinations of one graph's arcs."""
        out: dict[str, set[str]] = {n: set() for n in level.subtasks}
        for e in self.edges:
            if e.scope == level.prefix:
                out[e.local_source].add(e.local_dest)
        return out

    def children(self, level: Level) -> list[Level]:
        return [lv for lv in self.levels.values() if lv.parent == level.prefix and lv is not level]


def _default_arcs(spec: TaskGraphSpec) -> list[ArcSpec]:
    """localized on the tolerance: the arc of a graph that writes none (its spec's own arc model)."""
    return [type(spec).parts.arc.model_validate({"from": "*", "to": "localized", "when": "mass_within"})]


class _Walk:
    def __init__(self, spec: TaskGraphSpec, file: Path, load: NestedLoader | None, stack: tuple[Path, ...]) -> None:
        self.g = ResolvedGraph(spec, file, list(TERMINALS) + [t for t in spec.terminals if t not in TERMINALS])
        self.load = load
        self.stack = stack
        self.mesh = (file.parent / spec.object.mesh).resolve()

    def issue(self, at: tuple | None, message: str, severity: str = "error", which: str = "value") -> None:
        if at is not None:
            self.g.issues.append(Issue(at, message, severity, which))

    def unknown(self, at: tuple | None, what: str, name: str, choices) -> None:
        hint = did_you_mean(name, choices)
        tail = f" (did you mean '{hint}'?)" if hint else f"; known: {', '.join(sorted(choices)) or 'none'}"
        self.issue(at, f"unknown {what} '{name}'{tail}")

    def level(
        self,
        prefix: str,
        at: tuple | None,
        folder: Path,
        outer: dict,
        own: dict,
        subtasks: dict,
        arcs,
        start,
        parent: str | None,
    ) -> Level:
        level = Level(prefix, at, folder, {**outer, **own}, dict(own), dict(subtasks), arcs, start, parent)
        self.g.levels[prefix] = level
        for name, st in subtasks.items():
            if isinstance(st, SubtaskSpec):
                self.g.leaves[level.q(name)] = (level, st)
        for name, st in subtasks.items():
            if isinstance(st, NestedSubtaskSpec):
                self.nested(level, name, st)
        self.arcs(level)  # after the nested graphs': the builder keeps the innermost arcs first
        return level

    def arcs(self, level: Level) -> None:
        states = set(level.subtasks) | set(self.g.terminals)
        default = level.arcs is None
        for i, arc in enumerate(_default_arcs(self.g.spec) if default else level.arcs):
            here = None if (default or level.at is None) else (*level.at, "arcs", i)
            if arc.from_ != "*" and arc.from_ not in level.subtasks:
                self.unknown(here and (*here, "from"), "subtask", arc.from_, level.subtasks)
                continue
            if arc.to not in states:
                self.unknown(here and (*here, "to"), "state", arc.to, states)
                continue
            sources = list(level.subtasks) if arc.from_ == "*" else [arc.from_]
            for src in sources:
                self.g.edges.append(
                    Edge(
                        level.prefix,
                        i,
                        level.q(src),
                        level.q(arc.to),
                        arc.when,
                        arc.transfer,
                        src,
                        arc.to,
                        arc.from_ == "*",
                        default,
                        here,
                    )
                )

    def nested(self, level: Level, name: str, st: NestedSubtaskSpec) -> None:
        g = st.graph
        at = None if level.at is None else (*level.at, "subtasks", name, "graph")
        if g.file is None:
            inner = self.level(
                level.q(name), at, level.folder, level.spaces, g.spaces, g.subtasks, g.arcs, g.start, level.prefix
            )
        else:
            spec = self.nested_file(level, at, g.file)
            if spec is None:
                return
            path = (level.folder / g.file).resolve()
            inner = self.level(
                level.q(name),
                None,
                path.parent,
                level.spaces,
                spec.spaces,
                spec.subtasks,
                spec.arcs,
                spec.start,
                level.prefix,
            )
        if inner.subtasks:  # an empty nested graph is the checker's error ("no subtasks")
            self.g.graphs[level.q(name)] = inner.q(inner.first or next(iter(inner.subtasks)))

    def nested_file(self, level: Level, at: tuple | None, name: str) -> TaskGraphSpec | None:
        where = at and (*at, "file")
        path = (level.folder / name).resolve()
        if path in self.stack:
            self.issue(where, f"nested graph file {name} includes itself")
            return None
        if self.load is None:
            raise ValueError(f"{name}: nested graph files need a loader")
        spec, reason = self.load(path, name)
        if spec is None:
            self.issue(where, reason or f"nested graph file {name} has errors (listed above)")
            return None
        self.g.nested_files[path] = spec
        if spec.object.mesh and (path.parent / spec.object.mesh).resolve() != self.mesh:
            self.issue(where, f"{name} describes another mesh; the outer task's object is used", "warning")
        return spec


def resolve_graph(
    spec: TaskGraphSpec, file: str | Path, load: NestedLoader | None = None, stack: tuple[Path, ...] = ()
) -> ResolvedGraph:
    """Walk ``spec`` (read from ``file``) once: every graph level, leaf, arc and nested file.

    ``stack`` holds the files being resolved around this one (a file may not include itself).
    """
    file = Path(file)
    w = _Walk(spec, file, load, (*stack, file.resolve()))
    w.level("", (), file.parent, {}, spec.spaces, spec.subtasks, spec.arcs, spec.start, None)
    g = w.g
    for level in g.levels.values():
        if level.parent is not None:
            holder = level.prefix.rsplit(SEP, 1)[-1]
            level.exits = any(e.scope == level.parent and e.local_source == holder for e in g.edges)
    return g
