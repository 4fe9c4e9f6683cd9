"""The committed JSON Schema is the one the spec models generate."""

from __future__ import annotations

import json

from actsense.engine.spec.schema import taskgraph_schema
from conftest import ROOT


def test_committed_schema_is_fresh():
    committed = json.loads((ROOT / "schemas" / "taskgraph.schema.json").read_text())
    assert committed == taskgraph_schema(), "run `actsense schema` and commit schemas/taskgraph.schema.json"


def test_committed_reference_is_fresh():
    from actsense.engine.spec.reference import reference_markdown

    committed = (ROOT / "docs" / "reference.md").read_text()
    assert committed == reference_markdown(), "run `actsense schema` and commit docs/reference.md"
