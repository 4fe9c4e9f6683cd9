"""Is a robot's `result` possible for the move the engine sent? A pure check, before the result
becomes an observation.

The filter's observation checks (``primitives/observation_checks.py``) refuse an observation
that is unusable and the run carries on; this check is stricter in consequence: a result that
no probe following the sent path could have produced means the robot (or its driver) reports
nonsense, so ``RemoteBackend.execute`` treats it as a backend fault (stop, close the link, end
the run) instead of moving such a robot again.

What is checked, in this order (the first violation is the reason):

1. every number is finite (the stop, ``travelled``, ``duration_s``, the contact's point, normal
   and wrench), ``travelled`` >= 0 and ``duration_s`` >= 0;
2. the stop lies inside the robot's envelope (the welcome's box shrunk by the probe radius,
   above the table), within ``PATH_TOL``;
3. the stop lies on the sent path (the transit from where the probe was to the first waypoint,
   then the waypoints), within ``PATH_TOL``; the retract starts at the stop, so it bounds the
   duration only;
4. ``travelled`` is at most the guarded path's length + ``PATH_TOL``; on a contact the point
   ``travelled`` designates along the path is within ``PATH_TOL`` of the stop (the engine's
   rest position and the likelihood's free path come from it); on a miss the stop is the last
   waypoint, within ``PATH_TOL`` (a miss's ``travelled`` is not used: the whole path was free);
5. a contact has a unit normal (within ``NORMAL_TOL``) and its point lies at the probe radius
   from the stop, within ``CONTACT_TOL``; a miss carries no contact;
6. ``duration_s`` is at most ``max_s`` (the deadline the engine allowed the move: a longer
   motion would have been stopped) and at least the time to cover ``travelled`` at the robot's
   ``max_speed``.
"""

from __future__ import annotations

import math

import numpy as np

from actsense.primitives.actions import GuardedMove, Probe
from actsense.primitives.observation_checks import distance_to_polyline

from actsense.engine.wire import protocol as P

#: m: how far the stop may lie off the sent path, past its end, off the point ``travelled``
#: designates, or outside the envelope. A force-guarded stop overshoots along the path by
#: speed x guard latency plus braking (0.05 m/s x 20-40 ms = 1-2 mm at touch speed) and deflects
#: sideways by the probe mount's compliance under the guard force (about 1 mm); 5 mm is twice
#: that, yet far below the errors a broken driver makes (mm read as m, a swapped axis, a wrong
#: frame: centimetres to metres). It is looser than the filter's 2 mm refusal on purpose: a
#: fault is for a result that cannot be true, not one merely too noisy to use.
PATH_TOL = 0.005

#: m: how far the contact point's distance from the stop (the probe centre) may differ from the
#: probe radius. A force-sensing driver reports stop - radius x normal (exactly the radius); the
#: simulator adds its contact-point noise (1 mm std per axis by default: 5 mm is about 5 sigma of
#: the 3-D error).
CONTACT_TOL = 0.005

#: how far the contact normal's length may differ from 1 (the protocol's own bound)
NORMAL_TOL = 1e-3


def _mm(v: float) -> str:
    return f"{v * 1000:.1f} mm"


def _vec(v) -> str:
    return "[" + ", ".join(f"{float(c):.4f}" for c in v) + "] m"


def _finite(res: P.Result) -> str | None:
    """Step 1: every number finite, the distance and the duration not negative."""
    named = [("stop_position", res.stop_position)]
    if res.contact is not None:
        named += [("contact point", res.contact.point), ("contact normal", res.contact.normal)]
        if res.contact.wrench is not None:
            named.append(("contact wrench", res.contact.wrench))
    for name, v in named:
        if not all(math.isfinite(float(c)) for c in v):
            return f"the {name} {list(v)} is not finite"
    for name, v in (("travelled", res.travelled), ("duration_s", res.duration_s)):
        if not math.isfinite(float(v)):
            return f"{name} is {v}"
        if v < 0:
            return f"{name} {float(v):g} is negative"
    return None


def _in_envelope(stop: np.ndarray, limits: P.Limits, radius: float) -> str | None:
    """Step 2: the probe centre inside the envelope shrunk by the radius, above the table."""
    low = np.asarray(limits.envelope.low, dtype=float) + radius
    high = np.asarray(limits.envelope.high, dtype=float) - radius
    low[2] = max(low[2], limits.table_z + radius)
    for i, dof in enumerate("xyz"):
        if stop[i] < low[i] - PATH_TOL:
            return (
                f"the stop position {dof} {stop[i]:.4f} m is below the robot's envelope, {low[i]:.4f} m for the "
                f"probe centre (tolerance {_mm(PATH_TOL)})"
            )
        if stop[i] > high[i] + PATH_TOL:
            return (
                f"the stop position {dof} {stop[i]:.4f} m is above the robot's envelope, {high[i]:.4f} m for the "
                f"probe centre (tolerance {_mm(PATH_TOL)})"
            )
    return None


def _on_path(stop: np.ndarray, move: GuardedMove, start: np.ndarray | None) -> str | None:
    """Step 3: the stop on the transit + the guarded path."""
    w = np.asarray(move.waypoints, dtype=float)
    path = w if start is None else np.vstack([np.asarray(start, dtype=float)[None], w])
    off = float(distance_to_polyline(stop, path)[0])
    if off > PATH_TOL:
        return f"the stop position {_vec(stop)} lies {_mm(off)} off the sent path (tolerance {_mm(PATH_TOL)})"
    return None


def _travelled(res: P.Result, stop: np.ndarray, move: GuardedMove) -> str | None:
    """Step 4: ``travelled`` within the path and where the stop is."""
    length = float(np.sum(move.lengths))
    t = float(res.travelled)
    if t > length + PATH_TOL:
        return f"travelled {t:.4f} m is beyond the path's {length:.4f} m (tolerance {_mm(PATH_TOL)})"
    if res.outcome == "contact":
        gap = float(np.linalg.norm(move.point_at(t) - stop))
        if gap > PATH_TOL:
            return (
                f"travelled {t:.4f} m designates a point {_mm(gap)} from the stop position {_vec(stop)} "
                f"(tolerance {_mm(PATH_TOL)})"
            )
        return None
    gap = float(np.linalg.norm(np.asarray(move.waypoints[-1], dtype=float) - stop))
    if gap > PATH_TOL:
        return f"a miss whose stop position {_vec(stop)} is {_mm(gap)} from the path's end (tolerance {_mm(PATH_TOL)})"
    return None


def _contact(res: P.Result, stop: np.ndarray, radius: float) -> str | None:
    """Step 5: a unit normal, the point at the radius from the stop; a miss without a contact."""
    c = res.contact
    if res.outcome != "contact":
        return None if c is None else f"a {res.outcome} result carries a contact"
    if c is None:
        return "a contact result without its point and normal"
    norm = float(np.linalg.norm(np.asarray(c.normal, dtype=float)))
    if abs(norm - 1.0) > NORMAL_TOL:
        return f"the contact normal's length is {norm:.6g}, not 1 (tolerance {NORMAL_TOL:g})"
    dist = float(np.linalg.norm(np.asarray(c.point, dtype=float) - stop))
    if abs(dist - radius) > CONTACT_TOL:
        return (
            f"the contact point {_vec(c.point)} lies {_mm(dist)} from the probe centre at the stop; the probe "
            f"radius is {_mm(radius)} (tolerance {_mm(CONTACT_TOL)})"
        )
    return None


def _duration(res: P.Result, expected_s: float, max_s: float, max_speed: float) -> str | None:
    """Step 6: no longer than the deadline allowed, no faster than the robot can move."""
    d = float(res.duration_s)
    if d > max_s:
        return f"duration_s {d:.4g} s is beyond the {max_s:.1f} s the move was allowed (expected {expected_s:.1f} s)"
    fastest = max(float(res.travelled) - PATH_TOL, 0.0) / max_speed
    if d < fastest:
        return (
            f"duration_s {d:.4g} s is too short to travel {float(res.travelled):.4f} m at the robot's max_speed "
            f"{max_speed:g} m/s ({fastest:.4g} s)"
        )
    return None


def check_result(
    res: P.Result,
    move: GuardedMove,
    probe: Probe,
    limits: P.Limits,
    *,
    start: np.ndarray | None,
    expected_s: float,
    max_s: float,
) -> str | None:
    """None when ``res`` (a contact or a miss) is possible for ``move``, else the first violation
    as one line naming the value and the bound.

    move : the move sent (its waypoints, speeds, retract); probe : the task's (radius m);
    limits : the robot's, from its welcome (envelope, table, max_speed); start : (3,) m, where
    the probe was when the move was sent (the transit's start), None when unknown;
    expected_s : s, the move's expected duration (transit, path, retract, overhead);
    max_s : s, the longest the engine let the move run before its deadline."""
    why = _finite(res)
    if why:
        return why
    stop = np.asarray(res.stop_position, dtype=float)
    return (
        _in_envelope(stop, limits, probe.radius)
        or _on_path(stop, move, start)
        or _travelled(res, stop, move)
        or _contact(res, stop, probe.radius)
        or _duration(res, expected_s, max_s, limits.max_speed)
    )
