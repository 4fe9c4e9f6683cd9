"""A Driver over any in-process ProbeBackend (the simulator, a physics engine): what lets
`actsense serve` host a simulated robot, so the same engine runs over the real wire protocol.

``realtime`` (>= 0) makes a move take ``realtime * duration_s`` of wall time (0: return at
once), interruptible by ``abort`` / ``stop``: a stand-in robot whose motions can be cut mid-way,
which is what the link's fault tests need. A move cut short stops where the simulated probe was
at that moment of its timeline: the transit (at the probe's transit speed), the path at its
speeds up to the stop, the retract (at the transit speed), then the overhead at rest.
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
NOT_STARTED = "stopped before the move started"  # an aborted move the backend never executed


def limits_for_task(task, max_force: float = 50.0, max_move_s: float = 600.0) -> DriverLimits:
    """The limits of a simulated robot built from a task: the envelope is the task's workspace
    (a probe-centre box) grown by the probe radius, so the probe centre may go exactly where the
    workspace allows; the table is the task's; max_speed the faster of the probe's two speeds.
    The simulator moves the transit and the retract at the probe's transit speed and adds the
    probe's overhead to every move, so the limits say so (the server counts them in a move's time)."""
    ws, probe = task.workspace, task.probe
    r = probe.radius
    return DriverLimits(
        max_speed=float(max(probe.touch_speed, probe.transit_speed)),
        max_force=float(max_force),
        max_move_s=float(max_move_s),
        envelope_low=np.asarray(ws.low, dtype=float) - r,
        envelope_high=np.asarray(ws.high, dtype=float) + r,
        table_z=float(ws.table_z),
        transit_speed=float(probe.transit_speed),
        retract_speed=float(probe.transit_speed),
        overhead_s=float(probe.overhead),
    )


def position_at(
    move: GuardedMove, start: np.ndarray | None, travelled: float, probe: Probe, t: float
) -> tuple[np.ndarray, float, str]:
    """Where a simulated move is ``t`` s after it began: (probe centre (3,) m, m along the path
    so far, the phase: "transit" | "path" | "retract" | "rest").

    The timeline: the transit from ``start`` to the first waypoint at ``probe.transit_speed``,
    the path at its speeds up to ``travelled`` m (where the move stops), the retract at
    ``probe.transit_speed`` (back along the path, or straight to the first waypoint's height),
    then at rest at ``move.rest_position`` (the overhead)."""
    w = move.waypoints
    v = probe.transit_speed
    if start is not None:
        gap = float(np.linalg.norm(w[0] - start))
        if t < gap / v:
            return start + (t * v / gap) * (w[0] - start), 0.0, "transit"
        t -= gap / v
    cum = np.concatenate([[0.0], np.cumsum(move.lengths)])
    seg_t = np.clip(travelled - cum[:-1], 0.0, move.lengths) / move.speeds
    if t < float(np.sum(seg_t)):
        k = int(np.searchsorted(np.cumsum(seg_t), t, side="right"))
        along = float(cum[k] + (t - float(np.sum(seg_t[:k]))) * move.speeds[k])
        return move.point_at(along), along, "path"
    t -= float(np.sum(seg_t))
    stop = move.point_at(travelled)
    rest = move.rest_position(travelled)
    if move.retract == "up":
        back = abs(float(rest[2] - stop[2]))
        if t * v < back:
            return stop + (t * v / back) * (rest - stop), travelled, "retract"
    elif t * v < travelled:
        return move.point_at(travelled - t * v), travelled, "retract"
    return rest, travelled, "rest"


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

    def wall_s(self, motion_s: float) -> float | None:
        """``realtime`` x the motion's time; None at realtime 0 (a move is computed at once)."""
        return self.realtime * float(motion_s) if self.realtime > 0 else None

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
            return MoveResult("aborted", here, 0.0, 0.0, message=NOT_STARTED)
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
            elapsed = cut * obs.exec_time
            stop, travelled, phase = position_at(move, start_pos, float(obs.travelled), self.probe, elapsed)
            if hasattr(self.backend, "position"):
                self.backend.position = stop.copy()  # it stopped where it was
            return MoveResult("aborted", stop, travelled, elapsed, message=f"stopped during the {phase}")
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
