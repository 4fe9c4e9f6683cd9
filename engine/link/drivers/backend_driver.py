"""A Driver over any in-process ProbeBackend (the simulator, a physics engine): what lets
`actsense serve` host a simulated robot, so the same engine runs over the real wire protocol.

``realtime`` (>= 0) makes a move take ``realtime * duration_s`` of wall time (0: return at
once), interruptible by ``abort`` / ``stop``: a stand-in robot whose motions can be cut mid-way,
which is what the link's fault tests need.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation, Probe
from actsense.primitives.errors import ActsenseError

from actsense.engine.backends.base import ProbeBackend
from actsense.engine.link.drivers.base import Contact, Driver, DriverInfo, DriverLimits, MoveResult

RETRACTS = {"path": "reverse", "up": "up"}


def limits_for_task(task, max_force: float = 50.0, max_move_s: float = 600.0) -> DriverLimits:
    """The limits of a simulated robot built from a task: the envelope is the task's workspace
    (a probe-centre box) grown by the probe radius, so the probe centre may go exactly where the
    workspace allows; the table is the task's; max_speed the faster of the probe's two speeds."""
    ws, probe = task.workspace, task.probe
    r = probe.radius
    return DriverLimits(
        max_speed=float(max(probe.touch_speed, probe.transit_speed)),
        max_force=float(max_force),
        max_move_s=float(max_move_s),
        envelope_low=np.asarray(ws.low, dtype=float) - r,
        envelope_high=np.asarray(ws.high, dtype=float) + r,
        table_z=float(ws.table_z),
    )


class BackendDriver(Driver):
    """Moves ``backend`` (a ProbeBackend) for the server.

    info : the handshake facts; probe : the probe the backend simulates (for durations);
    normal_source : what the backend's normals are ("sim" for the simulator, "ft" for a force
    direction)."""

    def __init__(
        self, backend: ProbeBackend, info: DriverInfo, probe: Probe, realtime: float = 0.0, normal_source: str = "sim"
    ) -> None:
        if realtime < 0:
            raise ActsenseError(f"realtime factor {realtime}: must be >= 0")
        self.backend = backend
        self._info = info
        self.probe = probe
        self.realtime = float(realtime)
        self.normal_source = normal_source
        self._abort: threading.Event | None = None  # the running motion's abort event
        self.stops = 0  # how many times stop() was called (tests read it)
        self.moves = 0

    @property
    def info(self) -> DriverInfo:
        return self._info

    def position(self) -> np.ndarray | None:
        p = getattr(self.backend, "position", None)
        return None if p is None else np.asarray(p, dtype=float).copy()

    def _wait(self, seconds: float, abort: threading.Event) -> float | None:
        """Let ``realtime * seconds`` of wall time pass (one blocking wait on ``abort``, which
        ``stop`` also sets); the fraction of the motion done when cut short, else None."""
        if abort.is_set():
            return 0.0
        if self.realtime <= 0 or seconds <= 0:
            return None
        total = self.realtime * seconds
        start = time.monotonic()
        if abort.wait(total):
            return min((time.monotonic() - start) / total, 1.0)
        return None

    def guarded_move(self, waypoints, speeds, force_threshold, retract, abort, transit_speed=None) -> MoveResult:
        self._abort = abort
        w = np.asarray(waypoints, dtype=float)
        start_pos = self.position()
        if abort.is_set():
            here = w[0] if start_pos is None else start_pos
            return MoveResult("aborted", here, 0.0, 0.0, message="stopped before the move started")
        move = GuardedMove(w, np.asarray(speeds, dtype=float), label="link", retract=RETRACTS[retract])
        try:
            obs: Observation = self.backend.execute(move)
        except ActsenseError as exc:
            return MoveResult(
                "faulted",
                w[0] if start_pos is None else start_pos,
                0.0,
                0.0,
                message=f"the backend refused the move: {exc}",
            )
        self.moves += 1
        cut = self._wait(obs.exec_time, abort)
        if cut is not None:
            travelled = cut * obs.travelled
            stop = move.point_at(travelled)
            if hasattr(self.backend, "position"):
                self.backend.position = stop.copy()  # it stopped where it was, no retract
            return MoveResult("aborted", stop, travelled, cut * obs.exec_time, message="stopped mid-move")
        contact = None
        if obs.contact:
            contact = Contact(
                np.asarray(obs.point, dtype=float), np.asarray(obs.normal, dtype=float), self.normal_source
            )
        return MoveResult(
            "contact" if obs.contact else "no_contact",
            np.asarray(obs.stop, dtype=float),
            float(obs.travelled),
            float(obs.exec_time),
            contact,
        )

    def home(self, abort) -> MoveResult:
        self._abort = abort
        here = self.position()
        dt = float(self.backend.home())
        cut = self._wait(dt, abort)
        pos = self.position()
        if pos is None:
            pos = np.zeros(3) if here is None else here
        if cut is not None:
            return MoveResult("aborted", pos, 0.0, cut * dt, message="stopped while homing")
        return MoveResult("no_contact", pos, 0.0, dt)

    def stop(self) -> None:
        self.stops += 1
        abort = self._abort
        if abort is not None:
            abort.set()

    def close(self) -> None:
        self.stop()
        self.backend.close()
