"""What the events that fire task-graph arcs look at: the run's state after an action.

An event's builder (engine/build/builtins/events.py, or a plugin's) returns a
:data:`Predicate` over :class:`RunState`.
"""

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
    # the info of the selection that chose the last move (``Selection.info``; a confirming
    # touch's prediction is its "confirm" entry, read by the events confirmed / refuted)
    selection: dict | None = None

    def mass_within(self, radius: float) -> float:
        if self.target is None:
            return 0.0
        key = ("mass_within", radius)
        if key not in self.cache:
            self.cache[key] = self.belief.mass_within(self.target, radius)
        return self.cache[key]

    def face_mass(self) -> float:
        """The probability mass on the estimated face and those alike to it (1 without a face
        DOF: the face is given)."""
        if "face_mass" not in self.cache:
            self.cache["face_mass"] = self.belief.face_estimate()[1]
        return self.cache["face_mass"]

    def entropy(self) -> float:
        if "entropy" not in self.cache:
            self.cache["entropy"] = self.belief.entropy()
        return self.cache["entropy"]

    def verification(self) -> tuple[bool, str] | None:
        """The last move's confirming test (primitives/verification.py) -> (passed, why), or None
        when the last move was no confirming touch."""
        pred = (self.selection or {}).get("confirm")
        if pred is None or self.last is None:
            return None
        if "verification" not in self.cache:
            from actsense.primitives.verification import verdict

            self.cache["verification"] = verdict(pred, self.last)
        return self.cache["verification"]


Predicate = Callable[[RunState], bool]
#: A predicate may carry ``consumes``: the operator signals the arc it fires takes off the run's
#: pending set (``signal`` does: a signal moves the run once). None by default.
