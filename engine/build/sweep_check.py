"""validate: a zig-zag sweep height that crosses the part where it is hollow or narrower than
the bounding model (the part's horizontal cross-sections, ``ObjectModel.sweep_profile``).

A sweep line at a height where the section splits (a slot, a bore, a groove along the line)
can pass between the part's walls; where the section is narrower than the footprint, lines
spaced for the footprint can pass it by. Either way S1 sees misses where its bounding model
says contact, and rules the true pose out.

The profile is kept on disk beside the mesh facts (engine/build/mesh_facts.py), per (mesh content and
placement, probe radius, height asked): a second validate of the task loads no mesh.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Callable

from actsense.engine.build.mesh_facts import _cache_dir, _key, _store, load_object, rest_index

#: a section narrower than this share of the footprint is "narrower than the model"
NARROW = 0.95
PROFILE_VERSION = 1


def sweep_facts(spec, task_file: Path, height) -> dict:
    """{best, heights, width, gap, footprint, top}: the zig-zag's heights (best first) for the
    height setting ``height`` ("auto" or m), the guaranteed width and widest gap (m) of the
    section at the first one, the footprint's width (m) and the best auto height, from the
    disk cache when this mesh, probe and setting were seen before."""
    o = spec.object
    path = task_file.parent / o.mesh
    rest = rest_index(spec)
    _, key = _key(path, o.units, o.up, rest)
    r = float(spec.probe.radius)
    name = hashlib.sha256(f"{key}|{r!r}|{height!r}|{PROFILE_VERSION}".encode()).hexdigest()
    stored = _cache_dir().parent / "sweep-profiles" / f"{name}.json"
    try:
        return json.loads(stored.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        pass
    from actsense.primitives.actions import sweep_heights

    model = load_object(path, o.units, o.up, rest)
    profile = model.sweep_profile(r)
    heights, width = sweep_heights(model, r, height)
    w, gap, _ = profile.width_at(heights[0])
    best = profile.best()
    facts = {
        "best": best,
        "best_width": profile.width_at(best)[0],
        "heights": heights,
        "width": w,
        "gap": gap,
        "spacing_width": width,
        "footprint": profile.footprint,
        "top": model.height,
    }
    _store(stored, facts)
    return facts


def check_sweep_height(add: Callable, at: tuple, zigzag, spec, task_file: Path) -> None:
    """Warn through ``add(path, message, severity, which=)`` about the zig-zag settings
    ``zigzag`` of the subtask at ``at`` on the task's part."""
    f = sweep_facts(spec, Path(task_file), zigzag.height)
    explicit = zigzag.height != "auto"
    where = (*at, "actions", "zigzag", "height") if explicit else (*at, "actions")
    which = "value" if explicit else "key"
    h, w, gap, fp, best = f["heights"][0], f["width"], f["gap"], f["footprint"], f["best"]
    mm = lambda v: f"{v * 1000:.1f} mm"  # noqa: E731
    if w <= 0.0:
        add(
            where,
            f"the sweep height {h:.4f} m does not cross the part (its top is {f['top']:.4f} m): "
            f"no sweep can touch it; use height: auto ({best:.4f} m)",
            "warning",
            which=which,
        )
        return
    problems = []
    if gap > 0.0:
        problems.append(f"hollow (a line can pass between its walls, through a gap of up to {mm(gap)})")
    if w < NARROW * fp:
        problems.append(
            f"narrower than the bounding model (its narrowest solid width is {mm(w)} "
            f"against the footprint's {mm(fp)}, probe included)"
        )
    if problems:
        hint = (
            f"; height {best:.4f} m gives {mm(f['best_width'])}"
            if explicit and abs(best - h) > 1e-6
            else "; no height of this part is better: lines are spaced for the narrower width"
        )
        add(
            where,
            f"the sweep height {h:.4f} m crosses the part where it is " + " and ".join(problems) + hint,
            "warning",
            which=which,
        )
    if zigzag.spacing != "auto" and zigzag.spacing > w:
        add(
            (*at, "actions", "zigzag", "spacing"),
            f"sweep lines {mm(zigzag.spacing)} apart can pass the part by: "
            f"its narrowest solid width at the sweep height {h:.4f} m is {mm(w)} (use spacing: auto, "
            f"{mm(0.9 * f['spacing_width'])})",
            "warning",
            which="value",
        )
