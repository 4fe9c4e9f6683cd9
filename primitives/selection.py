"""Action selection: which move to execute next.

Selectors read a clock they are given (simulated or wall), never the time module, so runs are
deterministic under a simulated clock.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .actions import ActionSpace, GuardedMove
from .belief import ParticleBelief


class Clock(Protocol):
    """What selectors need of a clock: the current time in seconds."""

    def now(self) -> float: ...


@dataclass
class Selection:
    """A selector's answer: the move (None = nothing left to do) and what choosing cost."""

    action: GuardedMove | None
    candidates_evaluated: int = 0
    info: dict = field(default_factory=dict)


class ActionSelector(ABC):
    """Chooses the next action from an action space given the belief.

    Must provide ``select``; ``reset`` may be overridden to clear per-subtask state.
    """

    @abstractmethod
    def select(
        self, belief: ParticleBelief, actions: ActionSpace, clock: Clock, rng: np.random.Generator
    ) -> Selection: ...

    def reset(self) -> None:
        """Called when the subtask is (re)entered."""


class RandomSelector(ActionSelector):
    """A move drawn uniformly from the action space (Section 7.1)."""

    def select(self, belief, actions, clock, rng) -> Selection:
        return Selection(actions.sample(belief, rng), 1)


class SequentialSelector(ActionSelector):
    """The action space's moves in their fixed order (e.g. zig-zag sweeps), cycling."""

    def __init__(self) -> None:
        self.index = 0

    def reset(self) -> None:
        self.index = 0

    def select(self, belief, actions, clock, rng) -> Selection:
        moves = actions.candidates(belief, rng, 10**6)
        if not moves:
            return Selection(None, 0)
        move = moves[self.index % len(moves)]
        self.index += 1
        return Selection(move, 1, {"index": self.index - 1, "of": len(moves)})
