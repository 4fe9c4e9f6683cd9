"""`actsense graph`: the task graph as Mermaid or Graphviz text (pure functions over the resolved graph).

With a run log, the states the run visited and the arcs it took are marked.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from actsense.engine.errors import ActsenseError
from actsense.engine.build.graph import SEP, Edge, ResolvedGraph
from actsense.engine.spec.models import NestedSubtaskSpec


@dataclass
class Drawing:
    """Nodes, clusters and edges of a graph, with qualified names."""

    nodes: dict[str, str] = field(default_factory=dict)  # name -> label
    terminals: set[str] = field(default_factory=set)
    clusters: dict[str, list[str]] = field(default_factory=dict)  # nested graph -> its node names
    edges: list[tuple[str, str, str]] = field(default_factory=list)  # (src, dst, label)
    start: str = ""


def _describe(st) -> str:
    return f"{st.space} | {st.model.kind} | {st.actions.kind} | {st.selection.kind}"


def _label(e: Edge, tolerance) -> str:
    """An arc's event and its settings as the run uses them: a `mass_within` setting left out is
    the task's `tolerance` (as engine/build/task.py builds it)."""
    if e.default:
        return f"mass_within (tolerance): radius={tolerance.radius}, at_least={tolerance.at_least}"
    body = e.when.body
    if e.when.kind == "mass_within":
        body = body.model_copy(
            update={"radius": body.radius or tolerance.radius, "at_least": body.at_least or tolerance.at_least}
        )
    label = e.when.kind if type(body).__name__ == "Empty" else f"{e.when.kind}: {_short(body)}"
    return label if e.transfer == "auto" else f"{label} [{e.transfer}]"


def collect(graph: ResolvedGraph) -> Drawing:
    """The resolved graph (engine/build/graph.py) as nodes, clusters and labelled edges."""
    d = Drawing(start=graph.start)
    for level in graph.levels.values():
        members = []
        for name, st in level.subtasks.items():
            q = level.q(name)
            if isinstance(st, NestedSubtaskSpec):
                d.nodes[q] = name
                if q in graph.graphs:
                    d.edges.append((q, graph.graphs[q], "enter"))
            else:
                d.nodes[q] = f"{name}\\n{_describe(st)}"
            members.append(q)
        if level.prefix:
            for t in graph.terminals:
                d.nodes[level.q(t)] = t
                d.terminals.add(level.q(t))
                members.append(level.q(t))
            d.clusters[level.prefix] = members
    d.edges += [(e.source, e.dest, _label(e, graph.spec.tolerance)) for e in graph.edges]
    for t in graph.terminals:
        d.nodes[t] = t
        d.terminals.add(t)
    return d


def _short(body) -> str:
    if hasattr(body, "model_dump"):
        return ", ".join(f"{k}={v}" for k, v in body.model_dump().items())
    return str(body)


def visited_from_log(path: str | Path) -> tuple[set[str], set[tuple[str, str]]]:
    """States and (from, to) arcs of a run log."""
    from actsense.engine.runlog.jsonl import read_records
    from actsense.engine.runlog.records import ActionRecord, ArcRecord, StartRecord

    states, arcs = set(), set()
    for r in read_records(path):
        if isinstance(r, StartRecord):
            states.add(r.start)
        elif isinstance(r, ArcRecord):
            states.update([r.from_, r.to])
            arcs.add((r.from_, r.to))
        elif isinstance(r, ActionRecord):
            states.add(r.subtask)
    return states, arcs


def _id(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", name)


def _on_path(src: str, dst: str, arcs: set[tuple[str, str]]) -> bool:
    return any((a == src or a.startswith(src + SEP)) and (b == dst or b.startswith(dst + SEP)) for a, b in arcs)


def to_mermaid(d: Drawing, log: tuple[set, set] | None = None) -> str:
    lines = ["stateDiagram-v2"]
    visited, taken = log or (set(), set())
    for name, label in d.nodes.items():
        if name in d.clusters:
            continue
        lines.append(f'    state "{label.replace(chr(92) + "n", ": ")}" as {_id(name)}')
    for cl, members in d.clusters.items():
        lines.append(f"    state {_id(cl)} {{")
        for m in members:
            lines.append(f"        {_id(m)}")
        lines.append("    }")
    lines.append(f"    [*] --> {_id(d.start)}")
    for s, t, label in d.edges:
        lines.append(f"    {_id(s)} --> {_id(t)} : {label}")
    for t in d.terminals:
        if SEP not in t:
            lines.append(f"    {_id(t)} --> [*]")
    if visited:
        lines.append("    classDef visited fill:#ffd27f,stroke:#c07000,stroke-width:2px")
        for name in sorted(visited):
            if name in d.nodes:
                lines.append(f"    class {_id(name)} visited")
    return "\n".join(lines) + "\n"


def to_dot(d: Drawing, log: tuple[set, set] | None = None) -> str:
    visited, taken = log or (set(), set())
    out = [
        "digraph taskgraph {",
        "  rankdir=LR;",
        '  node [shape=box, style="rounded", fontname="Helvetica"];',
        '  edge [fontname="Helvetica", fontsize=10];',
        "  __start [shape=point];",
    ]
    in_cluster = {m for ms in d.clusters.values() for m in ms}

    def node(name: str, indent: str = "  ") -> str:
        shape = "doublecircle" if name in d.terminals else "box"
        fill = ', style="rounded,filled", fillcolor="#ffd27f"' if name in visited else ""
        return f'{indent}{_id(name)} [label="{d.nodes[name]}", shape={shape}{fill}];'

    for name in d.nodes:
        if name not in in_cluster and name not in d.clusters:
            out.append(node(name))
    for cl, members in d.clusters.items():
        out.append(f"  subgraph cluster_{_id(cl)} {{")
        out.append(f'    label="{cl}"; style="rounded";')
        out.append(f'    {_id(cl)} [label="{cl}", shape=point];')
        for m in members:
            out.append(node(m, "    "))
        out.append("  }")
    out.append(f"  __start -> {_id(d.start)};")
    for s, t, label in d.edges:
        style = ', color="#c07000", penwidth=2.5' if _on_path(s, t, taken) else ""
        out.append(f'  {_id(s)} -> {_id(t)} [label="{label}"{style}];')
    out.append("}")
    return "\n".join(out) + "\n"


def to_png(dot_text: str, output: Path) -> None:
    exe = shutil.which("dot")
    if exe is None:
        raise ActsenseError(
            "--format png needs Graphviz's `dot` program (Debian: apt-get install graphviz); "
            "--format dot writes the same graph as text"
        )
    proc = subprocess.run([exe, "-Tpng", "-o", str(output)], input=dot_text, text=True, capture_output=True)
    if proc.returncode != 0:
        raise ActsenseError(f"Graphviz failed: {proc.stderr.strip()}")
