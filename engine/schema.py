"""The JSON Schema of task files, generated from the spec models."""

from __future__ import annotations

import json

from .spec import spec_model

SCHEMA_ID = "https://actsense.dev/schemas/taskgraph.schema.json"


def taskgraph_schema(with_plugins: bool = False) -> dict:
    """The schema of task files: the built-in choices only (the committed schema, the same on
    every machine), or with the installed plugins' choices too (``with_plugins``)."""
    schema = spec_model(with_plugins).model_json_schema(by_alias=True)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = SCHEMA_ID
    defs = schema.get("$defs", {})
    # Choice models accept their bare name (e.g. `selection: random`)
    for name, d in defs.items():
        props = d.get("properties", {})
        if d.get("type") == "object" and len(props) == 1 and not d.get("required"):
            (field,) = props
            defs[name] = {"anyOf": [{"const": field}, d]}
    return schema


def schema_text(with_plugins: bool = False) -> str:
    return json.dumps(taskgraph_schema(with_plugins), indent=2, sort_keys=True) + "\n"
