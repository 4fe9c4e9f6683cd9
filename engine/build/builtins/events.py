"""Built-in events (``arcs[].when``): predicates over the run's state after an action
(``RunState``, engine/build/events.py)."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import Field

from actsense.engine.build.entry import CheckContext, Entry, Problem
from actsense.engine.spec.diagnostics import did_you_mean
from actsense.engine.spec.models import NonNegative, NestedSubtaskSpec, Positive, Spec, _choice_tag


def build_contact(_, ctx):
    return lambda s: s.last is not None and s.last.contact


def build_no_contact(_, ctx):
    return lambda s: s.last is not None and not s.last.contact


def build_misses_in_a_row(n: int, ctx):
    return lambda s: s.misses_in_a_row >= n


class MassWithinSpec(Spec):
    radius: Positive | None = Field(None, description="Tolerance radius (m); default the task's tolerance.radius")
    at_least: Annotated[float, Field(gt=0, le=1)] | None = Field(
        None, description="Probability mass required; default the task's tolerance.at_least"
    )


def build_mass_within(spec, ctx):
    return lambda s: s.mass_within(spec.radius) >= spec.at_least


def check_mass_within(spec: MassWithinSpec, ctx: CheckContext) -> list[Problem]:
    if ctx.task.object.target is None:
        return [Problem("mass_within cannot fire: the object has no target point (object.target)")]
    return []


def build_face_decided(at_least: float, ctx):
    return lambda s: s.face_mass() >= at_least


def check_face_decided(at_least: float, ctx: CheckContext) -> list[Problem]:
    """face_decided needs a face DOF in the arc's source subtasks (without one it fires at once)."""
    out = []
    for s in ctx.sources:
        if isinstance(s, NestedSubtaskSpec) or s.space not in ctx.spaces:
            continue
        if ctx.spaces[s.space].face is None:
            out.append(Problem(f"face_decided fires at once: space {s.space} has no face DOF (`face`)"))
    return out


def build_entropy_below(h: float, ctx):
    return lambda s: s.entropy() < h


def check_entropy_below(h: float, ctx: CheckContext) -> list[Problem]:
    """A bound at or above a uniform belief's entropy over a source's space fires at once."""
    out = []
    for s in ctx.sources:
        if isinstance(s, NestedSubtaskSpec) or s.space not in ctx.spaces:
            continue
        ranges = ctx.spaces[s.space].ranges()
        if ranges:
            h0 = sum(math.log(hi - lo) for lo, hi in ranges.values() if hi > lo)
            if h >= h0:
                out.append(
                    Problem(
                        f"entropy_below {h} fires at once: a uniform belief over {s.space} has entropy {h0:.2f}",
                        severity="warning",
                    )
                )
    return out


def build_actions_over(n: int, ctx):
    return lambda s: s.actions_in_subtask >= n


def build_time_over(t: float, ctx):
    return lambda s: s.now >= t


def build_signal(name: str, ctx):
    def raised(s) -> bool:
        return name in s.signals

    raised.consumes = frozenset({name})  # the arc it fires takes the signal (engine/build/events.py)
    return raised


def build_finished(name: str, ctx):
    return lambda s: s.finished == name


def check_finished(name: str, ctx: CheckContext) -> list[Problem]:
    out = []
    if any(not isinstance(s, NestedSubtaskSpec) for s in ctx.sources):
        out.append(Problem("finished fires only for a subtask that holds a nested graph"))
    if name not in ctx.terminals:
        hint = did_you_mean(name, ctx.terminals)
        tail = f" (did you mean '{hint}'?)" if hint else f"; known: {', '.join(sorted(ctx.terminals))}"
        out.append(Problem(f"unknown terminal state '{name}'{tail}", field=""))
    return out


def build_confirmed(_, ctx):
    """The last move was a confirming touch (selection ``confirm``) that passed its test, and the
    last of the streak of passes its selector asks for (``touches``)."""

    def confirmed(s) -> bool:
        v = s.verification()
        return v is not None and v[0] and s.selection["confirm"]["index"] >= s.selection["confirm"]["of"]

    return confirmed


def build_refuted(_, ctx):
    """The last move was a confirming touch (selection ``confirm``) and it failed its test."""

    def refuted(s) -> bool:
        v = s.verification()
        return v is not None and not v[0]

    return refuted


def check_verification(_, ctx: CheckContext) -> list[Problem]:
    """confirmed / refuted read a confirming touch's prediction: only ``confirm`` makes one."""
    out = []
    for s in ctx.sources:
        if isinstance(s, NestedSubtaskSpec):
            out.append(Problem("fires only after a confirming touch: a nested graph makes none", key=True))
        elif _choice_tag(s.selection) != "confirm":
            out.append(
                Problem(
                    f"never fires: the subtask's selection is {_choice_tag(s.selection)}, not confirm "
                    "(only a confirming touch has a prediction to test)",
                )
            )
    return out


ENTRIES = {
    "contact": Entry(build_contact),
    "no_contact": Entry(build_no_contact),
    "misses_in_a_row": Entry(build_misses_in_a_row, Annotated[int, Field(ge=1)]),
    "mass_within": Entry(build_mass_within, MassWithinSpec, check=check_mass_within),
    "entropy_below": Entry(build_entropy_below, float, check=check_entropy_below),
    "face_decided": Entry(build_face_decided, Annotated[float, Field(gt=0, le=1)], check=check_face_decided),
    "actions_over": Entry(build_actions_over, Annotated[int, Field(ge=0)]),
    "time_over": Entry(build_time_over, NonNegative),
    "signal": Entry(build_signal, str),
    "finished": Entry(
        build_finished,
        Annotated[str, Field(description="A nested graph in this subtask reached this terminal state")],
        check=check_finished,
    ),
    "confirmed": Entry(build_confirmed, check=check_verification),
    "refuted": Entry(build_refuted, check=check_verification),
}
