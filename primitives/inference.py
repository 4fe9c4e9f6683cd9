"""Inference: the particle filter of Algorithm 2 with the measurement model of Section 6.

Steps, each testable alone: ``predict`` (transition noise on contact, Eq. 24),
``log_likelihood`` (Eqs. 5-17), ``resample`` (systematic, when the ESS drops), and the thin
stateful ``update`` that chains them and keeps diagnostics.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation
from actsense.primitives.belief import ParticleBelief, compiled_kernels_on, normalize_log_weights, weighted_sum_numpy
from actsense.primitives.context import RunContext
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.observation_checks import ObservationCheck, check_observation
from actsense.primitives.transforms import ObjectFrames, object_frames, to_object_frame, vectors_to_object_frame


@dataclass
class MeasurementModel:
    """Section 6's contact-detection and touch likelihoods.

    sigma_p      : m, contact point noise (Eq. 12); sigma_n : normal noise (Eq. 13)
    alpha_length : m, lambda of alpha(l) = alpha_min + (1 - alpha_min) exp(-l / lambda), the
                   probability of no contact after a penetration of l m (Eq. 6's alpha)
    alpha_min    : floor of alpha(l), the chance of sweeping straight through unnoticed
    beta         : false-contact rate (Eq. 6; the paper takes beta ~ 0)
    normal_outlier : weight of a flat outlier component in the normal likelihood,
                   P(z_n | n*) = (1 - e) N(||z_n - n*||; sigma_n) + e (unnormalised). Vertex and
                   edge contacts give normals that match no face (the paper's Fig. 5b and the
                   outliers of its Section 7.1); the outlier term bounds what one such touch
                   can cost the true pose (about -log e nats). 0 gives Eq. 13 exactly.
    friction     : Coulomb mu the normal term allows for. A force probe measures the normal as
                   the direction of the contact force, which friction tilts off the face normal
                   by up to atan mu, opposite to the sliding (between n* and the reversed motion).
                   The residual ``dn`` is then the distance to the nearest normal friction could
                   have produced (``normal_model``): "arc" (the great-circle arc from n* toward
                   the reversed motion direction, of length min(atan mu, angle(n*, -d))) or
                   "cone" (anywhere within atan mu of n*). 0 gives Eq. 13 exactly.
    """

    sigma_p: float = 0.005
    sigma_n: float = 0.1
    alpha_length: float = 0.005
    alpha_min: float = 1e-3
    beta: float = 1e-3
    normal_outlier: float = 0.01
    friction: float = 0.0
    normal_model: str = "arc"

    def normal_residual(self, z_n: np.ndarray, n_face: np.ndarray, direction: np.ndarray | None = None) -> np.ndarray:
        """(N,) ||z_n - n~||: measured unit normal z_n to the nearest normal n~ friction allows.

        z_n, n_face : (N, 3) unit vectors (object frame); direction : (N, 3) unit motion
        direction at the contact (object frame), needed by the "arc" model (None: "cone").
        """
        arc = self.friction > 0.0 and self.normal_model != "cone" and direction is not None
        if compiled_kernels_on() and (arc or self.friction <= 0.0):
            from actsense.primitives.geometry import compiled

            if not arc:
                return compiled.chord(z_n, n_face)
            return compiled.arc_residual(z_n, n_face, direction, float(np.arctan(self.friction)))
        return self.normal_residual_numpy(z_n, n_face, direction)

    def normal_residual_numpy(
        self, z_n: np.ndarray, n_face: np.ndarray, direction: np.ndarray | None = None
    ) -> np.ndarray:
        """``normal_residual`` in numpy (the compiled path's reference, bit for bit)."""
        if self.friction <= 0.0:
            return np.linalg.norm(z_n - n_face, axis=1)
        phi_max = float(np.arctan(self.friction))
        cos_zn = np.clip(np.einsum("ij,ij->i", z_n, n_face), -1.0, 1.0)
        if self.normal_model == "cone" or direction is None:
            excess = np.clip(np.arccos(cos_zn) - phi_max, 0.0, None)
            return 2.0 * np.sin(0.5 * excess)  # the chord of the angle beyond the cone
        w = -direction
        c = np.einsum("ij,ij->i", w, n_face)
        t = w - c[:, None] * n_face  # the reversed motion's part in the face's tangent plane
        st = np.linalg.norm(t, axis=1)
        safe = st > 1e-9
        u = np.where(safe[:, None], t / np.where(safe, st, 1.0)[:, None], 0.0)
        limit = np.minimum(phi_max, np.arctan2(st, c))  # never tilted past the reversed motion
        phi = np.clip(np.arctan2(np.einsum("ij,ij->i", z_n, u), cos_zn), 0.0, limit)
        nearest = np.cos(phi)[:, None] * n_face + np.sin(phi)[:, None] * u
        return np.linalg.norm(z_n - nearest, axis=1)

    def log_normal_term(self, dn: np.ndarray) -> np.ndarray:
        """log P(z_n | n*) for (N,) ||z_n - n*|| (Eq. 13 with the outlier component)."""
        q = -0.5 * (dn / self.sigma_n) ** 2
        if self.normal_outlier <= 0:
            return q
        x, floor = np.log1p(-self.normal_outlier) + q, np.log(self.normal_outlier)
        if np.ndim(x) == 0:
            return np.logaddexp(x, floor)
        # logaddexp(x, floor) = floor + log1p(exp(x - floor)) rounds to floor exactly once
        # exp(x - floor) is below a quarter of floor's ulp: only the rest needs the exp and log
        cut = min(-40.0, float(np.log(np.spacing(abs(floor)) / 4.0)))
        out = np.full(x.shape, floor)
        near = ~(x - floor < cut)  # NaN stays on the logaddexp path
        out[near] = np.logaddexp(x[near], floor)
        return out

    def touch_log_likelihood(
        self, log_free: np.ndarray, d: np.ndarray, dn: np.ndarray, m2: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Eq. 8's log-likelihood of a contact from its terms, and the touch's squared Mahalanobis.

        log_free : log P_free up to the stop; d : distance of z_P to f* (m); dn : ||z_n - n~||,
        all of one shape -> (log_free - 0.5 (d / sigma_p)^2 + log_normal_term(dn), and
        (d / sigma_p)^2 - 2 log_normal_term(dn) when ``m2``, else None), of that shape.
        One compiled pass when the compiled kernels are on (bit for bit
        ``touch_log_likelihood_numpy``).
        """
        if not compiled_kernels_on():
            return self.touch_log_likelihood_numpy(log_free, d, dn, m2)
        from actsense.primitives.geometry import compiled

        shape = np.shape(d)
        ll, sq = compiled.touch_terms(
            np.ravel(log_free), np.ravel(d), np.ravel(dn), self.sigma_p, self.sigma_n, self.normal_outlier, m2
        )
        return ll.reshape(shape), (sq.reshape(shape) if m2 else None)

    def touch_log_likelihood_numpy(
        self, log_free: np.ndarray, d: np.ndarray, dn: np.ndarray, m2: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``touch_log_likelihood`` in numpy (the compiled pass's reference, bit for bit)."""
        log_n = self.log_normal_term(dn)
        sq = (d / self.sigma_p) ** 2 - 2.0 * log_n if m2 else None  # normal part bounded
        return log_free - 0.5 * (d / self.sigma_p) ** 2 + log_n, sq

    def log_alpha(self, penetration: np.ndarray) -> np.ndarray:
        """log alpha(l) for (N,) penetration lengths l >= 0 (l = 0 gives log 1 = 0)."""
        a = self.alpha_min + (1.0 - self.alpha_min) * np.exp(-penetration / self.alpha_length)
        return np.log(a)

    def log_free_where(self, penetrated: np.ndarray, penetration: np.ndarray) -> np.ndarray:
        """log alpha(l) where ``penetrated``, log(1 - beta) elsewhere: ``np.where(penetrated,
        log_alpha(penetration), log1p(-beta))`` with alpha's exponential and logarithm taken
        only where they are used (each element's value is the same)."""
        out = np.full(penetration.shape, np.log1p(-self.beta))
        out[penetrated] = self.log_alpha(penetration[penetrated])
        return out

    def log_free(
        self, model: ObjectModel, kind: str, path: np.ndarray, poses: np.ndarray | ObjectFrames, radius: float
    ) -> np.ndarray:
        """log P_free(x, tau) (Eq. 7) for every pose: the probe swept along ``path``.

        path : (K, 3) world waypoints; poses : (N, 6) or their ObjectFrames -> (N,) log-likelihoods.
        Penetration lengths add over the path's segments; no penetration gives log(1 - beta).
        """
        n = len(poses)
        if path.shape[0] < 2:
            return np.full(n, np.log1p(-self.beta))
        local = to_object_frame(path, poses)  # (N, K, 3)
        res = model.geometry(kind).sweep_path(local, radius)  # its K - 1 segments per pose
        return self.path_log_free(res.penetration.reshape(n, -1), res.hit.reshape(n, -1))

    def path_log_free(self, penetration: np.ndarray, hit: np.ndarray) -> np.ndarray:
        """log P_free (Eq. 7) of N paths from their segments' (N, K) penetrations (m) and hits:
        the penetrations add over the path, no penetration gives log(1 - beta) -> (N,).
        The sums in one compiled pass for paths of fewer than 8 segments (bit for bit
        ``path_log_free_numpy``)."""
        if penetration.shape[1] < 8 and penetration.shape[0] > 0 and compiled_kernels_on():
            from actsense.primitives.geometry import compiled

            pen, penetrated = compiled.path_terms(penetration, hit)
            return self.log_free_where(penetrated, pen)
        return self.path_log_free_numpy(penetration, hit)

    def path_log_free_numpy(self, penetration: np.ndarray, hit: np.ndarray) -> np.ndarray:
        """``path_log_free`` in numpy (the compiled pass's reference)."""
        pen = penetration.sum(axis=1)
        hit = hit.any(axis=1)
        return np.where(hit & (pen > 0), self.log_alpha(pen), np.log1p(-self.beta))

    def touch_residuals(
        self,
        model: ObjectModel,
        kind: str,
        point: np.ndarray,
        normal: np.ndarray,
        poses: np.ndarray | ObjectFrames,
        direction: np.ndarray | None = None,
    ):
        """Eqs. 12-17 with the hard-assigned nearest face f* (Eq. 16).

        point, normal : (3,) measured z_P and z_n (world); poses : (N, 6) or their ObjectFrames
        direction : (3,) unit motion direction at the contact (world), for the friction model
        -> (d, dn): (N,) distance of z_P to f* (m) and ||z_n - n~|| (unitless; n~ = n* at mu = 0).
        """
        poses = object_frames(poses)
        p_local = to_object_frame(point[None, :], poses)[:, 0, :]
        n_local = vectors_to_object_frame(normal[None, :], poses)[:, 0, :]
        near = model.geometry(kind).nearest(p_local)
        d_local = None
        if direction is not None and self.friction > 0.0:
            d_local = vectors_to_object_frame(direction[None, :], poses)[:, 0, :]
        dn = self.normal_residual(n_local, near.normal, d_local)
        return near.distance, dn

    def log_likelihood(
        self, model: ObjectModel, kind: str, move: GuardedMove, obs: Observation, poses: np.ndarray, radius: float
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """log P(z | x) for (N, 6) poses -> (loglik (N,), squared Mahalanobis of the touch or None).

        No contact: Eq. 7 over the whole move. Contact: Eq. 8, P_free up to the stop times the
        Gaussian point and normal terms (P(C | x, phi_c) = 1 - alpha is a constant and drops out).
        """
        path = obs.executed_path(move)
        poses = object_frames(poses)  # the cos and sin of the yaws once for every transform below
        log_free = self.log_free(model, kind, path, poses, radius)
        if not obs.contact:
            return log_free, None
        k = len(path) - 1  # the stop lies on segment k-1 -> k of the move
        seg = move.waypoints[k] - move.waypoints[k - 1]
        direction = seg / np.linalg.norm(seg) if np.linalg.norm(seg) > 1e-12 else None
        d, dn = self.touch_residuals(model, kind, np.asarray(obs.point), np.asarray(obs.normal), poses, direction)
        return self.touch_log_likelihood(log_free, d, dn)


@dataclass
class UpdateResult:
    """What an inference scheme's ``update`` returns.

    belief    : the posterior (the prior itself when the update was refused)
    ess       : effective sample size of the weighted posterior before any final resampling
    resampled : the posterior was resampled (equal weights)
    recovered : no particle explained the observation; the belief was drawn afresh and
                reweighted by ``ctx.evidence``
    refused   : why the observation was not incorporated (the belief is unchanged), else None
    details   : further JSON-able diagnostics for the run log (e.g. tempering_stages)
    """

    belief: ParticleBelief
    ess: float
    resampled: bool = False
    recovered: bool = False
    refused: str | None = None
    details: dict = field(default_factory=dict)

    def diagnostics(self) -> dict:
        """The run log's view: ess, resampled, recovered, refused and the details."""
        return {
            "ess": self.ess,
            "resampled": self.resampled,
            "recovered": self.recovered,
            "refused": self.refused,
            **self.details,
        }


class InferenceScheme(ABC):
    """Turns (belief, action, observation) into the posterior belief.

    Must provide ``update``. May override ``start_run`` (per-run memory, default None) and
    ``enter_subtask`` (called on every entry of the subtask; default: memory unchanged). Must
    not keep per-run state on ``self``: the evidence a run has gathered comes in as
    ``ctx.evidence``, randomness as ``rng`` (the run's inference stream, shared with belief
    transfer), so replaying a run's logged observations gives the same beliefs.
    """

    def start_run(self) -> Any:
        """A new run starts: -> this scheme's memory for the run (None when stateless)."""
        return None

    def enter_subtask(self, memory: Any) -> Any:
        """The run enters (or re-enters) the subtask: -> the memory to use from now on."""
        return memory

    @abstractmethod
    def update(
        self,
        belief: ParticleBelief,
        move: GuardedMove,
        obs: Observation,
        ctx: RunContext,
        rng: np.random.Generator,
        memory: Any = None,
    ) -> UpdateResult:
        """-> the posterior and its diagnostics. ``ctx.evidence`` ends with (move, obs)."""


def charge_all(clock, work: dict) -> None:
    """Report counted work (kind -> units) to the run's clock (``Clock.charge``)."""
    for kind, units in work.items():
        clock.charge(kind, units)


def _ess(log_w: np.ndarray) -> float:
    w = np.exp(normalize_log_weights(log_w))
    return float(1.0 / np.sum(w * w))


def _tempering_exponent(log_w: np.ndarray, loglik: np.ndarray, target_ess: float) -> float:
    """The largest b in (0, 1] with ESS(log_w + b * loglik) >= target_ess (bisection; ESS falls with b)."""
    if _ess(log_w + loglik) >= target_ess:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _ess(log_w + mid * loglik) >= target_ess:
            lo = mid
        else:
            hi = mid
    return max(lo, 1e-6)


def systematic_resample(log_w: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling -> (n,) indices drawn with probability exp(log_w).

    One uniform draw; the cumulative sum and the n searches in one compiled pass when the
    compiled kernels are on (bit for bit ``systematic_resample_numpy``)."""
    if not compiled_kernels_on():
        return systematic_resample_numpy(log_w, n, rng)
    from actsense.primitives.geometry import compiled

    w = np.exp(normalize_log_weights(log_w))
    return compiled.systematic_indices(w, rng.uniform(), n)


def systematic_resample_numpy(log_w: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``systematic_resample`` in numpy (the compiled pass's reference, bit for bit)."""
    w = np.exp(normalize_log_weights(log_w))
    c = np.cumsum(w)
    c[-1] = 1.0
    u = (rng.uniform() + np.arange(n)) / n
    return np.searchsorted(c, u, side="right").clip(0, len(w) - 1)


@dataclass
class ParticleFilter(InferenceScheme):
    """Algorithm 2 on an object model, vectorised over particles.

    sigma_contact       : (m, rad) transition noise applied on contact (Eq. 24)
    resample_threshold  : resample when ESS < threshold * N
    roughening          : K of Gordon's roughening after resampling (sigma = K E N^(-1/D))
    recovery_sigmas     : a contact every particle misses by more than this many sigmas
                          (or a miss every particle would have hit) triggers recovery
    geometry            : "exact" or "grid" kernel
    min_ess             : progressive correction (Oudjane & Musso) when one measurement would
                          leave fewer than min_ess * N effective particles: the likelihood is
                          applied in tempered stages L^b1 ... L^bk (sum b = 1), resampling and
                          roughening between stages, so a sharp touch cannot collapse a wide
                          belief onto a handful of particles
    max_stages          : at most this many tempered stages per update
    regularization      : scale of the regularised filter's kernel after resampling (see
                          ``jitter_sigma``); 0: Gordon's roughening instead. 0.75 by default,
                          between the Gaussian-optimal kernel (1: over-smooths a multimodal
                          posterior, slowing convergence) and the multimodal choice (0.5: copies
                          stay too close, confidently wrong modes come back); docs/trust.md
                          gives the runs that chose it
    noise_check         : false-alarm rate of the noise-model check before a stop rule declares
                          localized (``refinement.noise_test`` on the accepted contacts'
                          residuals; the run loop applies it); 0: no check
    """

    model: ObjectModel
    probe_radius: float
    measurement: MeasurementModel = field(default_factory=MeasurementModel)
    sigma_contact: tuple[float, float] = (0.001, 0.005)
    resample_threshold: float = 0.5
    roughening: float = 0.2
    recovery_sigmas: float = 5.0
    geometry: str = "exact"
    min_ess: float = 0.05
    max_stages: int = 8
    regularization: float = 0.75
    noise_check: float = 0.0

    def check(self, belief: ParticleBelief, move: GuardedMove, obs: Observation) -> ObservationCheck:
        """The observation cleaned (unit normal), or refused with a reason (observation_checks)."""
        return check_observation(
            move,
            obs,
            belief.space,
            self.model.bounding_radius,
            self.probe_radius,
            self.measurement.sigma_p,
            self.recovery_sigmas,
        )

    def predict(self, belief: ParticleBelief, contact: bool, rng: np.random.Generator) -> ParticleBelief:
        """Eq. 24: identity on no contact; Gaussian noise sigma_contact on contact."""
        if not contact:
            return belief
        sig = np.where(belief.space.angular_mask, self.sigma_contact[1], self.sigma_contact[0])
        sig = np.where(belief.space.discrete_mask, 0.0, sig)  # the face is never blurred
        # rng.normal's draws without its 0 + 1 * z per element (the same values but for a draw of
        # exactly -0, 1 in 2^53, which normal makes +0)
        noise = rng.standard_normal(size=belief.particles.shape)
        return belief.moved(belief.space.jitter(belief.particles, noise, sig))

    def log_likelihood(self, belief: ParticleBelief, move: GuardedMove, obs: Observation):
        """(N,) log P(z | x) and the touch's (N,) squared Mahalanobis distance (or None)."""
        return self.measurement.log_likelihood(self.model, self.geometry, move, obs, belief.frames(), self.probe_radius)

    def ruled_out(self, loglik: np.ndarray, m2: np.ndarray | None) -> bool:
        """True when no particle explains the observation (the filter must recover)."""
        if not np.isfinite(loglik).any():
            return True
        if m2 is not None:
            return bool(np.min(m2) > self.recovery_sigmas**2)
        return bool(np.max(loglik) <= np.log(2.0 * self.measurement.alpha_min))

    def jitter_sigma(self, belief: ParticleBelief, parts: np.ndarray) -> np.ndarray:
        """(D,) std of the noise added to resampled particles (m, rad).

        The regularised filter's kernel (Musso, Oudjane & Le Gland 2001):
        ``regularization`` x h_opt x s, with h_opt = (4 / (N (D + 2)))^(1 / (D + 4)) the
        Gaussian kernel's optimal bandwidth and s the posterior's weighted standard deviation per
        DOF (angles wrapped about the circular mean, folded by the part's yaw symmetries so that
        the two modes of a half-turn-symmetric part do not count as spread). Copies of one
        particle after resampling then spread over the posterior's own scale instead of staying
        a point mass, so the stop rule's mass is not counted on duplicates. With
        ``regularization`` = 0, Gordon's roughening K E N^(-1/D) instead (E the resampled set's
        range per DOF: across a wrapped angle or two modes, E is the whole turn).
        """
        n, d = belief.n, belief.space.dim
        sig = np.zeros(d)
        if self.roughening > 0 and self.regularization <= 0:
            sig = self.roughening * np.ptp(parts, axis=0) * n ** (-1.0 / d)
        if self.regularization > 0:
            s = self._spread(belief) if compiled_kernels_on() else self._spread_numpy(belief)
            h = (4.0 / (n * (d + 2.0))) ** (1.0 / (d + 4.0))
            sig = np.maximum(sig, self.regularization * h * s)
        return np.where(belief.space.discrete_mask, 0.0, sig)  # the face is never blurred

    def _yaw_fold(self, belief: ParticleBelief) -> tuple[int, float]:
        """(column, period) of the yaw folded by the part's smallest yaw symmetry, (-1, 0) none."""
        turns = [t for t in self.model.yaw_symmetries if t > 0]
        if belief.space.angular_mask.any() and turns and "yaw" in belief.space.dofs:
            return belief.space.dofs.index("yaw"), float(min(turns))
        return -1, 0.0

    def _spread(self, belief: ParticleBelief) -> np.ndarray:
        """``jitter_sigma``'s s in two compiled passes around numpy's arctan2 (bit for bit
        ``_spread_numpy``): the fold, the weighted means and the circular means' sums, then
        the weighted second moments."""
        from actsense.primitives.geometry import compiled

        d = belief.space.dim
        j, period = self._yaw_fold(belief)
        scale = np.ones(d)
        if j >= 0:
            scale[j] = period / (2.0 * np.pi)
        x = belief.particles.astype(np.float64, order="C", copy=True)
        w = belief.weights
        ang = np.flatnonzero(belief.space.angular_mask).astype(np.int64)
        mean, s_sum, c_sum = compiled.spread_means(x, w, j, period if j >= 0 else 1.0, ang)
        circ = np.arctan2(s_sum, c_sum)
        return np.sqrt(compiled.spread_second(x, w, mean, ang, circ)) * scale

    def _spread_numpy(self, belief: ParticleBelief) -> np.ndarray:
        """(D,) the posterior's weighted standard deviation per DOF as ``jitter_sigma`` defines
        it (numpy; the compiled passes' reference)."""
        d = belief.space.dim
        x = belief.particles.copy()
        ang = belief.space.angular_mask
        turns = [t for t in self.model.yaw_symmetries if t > 0]
        if ang.any() and turns and "yaw" in belief.space.dofs:
            j = belief.space.dofs.index("yaw")
            period = min(turns)
            x[:, j] = np.mod(x[:, j], period) * (2.0 * np.pi / period)  # fold, as a full turn
            scale = np.ones(d)
            scale[j] = period / (2.0 * np.pi)
        else:
            scale = np.ones(d)
        w = belief.weights
        mean = weighted_sum_numpy(w, x)
        dev = x - mean
        if ang.any():
            a = x[:, ang]
            circ = np.arctan2(weighted_sum_numpy(w, np.sin(a)), weighted_sum_numpy(w, np.cos(a)))
            dev[:, ang] = (a - circ + np.pi) % (2.0 * np.pi) - np.pi
        return np.sqrt(weighted_sum_numpy(w, dev * dev)) * scale

    def resample(self, belief: ParticleBelief, rng: np.random.Generator) -> ParticleBelief:
        """Systematic resampling with regularisation (``jitter_sigma``); equal weights after."""
        n = belief.n
        idx = systematic_resample(belief.log_w, n, rng)
        parts = np.take(belief.particles, idx, axis=0)  # the rows idx; take copies them faster than indexing
        sig = self.jitter_sigma(belief, parts)
        if np.any(sig > 0):
            parts = belief.space.jitter(parts, rng.standard_normal(size=parts.shape), sig)  # as predict
        return ParticleBelief.equally_weighted(belief.space, parts)

    def work(self, n: int, move: GuardedMove, obs: Observation) -> dict:
        """Counted work of one likelihood evaluation of n particles, by kind: the executed path's
        swept segments and (on contact) the nearest queries on this filter's kernel, and the
        particle rows (weights, transforms)."""
        k = len(obs.executed_path(move)) - 1
        out = {f"sweep_{self.geometry}": float(n * max(k, 0)), "filter_rows": float(n)}
        if obs.contact:
            out[f"nearest_{self.geometry}"] = float(n)
        return out

    def evidence_log_likelihood(self, belief: ParticleBelief, evidence) -> np.ndarray:
        """(N,) sum of log-likelihoods of every (move, observation) in ``evidence`` (a sequence of
        ``Evidence``) for these particles; observations ``check`` refuses are skipped, the
        others used as it cleaned them."""
        total = np.zeros(belief.n)
        for e in evidence:
            check = self.check(belief, e.move, e.obs)
            if check.refused:
                continue
            ll, _ = self.log_likelihood(belief, e.move, check.observation)
            total += ll
        return total

    def update(
        self,
        belief: ParticleBelief,
        move: GuardedMove,
        obs: Observation,
        ctx: RunContext,
        rng: np.random.Generator,
        memory: Any = None,
    ) -> UpdateResult:
        """Algorithm 2: predict, weight, resample when needed; recover when ruled out.

        A refused observation (``check_observation``: NaN, zero normal, a point no pose in the
        space explains, a stop off the move) leaves the belief unchanged, the reason in
        ``refused``; recoveries skip it in ``ctx.evidence`` too (``evidence_log_likelihood``).
        Counted work goes to ``ctx.clock.charge`` as it is done (``work``)."""
        clock = ctx.clock
        clock.charge("update", 1.0)  # the update's fixed cost (checks, predict, bookkeeping)
        check = self.check(belief, move, obs)
        if check.refused:
            return UpdateResult(belief, belief.ess(), refused=check.refused, details={"tempering_stages": 0})
        obs = check.observation
        prior = self.predict(belief, obs.contact, rng)
        loglik, m2 = self.log_likelihood(prior, move, obs)
        charge_all(clock, self.work(prior.n, move, obs))
        recovered = False

        def likelihood(b: ParticleBelief) -> np.ndarray:
            charge_all(clock, self.work(b.n, move, obs))
            return self.log_likelihood(b, move, obs)[0]

        if self.ruled_out(loglik, m2):
            # Every particle contradicts this observation: draw afresh over the space and weight
            # by all the evidence (this observation is its last entry), so no measurement is
            # lost (logged as a recovery).
            evidence = list(ctx.evidence)
            if not evidence or evidence[-1].move is not move:
                raise ValueError("ctx.evidence must end with the (move, observation) being incorporated")
            prior = ParticleBelief.uniform(belief.space, belief.n, rng)

            def likelihood(b: ParticleBelief) -> np.ndarray:
                for e in evidence:
                    charge_all(clock, self.work(b.n, e.move, e.obs))
                return self.evidence_log_likelihood(b, evidence)

            loglik = likelihood(prior)
            recovered = True
        post = prior.reweighted(prior.log_w + loglik)
        stages = 0
        rest = 1.0  # the exponent of the likelihood still to apply
        while post.ess() < self.min_ess * post.n and stages < self.max_stages:
            beta = _tempering_exponent(prior.log_w, rest * loglik, self.min_ess * post.n * 2.0)
            clock.charge("ess_rows", 31.0 * prior.n)  # the bisection's ESS passes
            if beta >= 1.0:
                break
            prior = self.resample(prior.reweighted(prior.log_w + beta * rest * loglik), rng)
            clock.charge("resample_rows", float(prior.n))
            rest *= 1.0 - beta
            loglik = likelihood(prior)
            post = prior.reweighted(prior.log_w + rest * loglik)
            stages += 1
        ess = post.ess()
        clock.charge("resample_rows", float(prior.n))  # prediction, weights, ESS
        resampled = ess < self.resample_threshold * post.n
        if resampled:
            post = self.resample(post, rng)
            clock.charge("resample_rows", float(post.n))
        details: dict = {"tempering_stages": stages}
        if check.notes:
            details["observation_notes"] = check.notes
        return UpdateResult(post, ess, resampled, recovered, details=details)
