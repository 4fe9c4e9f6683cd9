"""When a move or an observation is the one a run log holds: one tolerance for resume and replay.

Logged moves and observations are full precision (JSON floats round-trip exactly), so a move the
engine regenerates from the same seed agrees with its record to ~1e-15 m; the tolerance leaves
room for the arithmetic of a selector that recomputes it, and is far below any physical step.
"""

from __future__ import annotations

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation

MOVE_TOL = 2e-6  # m


def same_move(a: GuardedMove, b: GuardedMove) -> bool:
    """The same waypoints (world m) within MOVE_TOL."""
    return a.waypoints.shape == b.waypoints.shape and bool(np.allclose(a.waypoints, b.waypoints, atol=MOVE_TOL))


def same_observation(a: Observation, b: Observation) -> bool:
    """The same contact flag, stop, and (on contact) point and normal within MOVE_TOL."""
    if a.contact != b.contact or not np.allclose(a.stop, b.stop, atol=MOVE_TOL):
        return False
    if a.contact:
        return bool(np.allclose(a.point, b.point, atol=MOVE_TOL) and np.allclose(a.normal, b.normal, atol=MOVE_TOL))
    return True
