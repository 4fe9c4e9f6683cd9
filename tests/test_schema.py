"""The committed JSON Schema and YAML reference are the ones the registries' spec model generates."""

from __future__ import annotations

import json

from actsense.engine.build.registry import REGISTRIES, spec_model
from actsense.engine.spec.schema import taskgraph_schema
from conftest import ROOT


def test_committed_schema_is_fresh():
    committed = json.loads((ROOT / "schemas" / "taskgraph.schema.json").read_text())
    assert committed == taskgraph_schema(spec_model(False)), (
        "run `actsense schema` and commit schemas/taskgraph.schema.json"
    )


def test_committed_reference_is_fresh():
    from actsense.engine.build.reference import reference_markdown

    committed = (ROOT / "docs" / "reference.md").read_text()
    assert committed == reference_markdown(), "run `actsense schema` and commit docs/reference.md"


def test_every_built_in_is_in_the_committed_schema_and_reference():
    """Declaring a built-in's entry is all it takes to be in the schema and the reference."""
    schema = (ROOT / "schemas" / "taskgraph.schema.json").read_text()
    reference = (ROOT / "docs" / "reference.md").read_text()
    for registry in REGISTRIES.values():
        for name in registry.ordered(with_plugins=False):
            assert f'"{name}"' in schema, name
            assert f"### `{name}`" in reference, name
