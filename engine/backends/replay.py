"""`--backend replay:RUN.jsonl`: re-run the inference of a recorded run offline, no robot.

The recorded run's moves are what the robot really did, and each observation only means
something for the move that produced it. So the replay backend **dictates the moves**: the run
loop asks it for the next move (``next_move``) instead of asking the subtask's selector, and
``execute`` returns the observation logged for that move. Everything else is the engine as
configured now: other ``sigma_p`` / ``sigma_n``, other particle counts, other arcs via ``--set``
or another task file of the same object. The run ends when the graph reaches a terminal state
or when the recorded observations are used up (then ``failed``: "the recorded run's N
observations are used up").

The result's ground truth is the recorded run's (``reported_true_pose``, taken by ``make_run``):
none for a real robot's log, so no target error is claimed.

The subtask the replay is in may differ from the one the move was chosen in (other settings
fire arcs at other times); the observation is evidence all the same and goes to the current
subtask's inference.
"""

from __future__ import annotations

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation

from actsense.engine.errors import BackendError
from actsense.engine.runlog.equality import same_move
from actsense.engine.runlog.recording import Recording
from actsense.engine.backends.base import ProbeBackend


class ReplayBackend(ProbeBackend):
    """Serves a recording's (move, observation) pairs in order."""

    capabilities = frozenset({"dictates_moves"})

    def __init__(self, recording: Recording) -> None:
        if not recording.steps:
            raise BackendError(f"replay:{recording.path}: the recorded run executed no action")
        self.recording = recording
        self.cursor = 0
        true = recording.start.true_pose
        #: the recorded run's ground truth (None for a real robot): the result's errors are against it
        self.recorded_true_pose = None if true is None else np.asarray(true, dtype=float)

    def reported_true_pose(self, drawn: np.ndarray) -> np.ndarray | None:
        return self.recorded_true_pose

    @property
    def remaining(self) -> int:
        return len(self.recording.steps) - self.cursor

    def next_move(self) -> tuple[GuardedMove | None, str]:
        """-> (the next recorded move, its description) or (None, why the replay ends)."""
        if self.cursor >= len(self.recording.steps):
            n = len(self.recording.steps)
            return None, f"replay: the recorded run's {n} observation{'s' * (n != 1)} are used up"
        step = self.recording.steps[self.cursor]
        return step.move, f"recorded action {step.i} ({step.subtask})"

    def execute(self, move: GuardedMove) -> Observation:
        if self.cursor >= len(self.recording.steps):
            raise BackendError(f"replay:{self.recording.path}: no recorded observation left")
        step = self.recording.steps[self.cursor]
        if move is not step.move and not same_move(move, step.move):
            raise BackendError(
                f"replay:{self.recording.path}: the engine sent '{move.label}', but the recorded "
                f"action {step.i} is '{step.move.label}' (replay takes moves from the log only)"
            )
        self.cursor += 1
        return step.obs

    def home(self) -> float:
        return 0.0

    def close(self) -> None:
        pass

    def describe(self) -> dict:
        """The log replayed, its action count and the backend that recorded it."""
        return {
            "kind": "replay",
            "settings": {
                "log": str(self.recording.path),
                "actions": len(self.recording.steps),
                "recorded_backend": self.recording.start.backend.model_dump(mode="json"),
            },
        }


__all__ = ["ReplayBackend"]
