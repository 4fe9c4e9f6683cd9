"""closest_first: an action selector that takes the quickest of a few candidate moves.

An example of an actsense plugin (docs/primitives.md, "How to write a primitive"). It draws
``candidates`` moves from the subtask's action space and takes the one whose execution time
(``ActionSpace.t_exec(move, ctx.position)``: transit from where the probe waits, the move, the retract, the overhead)
is least, skipping moves longer than ``max_time`` seconds. Cheap, and it keeps the probe near.

In a task file::

    selection: {closest_first: {candidates: 12, max_time: 4.0}}
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from actsense.engine.build.registry import CheckContext, Entry, Problem


class ClosestFirstSettings(BaseModel):
    """Take the quickest of `candidates` sampled moves."""

    model_config = ConfigDict(extra="forbid")

    candidates: int = Field(8, ge=1, le=10_000, description="Moves drawn per decision")
    max_time: float | None = Field(
        None, gt=0, description="Skip moves that take longer than this (s); default: no limit"
    )


def _problems(settings: ClosestFirstSettings, overhead: float) -> list[Problem]:
    """What cannot work; the check hook and the builder say the same thing."""
    if settings.max_time is not None and settings.max_time <= overhead:
        return [
            Problem(
                f"max_time {settings.max_time} s is not more than the probe's overhead of {overhead} s "
                "per action: no move fits",
                field="max_time",
            )
        ]
    return []


def check(settings: ClosestFirstSettings, ctx: CheckContext) -> list[Problem]:
    """Called by `actsense validate`: each problem is reported at its key's line."""
    return _problems(settings, ctx.task.probe.overhead)


def build(settings: ClosestFirstSettings, ctx):
    """Called when a task is loaded to run: ctx is the engine's BuildContext."""
    from actsense.primitives.selection import ActionSelector, Selection

    problems = _problems(settings, ctx.probe.overhead)
    if problems:
        raise ValueError(problems[0].message)

    class ClosestFirst(ActionSelector):
        def select(self, belief, actions, ctx, rng, memory=None):
            moves = actions.candidates(belief, rng, settings.candidates)
            times = [actions.t_exec(m, ctx.position) for m in moves]
            fits = [(t, i) for i, t in enumerate(times) if settings.max_time is None or t <= settings.max_time]
            if not fits:
                return Selection(actions.sample(belief, rng) if moves else None, len(moves), {"fallback": True})
            t, i = min(fits)
            return Selection(moves[i], len(moves), {"t_exec": t})

    return ClosestFirst()


#: what the entry point names: settings model, builder, the base class it implements, check hook
CLOSEST_FIRST = Entry(
    build=build, settings=ClosestFirstSettings, base="actsense.primitives.selection:ActionSelector", check=check
)
