"""Configuration spaces: a subset of the pose DOFs {x, y, z, roll, pitch, yaw} with ranges.

The DOFs left out are fixed by the scene (an object resting on the table: z, roll and pitch
known). Complexity follows the paper's Eq. 1, N = prod(range_i / res_i).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from actsense.primitives.complexity import DEFAULT_RESOLUTION, complexity
from actsense.primitives.errors import ActsenseError
from actsense.primitives.transforms import wrap_angle

DOF_NAMES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
ANGULAR: frozenset[str] = frozenset({"roll", "pitch", "yaw"})


@dataclass(frozen=True)
class ConfigurationSpace:
    """Ranges over a subset of the pose DOFs; the others take ``fixed`` values.

    dofs       : names, in the canonical order of DOF_NAMES
    low, high  : (D,) float, metres or radians
    fixed      : value of every DOF not in ``dofs`` (the scene's resting pose)
    resolution : (D,) float, the grid step of Eq. 1 (and of histogram entropies)
    """

    name: str
    dofs: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray
    fixed: dict[str, float] = field(default_factory=dict)
    resolution: np.ndarray | None = None

    def __post_init__(self) -> None:
        order = [d for d in DOF_NAMES if d in self.dofs]
        if list(self.dofs) != order:
            raise ActsenseError(f"space {self.name}: DOFs must be a subset of {DOF_NAMES} in that order")
        low = np.asarray(self.low, dtype=float)
        high = np.asarray(self.high, dtype=float)
        if low.shape != (len(self.dofs),) or high.shape != low.shape:
            raise ActsenseError(f"space {self.name}: one range per DOF")
        if not np.all(high > low):
            raise ActsenseError(f"space {self.name}: every range needs low < high")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        res = self.resolution
        if res is None:
            res = np.array([DEFAULT_RESOLUTION[d] for d in self.dofs])
        object.__setattr__(self, "resolution", np.asarray(res, dtype=float))
        fixed = {d: float(self.fixed.get(d, 0.0)) for d in DOF_NAMES if d not in self.dofs}
        object.__setattr__(self, "fixed", fixed)

    @property
    def dim(self) -> int:
        return len(self.dofs)

    @property
    def angular_mask(self) -> np.ndarray:
        """(D,) bool, True for angular DOFs."""
        return np.array([d in ANGULAR for d in self.dofs])

    @property
    def periodic_mask(self) -> np.ndarray:
        """(D,) bool, angular DOFs whose range spans the full circle."""
        return self.angular_mask & (self.high - self.low >= 2.0 * np.pi - 1e-6)

    def complexity(self) -> float:
        """Eq. 1: N = prod(range_i / res_i)."""
        return complexity(self.high - self.low, self.resolution)

    def sample_uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n particles drawn uniformly over the ranges -> (n, D)."""
        return rng.uniform(self.low, self.high, size=(n, self.dim))

    def clip(self, particles: np.ndarray) -> np.ndarray:
        """Keep particles inside the space: wrap periodic angles, clip the other DOFs."""
        out = np.clip(particles, self.low, self.high)
        per = self.periodic_mask
        if per.any():
            out[:, per] = self.low[per] + (particles[:, per] - self.low[per]) % (2.0 * np.pi)
        return out

    def full_poses(self, particles: np.ndarray) -> np.ndarray:
        """(N, D) particles -> (N, 6) poses [x, y, z, roll, pitch, yaw], fixed DOFs filled in."""
        n = particles.shape[0]
        poses = np.empty((n, 6))
        for i, name in enumerate(DOF_NAMES):
            if name in self.dofs:
                poses[:, i] = particles[:, self.dofs.index(name)]
            else:
                poses[:, i] = self.fixed[name]
        return poses

    def from_full_poses(self, poses: np.ndarray) -> np.ndarray:
        """(N, 6) poses -> (N, D) particles over this space's DOFs (others dropped)."""
        idx = [DOF_NAMES.index(d) for d in self.dofs]
        return np.array(poses[:, idx], dtype=float)

    def difference(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """a - b per DOF, angles wrapped into [-pi, pi). a, b : (..., D)."""
        d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        ang = self.angular_mask
        if ang.any():
            d[..., ang] = wrap_angle(d[..., ang])
        return d

    def as_dict(self, vector: np.ndarray) -> dict[str, float]:
        """(D,) -> {dof: value} over this space's DOFs."""
        return {d: float(v) for d, v in zip(self.dofs, vector)}
