"""Built-in object models (``subtasks.NAME.model``): the task's mesh, or a shape derived from it
(``{bounding_cylinder: object}``)."""

from __future__ import annotations

from typing import Literal

from actsense.engine.build.entry import BuildContext, CheckContext, Entry, Problem

BASE = "actsense.primitives.object_model:ObjectModel"
#: the settings of a derived shape: what it is derived from
DERIVED_FROM = Literal["object"]


def build_object(s, ctx: BuildContext):
    return ctx.object


def _derived(name: str):
    def build(s, ctx: BuildContext):
        from actsense.engine.build.mesh_facts import derived_object

        return derived_object(ctx.object, name)

    return build


def check_yaw_invariant(s, ctx: CheckContext) -> list[Problem]:
    """The bounding cylinder cannot tell yaws apart: a space with yaw is wasted on it."""
    if ctx.space is None or "yaw" not in ctx.space.ranges():
        return []
    return [
        Problem(
            "the bounding cylinder is the same at every yaw: yaw cannot be observed in this "
            f"space ({ctx.subtask.space}); drop yaw or use the mesh",
            severity="warning",
        )
    ]


def _check_yaw_known(kind: str):
    def check(s, ctx: CheckContext) -> list[Problem]:
        """A model that changes with yaw, on a space without yaw, takes the yaw as known: said
        unless the space names its yaw (``fixed: {yaw: ...}``) or a `carry` arc brings it."""
        if ctx.space is None or "yaw" in ctx.space.ranges() or "yaw" in ctx.space.fixed or "yaw" in ctx.carried:
            return []
        return [
            Problem(
                f"the {kind} model is not rotation-invariant but space {ctx.subtask.space} has no yaw: "
                "the object's yaw is taken as known; use bounding_cylinder if it is not",
                severity="warning",
            )
        ]

    return check


ENTRIES = {
    "object": Entry(build_object, None, BASE, _check_yaw_known("object")),
    "bounding_cylinder": Entry(_derived("bounding_cylinder"), DERIVED_FROM, BASE, check_yaw_invariant),
    "convex_hull": Entry(_derived("convex_hull"), DERIVED_FROM, BASE, _check_yaw_known("convex_hull")),
    "bounding_box": Entry(_derived("bounding_box"), DERIVED_FROM, BASE, _check_yaw_known("bounding_box")),
}
