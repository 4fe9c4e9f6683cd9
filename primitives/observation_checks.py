"""Checks on what a backend reported, before the filter lets it touch the belief.

A real robot, a remote link or a buggy backend can report a NaN, a zero-length normal, a
contact point nowhere near the probe or the object, or a stop position off the path it was
told to follow. Any of these, folded into the particle weights, would corrupt the belief (a
NaN weight, or every particle ruled out and the belief redrawn for nothing). The inference
scheme calls ``check_observation`` first; a refused observation leaves the belief unchanged,
and the reason goes to the update's diagnostics and the run log.

What is checked (tolerances in the docstring of ``check_observation``):

* every number is finite: stop, travelled, exec_time, and on contact the point and normal;
* ``travelled`` lies in [0, length of the move] and ``stop`` lies on the move's polyline, at
  the place ``travelled`` says (the likelihood's free path is built from both);
* on contact: a point and a normal are given, the normal is not of zero length (it is
  rescaled to unit length when it is merely not unit, noted), the point lies within the probe
  radius of the stop (the probe centre), and within the object's reach for SOME pose the
  configuration space allows (beyond that, no pose of the belief's support explains it;
  the filter's recovery would redraw the belief over the same space for nothing).

A contact that the current particles cannot explain but some pose in the space can is NOT
refused: that is the filter's recovery case (the belief was wrong, not the observation).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation
from actsense.primitives.spaces import ConfigurationSpace


@dataclass(frozen=True)
class ObservationCheck:
    """The outcome: the observation to use (normal made unit), or why it is refused.

    observation : the (cleaned) observation, or the one given when refused
    refused     : a one-line reason, None when the observation is accepted
    notes       : what was changed on an accepted observation (for the log)
    """

    observation: Observation
    refused: str | None = None
    notes: list[str] = field(default_factory=list)


def _vector(v, name: str) -> tuple[np.ndarray | None, str | None]:
    if v is None:
        return None, f"no {name} given"
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return None, f"the {name} is not a vector of numbers"
    if a.shape != (3,):
        return None, f"the {name} has shape {a.shape}, not (3,)"
    if not np.all(np.isfinite(a)):
        return None, f"the {name} {a.tolist()} is not finite"
    return a, None


def _scalar(v, name: str) -> tuple[float | None, str | None]:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None, f"{name} is not a number"
    if not np.isfinite(x):
        return None, f"{name} is {x}"
    return x, None


def distance_to_polyline(points: np.ndarray, waypoints: np.ndarray) -> np.ndarray:
    """(M,) distance of each of (M, 3) points to the polyline through (K, 3) waypoints."""
    p = np.atleast_2d(points)[:, None, :]  # (M, 1, 3)
    a, b = waypoints[:-1][None], waypoints[1:][None]  # (1, K-1, 3)
    ab = b - a
    den = np.einsum("...i,...i", ab, ab)
    t = np.clip(np.einsum("...i,...i", p - a, ab) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    return np.min(np.linalg.norm(a + t[..., None] * ab - p, axis=-1), axis=1)


def position_box(space: ConfigurationSpace) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) of the object origin over every pose the space allows (world, m)."""
    ends = space.full_poses(np.stack([np.asarray(space.low, float), np.asarray(space.high, float)]))[:, :3]
    return ends.min(axis=0), ends.max(axis=0)


def check_observation(
    move: GuardedMove,
    obs: Observation,
    space: ConfigurationSpace,
    reach: float,
    probe_radius: float,
    sigma_p: float,
    sigmas: float = 5.0,
    stop_tolerance: float = 0.002,
) -> ObservationCheck:
    """Accept, clean or refuse one observation of ``move``.

    reach          : m, the object's bounding radius about its origin (every surface point
                     of the object lies within it)
    probe_radius   : m; sigma_p : m, the measurement model's contact point noise
    sigmas         : how many sigma_p a contact point may lie beyond what geometry allows
    stop_tolerance : m, how far the stop may lie off the move's path (and off the point
                     ``travelled`` designates), e.g. a force probe's overshoot; a stop past
                     the move's end by more than this is refused too
    """

    def refuse(reason: str) -> ObservationCheck:
        return ObservationCheck(obs, f"observation refused: {reason}")

    w = np.asarray(move.waypoints, dtype=float)
    stop, why = _vector(obs.stop, "stop position")
    if why:
        return refuse(why)
    for name in ("travelled", "exec_time"):
        value, why = _scalar(getattr(obs, name), name)
        if why:
            return refuse(why)
        if value < 0:
            return refuse(f"{name} is negative ({value:g})")
    length = float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1)))
    if obs.travelled > length + stop_tolerance:
        return refuse(f"travelled {obs.travelled:.4f} m along a move {length:.4f} m long")
    off = float(distance_to_polyline(stop, w)[0])
    if off > stop_tolerance:
        return refuse(
            f"the stop position {np.round(stop, 4).tolist()} lies {off * 1000:.1f} mm off the move "
            f"'{move.label}' (tolerance {stop_tolerance * 1000:.1f} mm)"
        )
    if obs.contact:
        there = move.point_at(float(obs.travelled))
        gap = float(np.linalg.norm(there - stop))
        if gap > stop_tolerance:
            return refuse(
                f"travelled {obs.travelled:.4f} m puts the probe {gap * 1000:.1f} mm from the reported stop position"
            )
    if not obs.contact:
        return ObservationCheck(obs)

    point, why = _vector(obs.point, "contact point")
    if why:
        return refuse(why)
    normal, why = _vector(obs.normal, "contact normal")
    if why:
        return refuse(why)
    norm = float(np.linalg.norm(normal))
    if norm < 1e-6:
        return refuse(f"the contact normal has zero length ({norm:.2g})")
    slack = sigmas * sigma_p
    dist = float(np.linalg.norm(point - stop))
    if dist > probe_radius + slack:
        return refuse(
            f"the contact point lies {dist * 1000:.1f} mm from the probe centre at the stop; the probe "
            f"radius is {probe_radius * 1000:.1f} mm (+ {sigmas:g} sigma_p = {slack * 1000:.1f} mm)"
        )
    lo, hi = position_box(space)
    away = float(np.linalg.norm(np.maximum(np.maximum(lo - point, point - hi), 0.0)))
    if away > reach + slack:
        return refuse(
            f"the contact point {np.round(point, 4).tolist()} lies {away - reach:.3f} m beyond the "
            f"object's reach at every pose the space allows ({sigmas:g} sigma_p = {slack * 1000:.1f} mm "
            "of noise permitted)"
        )
    notes = []
    if abs(norm - 1.0) > 1e-6:
        notes.append(f"contact normal of length {norm:.4g} rescaled to unit length")
        obs = dataclasses.replace(obs, normal=normal / norm)
    return ObservationCheck(obs, None, notes)


#: this many refused observations in a row end the run (the backend looks broken)
MAX_REFUSED_IN_A_ROW = 3


def motion_time(move: GuardedMove, obs: Observation, probe) -> float:
    """The time the motion took (s): the backend's ``exec_time``, or the move's own duration when
    that is not a finite non-negative number (a run clock must never become NaN)."""
    try:
        t = float(obs.exec_time)
    except (TypeError, ValueError):
        t = float("nan")
    return t if np.isfinite(t) and t >= 0 else move.duration(probe)


def rest_position(move: GuardedMove, obs: Observation) -> np.ndarray:
    """(3,) where the probe waits after ``move``: as ``move.rest_position`` from the reported stop,
    or from the move's end when ``travelled`` is not a finite number."""
    try:
        travelled = float(obs.travelled)
    except (TypeError, ValueError):
        travelled = float("nan")
    if obs.contact and np.isfinite(travelled):
        return move.rest_position(travelled)
    return move.rest_position(None)
