"""The information space: a weighted particle set over a configuration space.

Weights are kept as log-weights and normalised by subtracting the max (NaN is -inf), so a
belief never holds a NaN weight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actsense.primitives.logsumexp import logsumexp
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transforms import ObjectFrames, frames_to_world, object_frames, wrap_angle


def normalize_log_weights(log_w: np.ndarray) -> np.ndarray:
    """Log-weights with NaN as -inf, shifted so that they log-sum to 0.

    All -inf (every particle ruled out) gives uniform weights; callers that care detect that
    case before normalising (see ParticleFilter's recovery).
    """
    lw = np.where(np.isnan(log_w), -np.inf, np.asarray(log_w, dtype=float))
    if not np.isfinite(lw).any():
        return np.full(lw.shape, -np.log(lw.size))
    return lw - logsumexp(lw)


def weighted_sum(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """sum_n w_n x_n over particles: w (N,), x (N, D) -> (D,).

    numpy's pairwise summation, not a BLAS dot product: a threaded BLAS splits the sum over N
    differently with the thread count, which changes the last bits of an estimate, and with
    them a run, between processes; the same seed must give the same run in any process.
    One compiled pass without the (N, D) product for float64 arrays with x C-contiguous and
    D >= 2 (bit for bit ``weighted_sum_numpy``: numpy adds the rows in turn; one column it sums
    pairwise, which stays numpy's; ``geometry.compiled.weighted_sum``).
    """
    if (
        isinstance(w, np.ndarray)
        and isinstance(x, np.ndarray)
        and w.dtype == np.float64
        and x.dtype == np.float64
        and w.ndim == 1
        and x.ndim == 2
        and x.shape[0] == w.shape[0] > 0
        and x.shape[1] >= 2
        and x.flags.c_contiguous
        and compiled_kernels_on()
    ):
        from actsense.primitives.geometry import compiled

        return compiled.weighted_sum(w, x)
    return weighted_sum_numpy(w, x)


def weighted_sum_numpy(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``weighted_sum`` in numpy (the compiled pass's reference)."""
    return (w[:, None] * x).sum(axis=0)


def compiled_kernels_on() -> bool:
    """True when the compiled kernels are on (``geometry.compiled``'s switch), for the passes
    that have a numpy reference; imported on first use (the geometry package imports trimesh)."""
    from actsense.primitives.geometry import compiled

    return compiled.enabled()


def _equal_weights_normalized(c: float, n: int) -> bool:
    """True when ``normalize_log_weights`` leaves n log-weights all equal to c as they are:
    ``logsumexp``'s arithmetic on them (the maximum c, n maxima, no other term), on arrays of
    the shapes it uses, gives exactly 0."""
    a_max = np.full(1, c)
    lse = np.log1p(np.zeros(1)) + np.log(np.full(1, float(n))) + a_max
    return bool(np.isfinite(c)) and bool(lse[0] == 0.0)


#: what ``ParticleBelief`` keeps that depends on its particles alone (``reweighted`` carries it)
_OF_PARTICLES = frozenset({"poses", "frames", "target_points"})


@dataclass
class ParticleBelief:
    """P(X_t | a_0:t, z_0:t) as particles.

    particles : (N, D) float, values over ``space.dofs`` (metres, radians)
    log_w     : (N,) float, normalised log-weights
    """

    space: ConfigurationSpace
    particles: np.ndarray
    log_w: np.ndarray

    # A belief is a value: its arrays are never changed in place (an update makes a new belief),
    # so what is derived from them (weights, estimate, poses, target points, entropy) is computed
    # once per belief and kept in ``_derived``; assigning a field drops it. Kept arrays are handed
    # out read-only, so a caller that writes into one fails instead of changing the next caller's.
    def __setattr__(self, name: str, value) -> None:
        self.__dict__.pop("_derived", None)
        object.__setattr__(self, name, value)

    def __getstate__(self) -> dict:
        """Pickled without what is derived (recomputed on the other side when asked for)."""
        state = self.__dict__.copy()
        state.pop("_derived", None)
        return state

    def _kept(self, key, compute):
        """``compute()`` once per belief under ``key``; arrays come back read-only."""
        derived = self.__dict__.setdefault("_derived", {})
        if key not in derived:
            value = compute()
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            derived[key] = value
        return derived[key]

    @classmethod
    def uniform(cls, space: ConfigurationSpace, n: int, rng: np.random.Generator) -> "ParticleBelief":
        """n particles drawn uniformly over the space, equal weights (Algorithm 2's chi_0)."""
        return cls.equally_weighted(space, space.sample_uniform(n, rng))

    @classmethod
    def equally_weighted(cls, space: ConfigurationSpace, particles: np.ndarray) -> "ParticleBelief":
        """The particles at weight 1 / N each (log-weights -log N), as ``cls(space, particles,
        np.full(N, -np.log(N)))`` makes them, without its normalising pass where that pass
        would leave them as they are: the log-sum-exp of N equal values c is
        (log1p(0) + log N) + c, and when that is 0 (``_equal_weights_normalized``) the
        normalised log-weights are c again, to the bit."""
        particles = np.asarray(particles, dtype=float)
        n = particles.shape[0]
        log_w = np.full(n, -np.log(n))
        if n == 0 or not _equal_weights_normalized(log_w[0], n):
            return cls(space, particles, log_w)
        out = cls.__new__(cls)
        out.space, out.particles, out.log_w = space, particles, log_w
        out.__dict__["_derived"] = {"equal_weights": True}
        return out

    def moved(self, particles: np.ndarray) -> "ParticleBelief":
        """Other particles under these weights (a prediction moves the particles, not their
        weights); equal weights stay known as such (``equally_weighted``)."""
        if self.__dict__.get("_derived", {}).get("equal_weights"):
            return ParticleBelief.equally_weighted(self.space, particles)
        return ParticleBelief(self.space, particles, self.log_w)

    def __post_init__(self) -> None:
        self.particles = np.asarray(self.particles, dtype=float)
        self.log_w = normalize_log_weights(self.log_w)

    @property
    def n(self) -> int:
        return self.particles.shape[0]

    @property
    def weights(self) -> np.ndarray:
        """(N,) normalised weights, summing to 1 (read-only)."""
        return self._kept("weights", self._weights)

    def _weights(self) -> np.ndarray:
        w = np.exp(self.log_w)
        return w / w.sum()

    def ess(self) -> float:
        """Effective sample size 1 / sum(w^2), in [1, N]."""
        w = self.weights
        return float(1.0 / np.sum(w * w))

    def poses(self) -> np.ndarray:
        """(N, 6) full poses, fixed DOFs filled in (read-only)."""
        return self._kept("poses", lambda: self.space.full_poses(self.particles))

    def frames(self) -> ObjectFrames:
        """The object frames of the full poses (``transforms.ObjectFrames``: the rotations or
        the yaws' cosines and sines, once per set of particles)."""
        return self._kept("frames", lambda: object_frames(self.poses()))

    def reweighted(self, log_w: np.ndarray) -> "ParticleBelief":
        """The same particles under new log-weights; what depends on the particles alone (full
        poses, frames, target points) carries over instead of being computed again."""
        out = ParticleBelief(self.space, self.particles, log_w)
        derived = self.__dict__.get("_derived", {})
        carried = {k: v for k, v in derived.items() if (k if isinstance(k, str) else k[0]) in _OF_PARTICLES}
        if carried:
            out.__dict__["_derived"] = carried
        return out

    def face_probabilities(self) -> dict[int, float]:
        """{face number: probability mass} over the face DOF's values ({} without one)."""
        faces = self.space.faces
        if faces is None:
            return {}
        mass = np.bincount(faces.index(self.particles[:, -1]), weights=self.weights, minlength=len(faces.numbers))
        return {int(n): float(m) for n, m in zip(faces.numbers, mass)}

    def face_estimate(self) -> tuple[int, float]:
        """(face, mass) with a face DOF: the group of faces alike to touch with most weight, its
        face of most weight (the weighted mode), and the group's mass. (0, 1.0) without one."""
        faces = self.space.faces
        if faces is None:
            return 0, 1.0
        mass = np.bincount(faces.index(self.particles[:, -1]), weights=self.weights, minlength=len(faces.numbers))
        labels, inverse = np.unique(faces.groups, return_inverse=True)
        group_mass = np.bincount(inverse, weights=mass, minlength=len(labels))
        best = int(np.argmax(group_mass))
        in_group = inverse == best
        face = int(faces.numbers[np.flatnonzero(in_group)[int(np.argmax(mass[in_group]))]])
        return face, float(group_mass[best])

    def estimate(self) -> np.ndarray:
        """(D,) weighted mean; angular DOFs by circular mean. With a face DOF: the face estimate
        (``face_estimate``), and the other DOFs' means over the particles on that face."""
        return self._kept("estimate", self._estimate).copy()

    def _estimate(self) -> np.ndarray:
        w = self.weights
        parts = self.particles
        if self.space.faces is not None:
            face, _ = self.face_estimate()
            on = parts[:, -1] == face
            w = np.where(on, w, 0.0)
            w = w / w.sum()
        est = weighted_sum(w, parts)
        if self.space.faces is not None:
            est[-1] = face
        ang = self.space.angular_mask
        if ang.any():
            a = parts[:, ang]
            est[ang] = np.arctan2(weighted_sum(w, np.sin(a)), weighted_sum(w, np.cos(a)))
            # keep a non-periodic angle range's estimate inside its range
            lo, hi = self.space.low[ang], self.space.high[ang]
            est[ang] = np.where((est[ang] < lo) | (est[ang] > hi), weighted_sum(w, a), est[ang])
        return est

    def estimate_pose(self) -> np.ndarray:
        """(6,) full pose of the estimate."""
        return self.space.full_poses(self.estimate()[None, :])[0]

    def entropy(self) -> float:
        """Differential entropy (nats) of a weighted histogram on the space's resolution.

        H = -sum_c p_c log p_c + sum_i log(res_i); cells of size ``space.resolution``.
        """
        return self._kept("entropy", self._entropy)

    def _entropy(self) -> float:
        # cell indices (D, N), one DOF per contiguous row: the min and max per DOF below are
        # contiguous reductions (over the columns of an (N, D) array they are strided and slow)
        low, res = self.space.low[:, None], self.space.resolution[:, None]
        idx = np.floor(np.subtract(self.particles.T, low, order="C") / res).astype(np.int64)
        idx -= idx.min(axis=1, keepdims=True)
        dims = idx.max(axis=1) + 1
        cells = float(np.prod(dims.astype(float)))
        if cells <= 4.0 * self.n:
            # few cells for the particles (a belief that has shrunk): count straight into the
            # cells; the masses come out in the same key order, each summed in particle order,
            # as through the unique below (to the bit), without its sort
            p = np.bincount(np.ravel_multi_index(idx, tuple(dims)), weights=self.weights)
        else:
            if cells < 2.0**62:  # one integer key per cell: a 1-D unique
                _, inverse = np.unique(np.ravel_multi_index(idx, tuple(dims)), return_inverse=True)
            else:
                _, inverse = np.unique(idx.T, axis=0, return_inverse=True)
            p = np.bincount(inverse.ravel(), weights=self.weights)
        p = p[p > 0]
        return float(-np.sum(p * np.log(p)) + np.sum(np.log(self.space.resolution)))

    def target_points(self, target: np.ndarray) -> np.ndarray:
        """(N, 3) world positions of the object-frame target point under every particle
        (read-only)."""
        target = np.asarray(target, dtype=float)
        return self._kept(
            ("target_points", target.tobytes()), lambda: frames_to_world(target[None, :], self.frames())[:, 0, :]
        )

    def _on_face(self) -> np.ndarray:
        """(N,) weights of the particles on the estimated face or one alike to it (its group),
        normalised (the weights without a face DOF)."""
        w = self.weights
        faces = self.space.faces
        if faces is None:
            return w
        face, _ = self.face_estimate()
        group = faces.groups[faces.index(self.particles[:, -1])]
        on = np.where(group == faces.group_of(face), w, 0.0)
        return on / on.sum()

    def target_estimate(self, target: np.ndarray) -> np.ndarray:
        """(3,) weighted mean of the target's world positions (with a face DOF: over the
        particles on the estimated face's group; a target on the part's symmetry axis lies at
        one point under every face of a group)."""
        return weighted_sum(self._on_face(), self.target_points(target))

    def mass_within(self, target: np.ndarray, radius: float) -> float:
        """Probability mass whose target point lies within ``radius`` (m) of the target estimate.

        The paper's stop rule (80 % within 5 mm) and the numerator of its progress metric Eq. 28.
        With a face DOF only the mass on the estimated face (or one alike to it) counts: a pose is
        localized with its face, so the rule never fires while the face is in doubt.
        """
        pts = self.target_points(target)
        if self.space.faces is not None:
            on = self._on_face()
            inside = (np.linalg.norm(pts - weighted_sum(on, pts), axis=1) <= radius) & (on > 0)
            return float(self.weights[inside].sum())
        centre = weighted_sum(self.weights, pts)
        inside = np.linalg.norm(pts - centre, axis=1) <= radius
        return float(self.weights[inside].sum())

    def copy(self) -> "ParticleBelief":
        return ParticleBelief(self.space, self.particles.copy(), self.log_w.copy())


__all__ = ["ParticleBelief", "normalize_log_weights", "wrap_angle"]
