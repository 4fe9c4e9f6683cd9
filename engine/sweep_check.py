"""validate: a zig-zag sweep height that crosses the part where it is hollow or narrower than
the bounding model (the part's horizontal cross-sections, ``ObjectModel.sweep_profile``).

A sweep line at a height where the section splits (a slot, a bore, a groove along the line)
can pass between the part's walls; where the section is narrower than the footprint, lines
spaced for the footprint can pass it by. Either way S1 sees misses where its bounding model
says contact, and rules the true pose out.
"""
from __future__ import annotations

from typing import Callable

from actsense.primitives.actions import sweep_heights
from actsense.primitives.object_model import ObjectModel

#: a section narrower than this share of the footprint is "narrower than the model"
NARROW = 0.95


def check_sweep_height(add: Callable, at: tuple, zigzag, model: ObjectModel, probe_radius: float) -> None:
    """Warn through ``add(path, message, severity, which=)`` about the zig-zag settings of the
    subtask at ``at`` (its ``actions.zigzag`` spec ``zigzag``) on the part ``model``."""
    profile = model.sweep_profile(probe_radius)
    best = profile.best()
    heights, width = sweep_heights(model, probe_radius, zigzag.height)
    explicit = zigzag.height != "auto"
    where = (*at, "actions", "zigzag", "height") if explicit else (*at, "actions")
    h = heights[0]
    w, gap, _ = profile.width_at(h)
    fp = profile.footprint
    mm = lambda v: f"{v * 1000:.1f} mm"  # noqa: E731
    if w <= 0.0:
        add(where, f"the sweep height {h:.4f} m does not cross the part (its top is {model.height:.4f} m): "
            f"no sweep can touch it; use height: auto ({best:.4f} m)", "warning", which="value" if explicit else "key")
        return
    problems = []
    if gap > 0.0:
        problems.append(f"is hollow (a line can pass between its walls, through a gap of up to {mm(gap)})")
    if w < NARROW * fp:
        problems.append(f"is narrower than the bounding model (its narrowest solid width is {mm(w)} "
                        f"against the footprint's {mm(fp)}, probe included)")
    if problems:
        hint = (f"; height {best:.4f} m gives {mm(profile.width_at(best)[0])}" if explicit and abs(best - h) > 1e-6
                else "; no height of this part is better: lines are spaced for the narrower width")
        add(where, f"the sweep height {h:.4f} m crosses the part where it " + " and ".join(problems).replace(") and is ", ") and ") + hint,
            "warning", which="value" if explicit else "key")
    if zigzag.spacing != "auto" and zigzag.spacing > w:
        add((*at, "actions", "zigzag", "spacing"), f"sweep lines {mm(zigzag.spacing)} apart can pass the part by: "
            f"its narrowest solid width at the sweep height {h:.4f} m is {mm(w)} (use spacing: auto, "
            f"{mm(0.9 * width)})", "warning", which="value")
