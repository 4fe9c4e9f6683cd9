"""Built-in action spaces (``subtasks.NAME.actions``): face touches and zig-zag sweeps."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from actsense.engine.build.entry import BuildContext, CheckContext, Entry, Problem
from actsense.engine.spec.models import NonNegative, Positive, Spec

BASE = "actsense.primitives.actions:ActionSpace"


class FaceTouchesSpec(Spec):
    faces: Annotated[int, Field(ge=1)] = Field(4, description="Aim at this many of the largest planar faces")
    standoff: Positive = Field(0.03, description="Start this far off the face along its normal (m)")
    overshoot: Positive = Field(0.03, description="Move this far past the face before giving up (m)")
    sides_only: bool = Field(True, description="Only faces within 60 degrees of vertical (touched sideways)")
    reachable: bool = Field(
        False,
        description="Only offer touches that reach their face in the best-estimate pose (nothing in the "
        "probe's way down to the standoff point or before the face): drops faces behind another part of "
        "the object, such as a step's face above a lower section",
    )


def build_face_touches(s: FaceTouchesSpec, ctx: BuildContext):
    from actsense.primitives.actions import FaceTouches

    return FaceTouches(
        ctx.probe,
        ctx.workspace,
        ctx.model,
        faces=s.faces,
        standoff=s.standoff,
        overshoot=s.overshoot,
        sides_only=s.sides_only,
        reachable=s.reachable,
        any_face=ctx.space is not None and ctx.space.faces is not None,
    )


class ZigzagSpec(Spec):
    """Section 7.2's S1: parallel sweeps across the table, back and forth (zig-zag)."""

    spacing: Positive | Literal["auto"] = Field(
        "auto",
        description="Distance between sweep lines (m); auto: 0.9 x the narrowest solid width of the part's cross-section at the sweep height, over every yaw, probe diameter included",
    )
    height: Positive | Literal["auto"] = Field(
        "auto",
        description="Probe-centre height above the table (m); auto: from the part's cross-sections, the height whose section is widest at every yaw and fills the footprint best (never through a slot or bore), with a second height for later passes",
    )
    axis: Literal["x", "y"] = Field("x", description="Sweep lines run along this axis")
    margin: NonNegative = Field(0.02, description="Start and end this far beyond where the object can be (m)")
    speed: Positive | None = Field(None, description="Sweep speed (m/s); default the probe's touch speed")


def build_zigzag(s: ZigzagSpec, ctx: BuildContext):
    import numpy as np

    from actsense.engine.build.mesh_facts import stored_sweep_profile
    from actsense.primitives.actions import ZigzagSweeps, sweep_heights

    space, model, probe = ctx.space, ctx.model, ctx.probe
    lo, hi = [], []
    for axis in ("x", "y"):
        if axis in space.dofs:
            i = space.dofs.index(axis)
            lo.append(space.low[i])
            hi.append(space.high[i])
        else:
            lo.append(space.fixed[axis])
            hi.append(space.fixed[axis])
    stored_sweep_profile(ctx.object or model, probe.radius)  # read by sweep_heights
    heights, width = sweep_heights(ctx.object or model, probe.radius, s.height)
    # lines closer than the part's narrowest solid width at the sweep height (the probe's
    # diameter included) cannot pass it by, at any yaw
    spacing = 0.9 * width if s.spacing == "auto" else s.spacing
    return ZigzagSweeps(
        probe,
        ctx.workspace,
        np.array([lo, hi]),
        model.radius_xy,
        spacing,
        heights,
        model.height,
        axis=s.axis,
        margin=s.margin,
        speed=s.speed,
    )


def check_zigzag(s: ZigzagSpec, ctx: CheckContext) -> list[Problem]:
    """Sweeps cut by the workspace, a sweep height above it, and a height or spacing that lets
    the lines pass the part by (engine/build/sweep_check.py)."""
    from actsense.engine.build.sweep_check import check_sweep_height

    r = None if ctx.space is None else getattr(ctx.space, s.axis)
    if ctx.facts is None or r is None:
        return []
    task = ctx.task
    ws = task.scene.workspace
    out = []
    reach = ctx.facts.radius_xy + task.probe.radius + s.margin
    lo, hi = r[0] - reach, r[1] + reach
    wlo, whi = getattr(ws, s.axis)
    if lo < wlo or hi > whi:
        out.append(
            Problem(
                f"zig-zag sweeps along {s.axis} span [{lo:.3f}, {hi:.3f}] m but the workspace "
                f"is [{wlo}, {whi}]: they are cut at the workspace's edge",
                severity="warning",
                key=True,
            )
        )
    height = s.height if s.height != "auto" else max(ctx.facts.height / 2, task.probe.radius + 0.002)
    if task.scene.table_height + height > ws.z[1]:
        out.append(Problem("the sweep height lies above the workspace", key=True))

    def add(path: tuple, message: str, severity: str = "error", which: str = "auto") -> None:
        # paths below ("actions", "zigzag") are settings; ("actions",) is the key holding the choice
        out.append(Problem(message, ".".join(path[2:]) or None, severity, key=len(path) == 1))

    check_sweep_height(add, (), s, task, ctx.file)
    return out


ENTRIES = {
    "face_touches": Entry(build_face_touches, FaceTouchesSpec, BASE),
    "zigzag": Entry(build_zigzag, ZigzagSpec, BASE, check_zigzag),
}
