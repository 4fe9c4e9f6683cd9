"""The JSON Schema of task files, generated from the spec models."""

from __future__ import annotations

import json

from pydantic import BaseModel

SCHEMA_ID = "https://actsense.dev/schemas/taskgraph.schema.json"


def taskgraph_schema(model: type[BaseModel]) -> dict:
    """The schema of task files validated by ``model`` (``build.registry.spec_model``): with the
    built-in choices only, the committed schema (the same on every machine), or with the
    installed plugins' too."""
    schema = model.model_json_schema(by_alias=True)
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


def schema_text(model: type[BaseModel]) -> str:
    return json.dumps(taskgraph_schema(model), indent=2, sort_keys=True) + "\n"
