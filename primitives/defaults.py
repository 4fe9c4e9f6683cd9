"""Defaults shared by the primitives and the engine's checks (no numpy: `actsense validate`
imports this without the numerical stack)."""
from __future__ import annotations

#: grid step per DOF (m, rad) for Eq. 1's complexity and the histogram entropy, when a space gives none
DEFAULT_RESOLUTION = {"x": 0.005, "y": 0.005, "z": 0.005, "roll": 0.05, "pitch": 0.05, "yaw": 0.05}
