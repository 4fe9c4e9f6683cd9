"""Configuration spaces: a subset of the pose DOFs {x, y, z, roll, pitch, yaw} with ranges,
and optionally the discrete resting face.

The DOFs left out are fixed by the scene (an object resting on the table: z, roll and pitch
known), or carried from an earlier subtask's estimate (``carrying``; primitives/transfer.py's
``carry`` mode), with the spread of that estimate. Complexity follows the paper's Eq. 1, N = prod(range_i / res_i); the face counts its
number of values.

The face DOF (``face``, last in a space's DOFs) takes the numbers of the part's stable poses
kept (1-based, numbered as ``rest: {stable: n}`` numbers them). A particle (x, y, yaw, f)
stands for the pose Trans(x, y, z0) Rz(yaw) S_f, S_f the stable transform of face f (the
mesh set down on z = 0 with its centre of mass over the origin); ``full_poses`` turns it into
the [x, y, z, roll, pitch, yaw] vector every kernel takes, so nothing downstream changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from actsense.primitives.complexity import DEFAULT_RESOLUTION, complexity
from actsense.primitives.errors import ActsenseError
from actsense.primitives.transforms import rotation_matrices, rpy_from_matrices, wrap_angle

DOF_NAMES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
ANGULAR: frozenset[str] = frozenset({"roll", "pitch", "yaw"})
#: the discrete resting-face DOF; always last in a space's DOFs
FACE = "face"
#: the DOFs a face sets (they come from the stable pose, never from the space)
FACE_SETS: frozenset[str] = frozenset({"z", "roll", "pitch"})


@dataclass(frozen=True)
class Faces:
    """The values of the face DOF: the stable poses kept, with their prior.

    numbers    : (K,) int, the stable poses' numbers (1-based, increasing)
    prior      : (K,) float, the probability of each, summing to 1
    transforms : (K, 4, 4) object frame -> the part resting on that face on z = 0, its centre
                 of mass over the origin
    groups     : (K,) int, faces touch cannot tell apart (the part's symmetry maps one onto the
                 other) share a label; default every face its own (its number)
    """

    numbers: np.ndarray
    prior: np.ndarray
    transforms: np.ndarray
    groups: np.ndarray | None = None

    def __post_init__(self) -> None:
        numbers = np.asarray(self.numbers, dtype=np.int64).reshape(-1)
        prior = np.asarray(self.prior, dtype=float).reshape(-1)
        tf = np.asarray(self.transforms, dtype=float).reshape(-1, 4, 4)
        if numbers.size == 0 or prior.shape != numbers.shape or len(tf) != numbers.size:
            raise ActsenseError("faces: one prior and one transform per face number")
        if np.any(np.diff(numbers) <= 0) or numbers[0] < 1:
            raise ActsenseError("faces: face numbers must be increasing and start at 1 or more")
        if np.any(prior < 0) or not prior.sum() > 0:
            raise ActsenseError("faces: the prior needs non-negative weights with a positive sum")
        object.__setattr__(self, "numbers", numbers)
        object.__setattr__(self, "prior", prior / prior.sum())
        object.__setattr__(self, "transforms", tf)
        groups = numbers if self.groups is None else np.asarray(self.groups, dtype=np.int64).reshape(-1)
        if groups.shape != numbers.shape:
            raise ActsenseError("faces: one group label per face number")
        object.__setattr__(self, "groups", groups)

    def group_of(self, number: int) -> int:
        """The group label of a face number."""
        return int(self.groups[int(self.index(np.array([number]))[0])])

    def index(self, values: np.ndarray) -> np.ndarray:
        """(N,) face values -> (N,) positions in ``numbers`` (the nearest number)."""
        v = np.asarray(values, dtype=float).reshape(-1)
        return np.abs(v[:, None] - self.numbers[None, :]).argmin(axis=1)


@dataclass(frozen=True)
class ConfigurationSpace:
    """Ranges over a subset of the pose DOFs; the others take ``fixed`` values.

    dofs       : names, in the canonical order of DOF_NAMES
    low, high  : (D,) float, metres or radians
    fixed      : value of every DOF not in ``dofs`` (the scene's resting pose); z is the
                 table height the faces rest on
    resolution : (D,) float, the grid step of Eq. 1 (and of histogram entropies); 1 for the face
    faces      : the face DOF's values, when ``face`` is one of ``dofs`` (its low and high
                 are the smallest and largest number -+ 0.5)
    spread     : std (m, rad) of the fixed DOFs whose value is an earlier estimate, not the
                 scene's (``carrying``); a fixed DOF not in it is known exactly
    """

    name: str
    dofs: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray
    fixed: dict[str, float] = field(default_factory=dict)
    resolution: np.ndarray | None = None
    faces: Faces | None = None
    spread: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        order = [d for d in (*DOF_NAMES, FACE) if d in self.dofs]
        if list(self.dofs) != order:
            raise ActsenseError(f"space {self.name}: DOFs must be a subset of {(*DOF_NAMES, FACE)} in that order")
        if (FACE in self.dofs) != (self.faces is not None):
            raise ActsenseError(f"space {self.name}: the face DOF and its faces come together")
        if FACE in self.dofs and FACE_SETS & set(self.dofs):
            raise ActsenseError(f"space {self.name}: with a face DOF, z, roll and pitch come from the face")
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
            res = np.array([DEFAULT_RESOLUTION.get(d, 1.0) for d in self.dofs])
        res = np.asarray(res, dtype=float)
        if self.faces is not None:
            res = res.copy()
            res[-1] = 1.0
        object.__setattr__(self, "resolution", res)
        fixed = {d: float(self.fixed.get(d, 0.0)) for d in DOF_NAMES if d not in self.dofs}
        object.__setattr__(self, "fixed", fixed)
        spread = {d: float(v) for d, v in self.spread.items()}
        if not set(spread) <= set(fixed) or any(not v >= 0.0 for v in spread.values()):
            raise ActsenseError(f"space {self.name}: a spread needs a fixed DOF and a std >= 0")
        object.__setattr__(self, "spread", spread)

    def carrying(self, values: dict[str, float], spread: dict[str, float]) -> ConfigurationSpace:
        """This space with the fixed DOFs in ``values`` set to an earlier estimate, its std
        ``spread`` (every key of ``values``); the space's own fixed values stay for the others."""
        if set(values) & set(self.dofs):
            raise ActsenseError(f"space {self.name}: only a DOF left out of the space can be carried")
        fixed = {**self.fixed, **{d: float(v) for d, v in values.items()}}
        kept = {d: v for d, v in self.spread.items() if d not in values}
        return replace(self, fixed=fixed, spread={**kept, **{d: float(spread[d]) for d in values}})

    @property
    def dim(self) -> int:
        return len(self.dofs)

    @property
    def has_face(self) -> bool:
        return self.faces is not None

    @property
    def tilts(self) -> bool:
        """True when this space's poses can have roll or pitch: it has those DOFs or a face DOF
        (each face rests the part on another side), or fixes one of them away from 0."""
        return (
            "roll" in self.dofs
            or "pitch" in self.dofs
            or self.faces is not None
            or any(self.fixed.get(d, 0.0) != 0.0 for d in ("roll", "pitch"))
        )

    @property
    def angular_mask(self) -> np.ndarray:
        """(D,) bool, True for angular DOFs."""
        return np.array([d in ANGULAR for d in self.dofs])

    @property
    def discrete_mask(self) -> np.ndarray:
        """(D,) bool, True for the face: no noise, jitter or mean ever moves it."""
        return np.array([d == FACE for d in self.dofs])

    @property
    def periodic_mask(self) -> np.ndarray:
        """(D,) bool, angular DOFs whose range spans the full circle."""
        return self.angular_mask & (self.high - self.low >= 2.0 * np.pi - 1e-6)

    def complexity(self) -> float:
        """Eq. 1: N = prod(range_i / res_i); the face counts its number of values."""
        if self.faces is None:
            return complexity(self.high - self.low, self.resolution)
        return complexity(self.high[:-1] - self.low[:-1], self.resolution[:-1]) * len(self.faces.numbers)

    def sample_uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n particles drawn uniformly over the ranges -> (n, D); the face by its prior."""
        out = rng.uniform(self.low, self.high, size=(n, self.dim))
        if self.faces is not None:
            out[:, -1] = self.faces.numbers[rng.choice(len(self.faces.numbers), size=n, p=self.faces.prior)]
        return out

    def clip(self, particles: np.ndarray) -> np.ndarray:
        """Keep particles inside the space: wrap periodic angles, clip the other DOFs, the face
        onto its nearest value (without a face DOF in one compiled pass when the compiled
        kernels are on, bit for bit ``clip_numpy``)."""
        if self.faces is None and particles.ndim == 2 and particles.shape[1] == self.dim:
            from actsense.primitives.geometry import compiled  # numba, loaded on first use

            if compiled.enabled():
                return compiled.clip_space(particles, self.low, self.high, self.periodic_mask)
        return self.clip_numpy(particles)

    def jitter(self, particles: np.ndarray, noise: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """``clip(particles + noise * scale)``: (N, D) particles moved by (N, D) noise times
        (D,) scales and kept inside the space (without a face DOF in one compiled pass, no
        temporaries, bit for bit the numpy expression)."""
        if self.faces is None and particles.ndim == 2 and particles.shape[1] == self.dim:
            from actsense.primitives.geometry import compiled

            if compiled.enabled():
                return compiled.jitter_clip(particles, noise, scale, self.low, self.high, self.periodic_mask)
        return self.clip_numpy(particles + noise * scale)

    def clip_numpy(self, particles: np.ndarray) -> np.ndarray:
        """``clip`` in numpy (the compiled pass's reference)."""
        out = np.clip(particles, self.low, self.high)
        per = self.periodic_mask
        if per.any():
            out[:, per] = self.low[per] + (particles[:, per] - self.low[per]) % (2.0 * np.pi)
        if self.faces is not None:
            out[:, -1] = self.faces.numbers[self.faces.index(particles[:, -1])]
        return out

    def full_poses(self, particles: np.ndarray) -> np.ndarray:
        """(N, D) particles -> (N, 6) poses [x, y, z, roll, pitch, yaw], fixed DOFs filled in.

        With a face DOF: Trans(x, y, z0) Rz(yaw) S_f, vectorised over the particles.
        """
        n = particles.shape[0]
        if self.faces is None and tuple(self.dofs) == DOF_NAMES:
            return np.array(particles, dtype=float, order="C")  # the poses themselves: one copy
        poses = np.empty((n, 6))
        for i, name in enumerate(DOF_NAMES):
            if name in self.dofs:
                poses[:, i] = particles[:, self.dofs.index(name)]
            else:
                poses[:, i] = self.fixed[name]
        if self.faces is None:
            return poses
        tf = self.faces.transforms[self.faces.index(particles[:, -1])]  # (N, 4, 4)
        turn = rotation_matrices(np.column_stack([np.zeros((n, 2)), poses[:, 5]]))  # Rz(yaw)
        rot = np.matmul(turn, tf[:, :3, :3])
        poses[:, :3] += np.einsum("nij,nj->ni", turn, tf[:, :3, 3])
        poses[:, 3:] = rpy_from_matrices(rot)
        return poses

    def from_full_poses(self, poses: np.ndarray) -> np.ndarray:
        """(N, 6) poses -> (N, D) particles over this space's DOFs (others dropped).

        With a face DOF: the face whose up direction (in the object frame) is nearest the pose's,
        then the yaw and the x, y of Trans(x, y, z0) Rz(yaw) S_f.
        """
        poses = np.asarray(poses, dtype=float)
        if self.faces is None:
            idx = [DOF_NAMES.index(d) for d in self.dofs]
            return np.array(poses[:, idx], dtype=float)
        rot = rotation_matrices(poses[:, 3:6])
        face_rot = self.faces.transforms[:, :3, :3]
        up = rot[:, 2, :]  # the world's up in the object frame: row 3 of R
        k = np.linalg.norm(up[:, None, :] - face_rot[None, :, 2, :], axis=2).argmin(axis=1)
        tf = self.faces.transforms[k]
        turn = np.matmul(rot, np.transpose(tf[:, :3, :3], (0, 2, 1)))  # Rz(yaw) = R S_f^-1
        yaw = np.arctan2(turn[:, 1, 0], turn[:, 0, 0])
        xy = poses[:, :2] - np.einsum("nij,nj->ni", turn, tf[:, :3, 3])[:, :2]
        values = {"x": xy[:, 0], "y": xy[:, 1], "yaw": yaw, FACE: self.faces.numbers[k].astype(float)}
        out = np.column_stack([values[d] for d in self.dofs])
        return self.clip(out) if self.periodic_mask.any() else out

    def difference(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """a - b per DOF, angles wrapped into [-pi, pi). a, b : (..., D)."""
        d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        ang = self.angular_mask
        if ang.any():
            d[..., ang] = wrap_angle(d[..., ang])
        return d

    def as_dict(self, vector: np.ndarray) -> dict[str, float]:
        """(D,) -> {dof: value} over this space's DOFs (the face as its int number)."""
        return {d: int(round(float(v))) if d == FACE else float(v) for d, v in zip(self.dofs, vector)}
