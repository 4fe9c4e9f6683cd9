"""The dependency rule: primitives/ never imports engine/ (STYLE 2)."""

from __future__ import annotations

import ast

from conftest import ROOT


def test_primitives_never_import_engine():
    offenders = []
    for path in (ROOT / "primitives").rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
                if node.level >= 2:  # from ..engine import x
                    names = [f"..{node.module}"]
            for n in names:
                if n.startswith("actsense.engine") or n.startswith("engine") or n.startswith("..engine"):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}: {n}")
    assert not offenders, offenders
