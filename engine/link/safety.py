"""The robot side's own safety checks: run by the server on every move, whatever the client sent.

A move passes when (0) it has 2 to ``MAX_WAYPOINTS`` waypoints, one speed each; (1) every
segment's swept probe sphere stays inside the envelope box and above the table, the transit from
the probe's current position to the first waypoint included; (2) every speed is positive and at
most ``max_speed``; (3) the force threshold is positive and at most ``max_force``; (4) the whole
motion takes at most ``max_move_s`` (``motion_time``: the transit, the path, the longest retract
the move can need, the driver's overhead). The retract needs no envelope check of its own: it
runs back along the checked path ("path") or straight up or down from a point of it to the first
waypoint's height ("up"), which stays in the same convex box.

**Lemma (swept sphere in a box).** Let E = [l, h] be a box, B_r the closed ball of radius r
about the origin, S = [a, b] a segment. Then the swept sphere S ⊕ B_r lies in E iff a and b
both lie in the shrunk box E_r = [l + r, h − r] (r added to / subtracted from every coordinate).

*Proof.* (⇐) E_r is an intersection of half-spaces, hence convex, so a, b ∈ E_r gives
S ⊂ E_r. A ball q ⊕ B_r spans [q_i − r, q_i + r] along each axis i, so q ∈ E_r means
l_i ≤ q_i − r and q_i + r ≤ h_i for every i: the ball lies in E. Every point of S ⊕ B_r lies in
such a ball with q ∈ S. (⇒) a and b are points of S, so a ⊕ B_r ⊂ E; the points a ± r e_i of
that ball lie in E, i.e. l_i + r ≤ a_i ≤ h_i − r: a ∈ E_r, and likewise b. ∎

The table is the half-space z ≥ table_z, and the same argument (one axis, one side) shows the
swept sphere stays above it iff both endpoints have z ≥ table_z + r. So a polyline is safe iff
every waypoint (and the current position, the start of the transit) lies in
E_r ∩ {z ≥ table_z + r}: one vectorised comparison over the (K, 3) waypoints. If E_r is empty
(the box narrower than 2 r along some axis) no move passes.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from actsense.engine.link.drivers.base import DriverLimits
from actsense.engine.wire.protocol import MAX_WAYPOINTS

TOL = 1e-9  # m; a waypoint this close outside the allowed box still passes (float round-off)


@dataclass(frozen=True)
class Verdict:
    """None of these fields when the move passes; else the reject code and the reason."""

    code: str
    message: str


def allowed_box(limits: DriverLimits, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) (3,) m: the box the probe centre may occupy (envelope shrunk by the radius,
    z floored at table_z + radius)."""
    low = np.asarray(limits.envelope_low, dtype=float) + radius
    high = np.asarray(limits.envelope_high, dtype=float) - radius
    low = low.copy()
    low[2] = max(low[2], float(limits.table_z) + radius)
    return low, high


def centres_inside(points: np.ndarray, limits: DriverLimits, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """points : (M, 3) probe centres -> (inside the envelope, above the table) : two (M,) bool.

    By the lemma, a segment's swept sphere is safe iff both its endpoints are inside and above."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    low = np.asarray(limits.envelope_low, dtype=float) + radius
    high = np.asarray(limits.envelope_high, dtype=float) - radius
    inside = np.all((p >= low - TOL) & (p <= high + TOL), axis=1)
    above = p[:, 2] >= float(limits.table_z) + radius - TOL
    return inside, above


def path_time(waypoints: np.ndarray, speeds: np.ndarray, position: np.ndarray | None = None) -> float:
    """s: the transit from ``position`` (when known) at speeds[0] plus each segment at its speed.

    waypoints : (K, 3) m; speeds : (K,) m/s, speeds[k] the speed on the way to waypoint k."""
    w = np.asarray(waypoints, dtype=float)
    lengths = np.linalg.norm(np.diff(w, axis=0), axis=1)
    t = float(np.sum(lengths / speeds[1:]))
    if position is not None:
        t += float(np.linalg.norm(w[0] - np.asarray(position, dtype=float))) / float(speeds[0])
    return t


def retract_length(waypoints: np.ndarray, retract: str) -> float:
    """m: the longest retract the move can need, wherever it stops. "path": back along the whole
    path; "up": straight up or down to the first waypoint's height from the point of the path
    farthest from it in z (a polyline's z extremes are at its waypoints)."""
    w = np.asarray(waypoints, dtype=float)
    if retract == "up":
        return float(np.max(np.abs(w[1:, 2] - w[0, 2]))) if len(w) > 1 else 0.0
    return float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1)))


def motion_time(
    waypoints: np.ndarray,
    speeds: np.ndarray,
    limits: DriverLimits,
    retract: str = "path",
    position: np.ndarray | None = None,
) -> float:
    """s the whole move may take: the transit from ``position`` (when known) at the driver's
    ``transit_speed`` (else speeds[0]), each segment at its speed, the longest retract
    (``retract_length``) at ``retract_speed`` (else ``max_speed``), and ``overhead_s``.

    waypoints : (K, 3) m; speeds : (K,) m/s, speeds[k] the speed on the way to waypoint k."""
    w = np.asarray(waypoints, dtype=float)
    s = np.asarray(speeds, dtype=float)
    transit = s[0] if limits.transit_speed is None else float(limits.transit_speed)
    path = path_time(w, np.concatenate([[transit], s[1:]]), position)
    back = limits.max_speed if limits.retract_speed is None else float(limits.retract_speed)
    return path + retract_length(w, retract) / back + float(limits.overhead_s)


def check_move(
    waypoints: np.ndarray,
    speeds: np.ndarray,
    force_threshold: float,
    limits: DriverLimits,
    radius: float,
    position: np.ndarray | None = None,
    retract: str = "path",
) -> Verdict | None:
    """None when the move may run, else the first failed check (code, message).

    waypoints : (K, 3) m, world; speeds : (K,) m/s (speeds[0]: the transit to waypoints[0]);
    force_threshold : N; position : (3,) m, the probe centre now, when the driver knows it;
    retract : "path" | "up", for the move's time."""
    w = np.asarray(waypoints, dtype=float)
    s = np.asarray(speeds, dtype=float)
    if w.ndim != 2 or w.shape[1] != 3 or not 2 <= len(w) <= MAX_WAYPOINTS or s.shape != (len(w),):
        return Verdict(
            "BAD_MOVE",
            f"expected 2 to {MAX_WAYPOINTS} waypoints (K, 3) with K speeds, got {w.shape} and {s.shape}",
        )
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(s)) and np.isfinite(force_threshold)):
        return Verdict("BAD_MOVE", "a waypoint, speed or force threshold is not a finite number")
    pts = w if position is None else np.vstack([np.asarray(position, dtype=float)[None], w])
    inside, above = centres_inside(pts, limits, radius)
    if not above.all():
        k = int(np.argmin(above))
        what = "the current position" if position is not None and k == 0 else f"waypoint {k - (position is not None)}"
        z = pts[k, 2]
        return Verdict(
            "BELOW_TABLE",
            f"{what} puts the probe sphere below the table: centre z {z:.6f} m, lowest "
            f"allowed {limits.table_z + radius:.6f} m (table {limits.table_z:.6f} + radius {radius:.6f})",
        )
    if not inside.all():
        k = int(np.argmin(inside))
        what = "the current position" if position is not None and k == 0 else f"waypoint {k - (position is not None)}"
        p = pts[k]
        low = np.asarray(limits.envelope_low) + radius
        high = np.asarray(limits.envelope_high) - radius
        axis = int(np.argmax(np.maximum(low - p, p - high)))
        dof = "xyz"[axis]
        return Verdict(
            "OUTSIDE_ENVELOPE",
            f"{what} takes the probe sphere outside the envelope in {dof}: centre "
            f"{dof} {p[axis]:.6f} m, allowed [{low[axis]:.6f}, {high[axis]:.6f}] m (envelope "
            f"[{limits.envelope_low[axis]:.6f}, {limits.envelope_high[axis]:.6f}] shrunk by the "
            f"radius {radius:.6f})",
        )
    if np.any(s <= 0) or np.any(s > limits.max_speed * (1 + 1e-12)):
        k = int(np.argmax((s <= 0) | (s > limits.max_speed)))
        return Verdict("SPEED_LIMIT", f"waypoint {k} speed {s[k]:.6g} m/s; allowed (0, {limits.max_speed:.6g}] m/s")
    if not 0 < force_threshold <= limits.max_force:
        return Verdict("FORCE_LIMIT", f"force threshold {force_threshold:.6g} N; allowed (0, {limits.max_force:.6g}] N")
    t = motion_time(w, s, limits, retract, position)
    if t > limits.max_move_s:
        return Verdict(
            "DURATION_LIMIT",
            f"the move may take {t:.3f} s (transit, path at its speeds, {retract} retract, overhead); "
            f"at most {limits.max_move_s:.3f} s",
        )
    return None


class Watchdog:
    """Calls ``on_expire()`` once when armed and not kicked for ``timeout`` s.

    One thread sleeping on a condition (no polling); ``arm(timeout)`` starts or restarts the
    count, ``kick()`` restarts it, ``disarm()`` stops it, ``close()`` ends the thread (joined).
    ``on_expire`` runs on the watchdog's thread, outside its lock."""

    def __init__(self, on_expire: Callable[[], None], name: str = "watchdog") -> None:
        self._on_expire = on_expire
        self._cond = threading.Condition()
        self._timeout: float | None = None
        self._deadline: float | None = None
        self._closed = False
        self.expired = 0  # how many times it fired
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def arm(self, timeout: float) -> None:
        with self._cond:
            self._timeout = float(timeout)
            self._deadline = time.monotonic() + self._timeout
            self._cond.notify()

    def kick(self) -> None:
        with self._cond:
            if self._timeout is not None and self._deadline is not None:
                self._deadline = time.monotonic() + self._timeout

    def disarm(self) -> None:
        with self._cond:
            self._timeout = self._deadline = None
            self._cond.notify()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        if self._thread is not threading.current_thread():
            self._thread.join()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._closed:
                    if self._deadline is None:
                        self._cond.wait()
                        continue
                    remaining = self._deadline - time.monotonic()
                    if remaining <= 0:
                        self._timeout = self._deadline = None
                        break
                    self._cond.wait(remaining)
                if self._closed:
                    return
            self.expired += 1
            try:
                self._on_expire()
            except Exception:  # noqa: BLE001 - a failing callback must not kill the watchdog
                pass
