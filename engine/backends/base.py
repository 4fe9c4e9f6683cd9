"""The probe backend interface, shared by the simulator and the real robot link."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from actsense.primitives.actions import GuardedMove, Observation

from actsense.engine.errors import BackendError


class BackendFault(BackendError):
    """The backend cannot go on (link lost, deadline passed, garbage, protective stop...). The
    probe was told to stop before this was raised; the run loop ends the run in ``failed`` with
    this message as the reason (and flushes its log). Never retried: a move is never re-sent."""


class ProbeBackend(ABC):
    """Executes guarded moves and reports what the probe felt.

    Must provide ``execute``, ``home`` and ``close``. ``execute`` is only ever given moves the
    engine has checked against the workspace; a backend checks again before moving. Whoever
    builds a backend closes it (``run/compose.py`` for the backends of a run plan).

    What a backend can do beyond that it declares in ``capabilities``:

    simulated      : a simulator, not a robot (a run's default clock is the cost model's)
    fast_forward   : a resumed run replays the logged moves through it, so its world (sensor
                     noise stream, probe position) stands where the original run left it; a
                     simulator whose world restarts with every run (the in-process one, a remote
                     one without move_results). Without it the logged observations are taken and
                     the robot never moves
    move_results   : its world outlives the connection and keeps the result of every move by run
                     and id (a link to `actsense serve`): a resumed run goes on with the logged run
                     id (``continue_run(run_id, moves)``) and asks it for the move in flight when
                     the log was cut (``recover(move)``: its observation, or None when it never ran)
                     instead of sending it again; a simulated server keeps the run's world, so the
                     logged prefix is not sent again
    dictates_moves : it serves a recorded run's moves (``recording``): the run takes them
                     instead of asking its selectors (``backends/replay.py``)
    """

    capabilities: frozenset[str] = frozenset()

    @abstractmethod
    def execute(self, move: GuardedMove) -> Observation:
        """Run the move until the first contact or its end; the observation's exec_time is the
        time the motion took (s)."""

    @abstractmethod
    def home(self) -> float:
        """Go to the home position; returns the time it took (s)."""

    @abstractmethod
    def close(self) -> None:
        """Release the robot or the connection."""

    def signals(self) -> set[str]:
        """Operator signals raised since the last call (names); none by default."""
        return set()

    #: Where the probe is when the run starts, when the backend knows better than the task (a
    #: robot reports it at connection; (3,) world m): the run starts there. None:
    #: the workspace's home.
    start_position: np.ndarray | None = None

    def reported_true_pose(self, drawn: np.ndarray) -> np.ndarray | None:
        """The ground truth the run is scored against, given the pose the run's world drew for the
        backend: that pose (the default, a simulator placing the part there), a recorded run's
        (a replay), a simulated server's, or None (a real robot: no target error)."""
        return drawn

    def describe(self) -> dict:
        """What the run log's ``start`` record says about this backend (``runlog.records.BackendInfo``):
        {"kind": name, "settings": {every setting that shapes its observations, as JSON values}}.
        The default: the class name and no settings."""
        return {"kind": type(self).__name__, "settings": {}}
