"""The package's shape (docs/architecture.md): primitives/ never imports engine/, engine/'s
layers import only downwards, and no module imports itself back through others."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

from conftest import ROOT

#: engine's layers, lowest first; a module may import its own layer's and lower layers' modules.
#: Packages that share a rank are independent of each other (wire and runlog, for one).
LAYERS = {
    "errors": 0,
    "spec": 1,
    "build": 2,
    "wire": 3,
    "runlog": 3,
    "backends": 4,
    "run": 5,
    "link": 6,
    "experiments": 7,
    "tools": 8,
    "cli": 9,
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return "actsense." + ".".join(parts)


def _modules() -> dict[str, Path]:
    files = [*(ROOT / "engine").rglob("*.py"), *(ROOT / "primitives").rglob("*.py")]
    return {_module_name(p): p for p in files}


def _runtime_nodes(tree: ast.AST):
    """Every node, except what sits under `if TYPE_CHECKING:` (never imported at run time)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            stack.extend(node.orelse)
            continue
        yield node
        stack.extend(ast.iter_child_nodes(node))


def _imports(name: str, path: Path, modules) -> set[str]:
    """The actsense modules ``name`` imports anywhere in its body (functions included)."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    out = set()
    for node in _runtime_nodes(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = (
                ".".join(package[: len(package) - node.level + 1] + [node.module or ""]) if node.level else node.module
            )
            base = base.strip(".")
            for a in node.names:
                out.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base)
    ancestors = {".".join(name.split(".")[:i]) for i in range(1, len(name.split(".")))}
    return {m for m in out if m in modules and m != name and m not in ancestors}


def _graph() -> nx.DiGraph:
    modules = _modules()
    g = nx.DiGraph()
    g.add_nodes_from(modules)
    for name, path in modules.items():
        g.add_edges_from((name, dep) for dep in _imports(name, path, modules))
    return g


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if parts[:2] == ["actsense", "engine"] and len(parts) > 2 else None


def test_no_import_cycle():
    cycles = [sorted(c) for c in nx.strongly_connected_components(_graph()) if len(c) > 1]
    assert not cycles, f"modules that import each other (directly or through others): {cycles}"


def test_primitives_never_import_engine():
    g = _graph()
    offenders = [(a, b) for a, b in g.edges if a.startswith("actsense.primitives") and b.startswith("actsense.engine")]
    assert not offenders, offenders


def test_every_engine_module_sits_in_a_layer():
    unplaced = [m for m in _graph() if _layer(m) is not None and _layer(m) not in LAYERS]
    assert not unplaced, (
        f"modules outside engine's layers (add the folder to LAYERS and docs/architecture.md): {unplaced}"
    )


def test_engine_layers_import_only_downwards():
    wrong = []
    for a, b in _graph().edges:
        la, lb = _layer(a), _layer(b)
        if la is None or lb is None or la == lb:
            continue
        if LAYERS[lb] >= LAYERS[la]:
            wrong.append(f"{a} ({la}) imports {b} ({lb})")
    assert not wrong, "\n".join(sorted(wrong))


def test_the_wire_protocol_imports_nothing_of_the_run():
    deps = {b for a, b in _graph().edges if _layer(a) == "wire"}
    assert all(_layer(b) in ("errors", "wire") or b.startswith("actsense.primitives") for b in deps), deps
