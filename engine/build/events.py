"""Events that fire task-graph arcs: predicates over the run's state after an action."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from actsense.primitives.actions import Observation
from actsense.primitives.belief import ParticleBelief


@dataclass
class RunState:
    """What events may look at after each action."""

    belief: ParticleBelief
    target: np.ndarray
    last: Observation | None = None
    now: float = 0.0
    actions_in_subtask: int = 0
    misses_in_a_row: int = 0
    signals: set[str] = field(default_factory=set)
    finished: str | None = None  # terminal a nested graph just reached
    cache: dict = field(default_factory=dict)

    def mass_within(self, radius: float) -> float:
        if self.target is None:
            return 0.0
        key = ("mass_within", radius)
        if key not in self.cache:
            self.cache[key] = self.belief.mass_within(self.target, radius)
        return self.cache[key]

    def entropy(self) -> float:
        if "entropy" not in self.cache:
            self.cache["entropy"] = self.belief.entropy()
        return self.cache["entropy"]


Predicate = Callable[[RunState], bool]


def contact(_: object) -> Predicate:
    return lambda s: s.last is not None and s.last.contact


def no_contact(_: object) -> Predicate:
    return lambda s: s.last is not None and not s.last.contact


def misses_in_a_row(n: int) -> Predicate:
    return lambda s: s.misses_in_a_row >= n


def mass_within(spec) -> Predicate:
    return lambda s: s.mass_within(spec.radius) >= spec.at_least


def entropy_below(h: float) -> Predicate:
    return lambda s: s.entropy() < h


def actions_over(n: int) -> Predicate:
    return lambda s: s.actions_in_subtask >= n


def time_over(t: float) -> Predicate:
    return lambda s: s.now >= t


def signal(name: str) -> Predicate:
    return lambda s: name in s.signals


def finished(name: str) -> Predicate:
    return lambda s: s.finished == name


EVENTS: dict[str, Callable[..., Predicate]] = {
    "finished": finished,
    "contact": contact,
    "no_contact": no_contact,
    "misses_in_a_row": misses_in_a_row,
    "mass_within": mass_within,
    "entropy_below": entropy_below,
    "actions_over": actions_over,
    "time_over": time_over,
    "signal": signal,
}
