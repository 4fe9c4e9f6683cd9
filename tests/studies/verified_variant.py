"""A task's verified variant, built from its own YAML: every arc into ``localized`` goes into a
verification subtask instead (``selection: confirm``), which goes on to ``localized`` when the
estimate is confirmed and back to the subtask it came from when refuted; the settings are those
of tasks/fig8/v_block_verified.yaml (docs/task-graphs.md#verified-localization).

    python tests/studies/verified_variant.py TASK.yaml OUT_DIR    writes OUT_DIR/<stem>_verified.yaml

The verification subtask copies the space, particle count, model, actions and inference of the
subtask it verifies: the belief passes into it unchanged, and its touches go through the same
filter. A graph without ``arcs`` gets its default arc (``{from: "*", to: localized, when:
mass_within}``) spelled out first, as the loader would read it.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import yaml

# selection of V in tasks/fig8/v_block_verified.yaml
CONFIRM = {"confirm": {"candidates": 30, "k": 2, "touches": 3}}
COPIED = ("space", "particles", "model", "actions", "inference")
DEFAULT_ARC = {"from": "*", "to": "localized", "when": "mass_within"}


class VariantError(ValueError):
    """A task file the variant cannot be built from; the message names the file and the field."""


def verified_spec(data: dict, file: str = "<task>") -> dict:
    """The verified variant of a task's YAML data (a dict as read from the file; not modified).

    Each subtask X with an arc into ``localized`` gets a verification subtask (``V``, or ``V_X``
    when more than one subtask reaches ``localized``); a ``"*"`` arc into ``localized`` is first
    expanded into one arc per subtask, at its place in the list.
    """
    out = copy.deepcopy(data)
    subtasks = out.get("subtasks")
    if not isinstance(subtasks, dict) or not subtasks:
        raise VariantError(f"{file}: field 'subtasks': a task needs at least one subtask")
    for name, sub in subtasks.items():
        if not isinstance(sub, dict) or "graph" in sub:
            raise VariantError(f"{file}: field 'subtasks.{name}': a nested graph cannot be given a verified variant")
    arcs = out.get("arcs", [DEFAULT_ARC])
    expanded = []
    for arc in arcs:
        if arc.get("to") == "localized" and arc.get("from") == "*":
            expanded += [dict(arc, **{"from": name}) for name in subtasks]
        else:
            expanded.append(arc)
    sources = list(dict.fromkeys(a["from"] for a in expanded if a.get("to") == "localized"))
    if not sources:
        raise VariantError(f"{file}: field 'arcs': no arc goes to 'localized', so there is nothing to verify")
    names = {x: "V" if len(sources) == 1 else f"V_{x}" for x in sources}
    for x, v in names.items():
        if v in subtasks:
            raise VariantError(f"{file}: field 'subtasks.{v}': the name of the verification subtask is taken")
        subtasks[v] = {k: copy.deepcopy(subtasks[x][k]) for k in COPIED if k in subtasks[x]}
        subtasks[v]["selection"] = copy.deepcopy(CONFIRM)
    new_arcs = []
    for arc in expanded:
        if arc.get("to") != "localized":
            new_arcs.append(arc)
            continue
        x, v = arc["from"], names[arc["from"]]
        new_arcs.append(dict(arc, to=v))
        if not any(a.get("from") == v for a in new_arcs):
            new_arcs += [{"from": v, "to": "localized", "when": "confirmed"}, {"from": v, "to": x, "when": "refuted"}]
    out["arcs"] = new_arcs
    out.setdefault("start", next(iter(data["subtasks"])))
    out["name"] = f"{data.get('name', 'task')}_verified"
    return out


def write_verified(path: str | Path, out_dir: str | Path) -> Path:
    """Write the verified variant of the task file ``path`` as OUT_DIR/<stem>_verified.yaml, its
    mesh path made absolute (the variant lives elsewhere) -> the written file."""
    path = Path(path).resolve()
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise VariantError(f"{path}: cannot read the task: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("object"), dict) or "mesh" not in data["object"]:
        raise VariantError(f"{path}: field 'object.mesh': a task needs an object with a mesh")
    spec = verified_spec(data, str(path))
    spec["object"]["mesh"] = str((path.parent / spec["object"]["mesh"]).resolve())
    out = Path(out_dir) / f"{path.stem}_verified.yaml"
    out.parent.mkdir(parents=True, exist_ok=True)
    head = f"# The verified variant of {path.name}, written by tests/studies/verified_variant.py\n"
    out.write_text(head + yaml.safe_dump(spec, sort_keys=False, default_flow_style=None))
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: verified_variant.py TASK.yaml OUT_DIR", file=sys.stderr)
        return 2
    try:
        print(write_verified(argv[0], argv[1]))
    except VariantError as exc:
        print(exc, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
