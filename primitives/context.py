"""What the run loop hands a primitive on every call, and what a primitive may keep.

The primitives of a loaded task graph are set up once and never change while a task runs:
they may run any number of times, in any order, in any process. Whatever one run changes lives
in objects the run creates and owns:

- ``RunContext``: one per run, created by the run loop and read (never written) by primitives:
  the clock, where the probe waits, and the evidence the belief was built from.
- a primitive's **memory**: an object the primitive creates for the run (``start_run()``),
  adjusts on every subtask entry (``enter_subtask(memory)``) and receives back on every call.
  Only the primitive itself looks inside it; the run loop stores it, keyed by subtask.

Lifecycle of a primitive (selectors and inference schemes alike)::

    __init__ / builder     once per task: settings, geometry, precomputation
    start_run()            once per run, per subtask: -> memory (None when stateless)
    enter_subtask(memory)  each time the run enters the subtask (the first time too) -> memory
    select / update        per action, with (belief, ..., ctx, rng, memory)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation


class Clock(Protocol):
    """What primitives need of a clock (seconds of task time).

    ``now()`` is the task time. ``charge(kind, units)`` reports counted work as it is done
    (kind: "gain_prepare" with units = hypotheses x particles, "gain_eval" with units =
    hypotheses x particles per candidate, ...): a cost-model clock advances by it, so an anytime
    loop sees its time pass deterministically; a wall clock ignores it (real time passes).
    """

    def now(self) -> float: ...

    def charge(self, kind: str, units: float = 1.0) -> None: ...


@dataclass(frozen=True)
class Evidence:
    """One executed action: the move the robot was told to make and what it observed."""

    move: GuardedMove
    obs: Observation


@dataclass
class RunContext:
    """The run's view handed to primitives (read-only for them; the run loop keeps it current).

    clock    : the run's clock (``Clock``); read time only from here
    position : (3,) world m, where the probe centre waits before the next move; None = unknown
               (``ActionSpace.t_exec(move, ctx.position)`` adds the transit from there)
    evidence : every executed (move, observation) since the belief last started afresh (the
               run's start or a ``transfer: reset`` arc), oldest first; during ``update`` the
               observation being incorporated is the last entry. It is carried across arcs, so
               a filter that must recover can reweight by all of it.
    """

    clock: Clock
    position: np.ndarray | None = None
    evidence: list[Evidence] = field(default_factory=list)


class NullClock:
    """A clock that stands still: for calling a primitive outside a run (tools, benchmarks)."""

    def now(self) -> float:
        return 0.0

    def charge(self, kind: str, units: float = 1.0) -> None:
        pass


__all__ = ["Clock", "Evidence", "RunContext", "NullClock"]
