"""The one interface every robot-side driver implements (sim, physics, ur, a user's own).

All positions are probe-centre positions in the task's world (table) frame, metres; speeds m/s;
forces N; times s. The server checks every move against its own envelope and limits *before*
calling a driver; a driver checks again where it can (a robot controller's own limits).
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

OUTCOMES = ("contact", "no_contact", "aborted", "faulted")
SAFETY_STATES = ("ok", "protective_stop", "emergency_stop")
NORMAL_SOURCES = ("ft", "model", "sim")


@dataclass(frozen=True)
class DriverLimits:
    """What the robot side allows. envelope_low/high : (3,) m, the box the whole probe sphere
    stays inside (so the probe centre stays in the box shrunk by the probe radius); table_z : m,
    the table surface (the probe sphere never goes below it); max_speed m/s; max_force N, the
    highest guard threshold; max_move_s s, the longest a move may take (``safety.motion_time``:
    transit, path, the longest retract, overhead).

    transit_speed : m/s the driver moves the transit to the first waypoint at, whatever the
    client asked (None: the client's first-waypoint speed); retract_speed : m/s of the retract
    (None: max_speed); overhead_s : s a move takes besides its motion (a simulator's modelled
    time per action). The server counts all three in a move's time, so declare them as the
    robot moves."""

    max_speed: float
    max_force: float
    max_move_s: float
    envelope_low: np.ndarray
    envelope_high: np.ndarray
    table_z: float = 0.0
    transit_speed: float | None = None
    retract_speed: float | None = None
    overhead_s: float = 0.0


@dataclass(frozen=True)
class DriverInfo:
    model: str  # e.g. "UR5e", "actsense simulator"
    driver: str  # the driver's registry name: "sim", "physics", "ur", ...
    probe_radius: float  # m
    limits: DriverLimits
    capabilities: tuple[str, ...] = ()  # e.g. ("guarded_move", "home", "wrench", "sim_truth")
    extra: dict = field(default_factory=dict)  # driver-specific facts for the welcome (e.g. a sim's true pose)


@dataclass
class Contact:
    point: np.ndarray  # (3,) m, world: stop position - radius * normal on a force probe
    normal: np.ndarray  # (3,) unit, world, pointing out of the object
    normal_source: str = "sim"  # ft | model | sim
    wrench: np.ndarray | None = None  # (6,) N, N m at the stop, when measured


@dataclass
class MoveResult:
    outcome: str  # one of OUTCOMES
    stop_position: np.ndarray  # (3,) m, where the probe came to rest (before any retract)
    travelled: float  # m along the path before stopping
    duration_s: float  # s the motion took, retract included
    contact: Contact | None = None
    message: str = ""  # why, for aborted / faulted


class Driver(ABC):
    """Moves one force probe. Called from one server thread at a time, except ``stop``, which
    may be called from any thread at any moment (mid-move included) and must be idempotent."""

    @property
    @abstractmethod
    def info(self) -> DriverInfo:
        """Static facts for the handshake."""

    @abstractmethod
    def guarded_move(
        self,
        waypoints: np.ndarray,
        speeds: np.ndarray,
        force_threshold: float,
        retract: str,
        abort: threading.Event,
    ) -> MoveResult:
        """Follow ``waypoints`` (K, 3) at ``speeds`` (K-1,) until the sensed force exceeds
        ``force_threshold`` or the path ends; then retract ("path": back along the path to the
        first waypoint, "up": straight up to the first waypoint's height). Must return promptly
        with outcome "aborted" once ``abort`` is set.

        The probe first goes from where it is to ``waypoints[0]``. A driver whose signature also
        takes a ``transit_speed`` keyword (m/s) is given the client's speed for that transit (the
        first waypoint's ``speed`` in the protocol, checked against ``max_speed``); otherwise it
        chooses its own transit speed, at most ``limits.max_speed``, declared as
        ``limits.transit_speed`` (so the server counts it in the move's time).

        An aborted or faulted result's ``stop_position`` is where the probe was when the motion
        stopped, on the retract if it stopped there; ``travelled`` never counts the retract."""

    @abstractmethod
    def home(self, abort: threading.Event) -> MoveResult:
        """Go to the home position."""

    @abstractmethod
    def stop(self) -> None:
        """Stop the motion now (decelerate to rest). Idempotent; safe from any thread. The robot
        counts as at rest once the running ``guarded_move`` / ``home`` has returned (the server
        acknowledges a stop with ``stopped`` then), so those return only when it is."""

    def wall_s(self, motion_s: float) -> float | None:
        """s of wall time a motion of ``motion_s`` s (as ``duration_s`` counts it) takes here,
        for the server's overrun watchdog; None when the driver's wall time is not tied to the
        motion (a simulator that computes a move at once). Default: the motion's own time."""
        return float(motion_s)

    def begin_session(self) -> None:
        """A new client took control (after its handshake); e.g. a simulator restarts its world."""

    def begin_run(self, run: str | None, moves) -> None:
        """A new client took control for ``run`` (its ``hello.run``; None: a session of its own).
        ``moves`` is the server's ``MoveStore``: ``moves.moves(run)`` lists the entries
        ({"run", "id", "kind", "request", "result"}) of the moves run for ``run`` (every run's when
        None), in order, e.g. for a simulator to rebuild the world of a run it no longer holds.
        The server calls this, not ``begin_session``; the default calls ``begin_session`` (a robot's
        world is the physical one: nothing to restore)."""
        self.begin_session()

    def safety_state(self) -> str:
        """ok | protective_stop | emergency_stop, as the robot reports it."""
        return "ok"

    def reset_protective_stop(self) -> None:
        """Clear a protective stop after an explicit operator reset (no-op when none)."""

    def position(self) -> np.ndarray | None:
        """(3,) m, the probe centre now, when the driver knows it (the server then checks the
        transit to a move's first waypoint too, and reports it in the welcome)."""
        return None

    def signals(self) -> list[str]:
        """Operator signals raised on the robot side since the last call (e.g. a pendant button)."""
        return []

    def close(self) -> None:
        """Release the robot."""
