"""The complexity of a configuration space (Eq. 1) and the grid steps it is counted on.

No numpy here: the engine's checks (`actsense validate`) use it without the numerical stack.
"""

from __future__ import annotations

import math
from typing import Iterable

#: grid step per DOF (m, rad) for Eq. 1's complexity and the histogram entropy, when a space gives none
DEFAULT_RESOLUTION = {"x": 0.005, "y": 0.005, "z": 0.005, "roll": 0.05, "pitch": 0.05, "yaw": 0.05}


def complexity(spans: Iterable[float], steps: Iterable[float]) -> float:
    """Eq. 1: N = prod(range_i / res_i), the number of grid cells of the space."""
    return float(math.prod(float(r) / float(s) for r, s in zip(spans, steps)))
