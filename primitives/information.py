"""Expected information gain of a guarded move: the reward of Eqs. 2 and 26.

    r(a) = H(P(x_t)) - E_z[ H(P(x_t+1 | a, z)) ]                                      (Eq. 26)
    a*   = argmax_a E[r(a)]                                                            (Eq. 2)

How one candidate move is scored (``InformationGain.gain``), vectorised over hypotheses and
particles (the only Python loops are over the DOFs and over candidate moves):

1. Once per decision (``prepare``): P particles drawn from the belief by weight (systematic),
   M hypotheses drawn from the belief by weight (systematic); identical hypotheses are grouped
   (a resampled belief holds many copies), so U <= M distinct ones are simulated, each weighted
   by its count. The same sample scores every candidate of the decision (common random numbers:
   candidates differ by their move, not by the luck of the draw).
2. Outcomes (``simulate_outcomes``): the move's segments in every hypothesis' object frame,
   one kernel ``sweep`` call of (U*K, 2, 3) segments; the first hit gives the probe centre at
   contact, the nearest surface point its contact point z_P and the centre's offset its normal
   z_n (exactly as the simulator reports them, without sensor noise and without false
   negatives), or "no contact".
3. Likelihoods (``outcome_log_likelihoods``): the filter's own MeasurementModel terms (Eq. 7's
   P_free with alpha(l) and beta, Eqs. 12-17's point Gaussian and ``log_normal_term``), for all outcomes x
   particles at once: the outcome's executed path is the move's full segments before the stop
   (their penetrations are the same for every outcome: one (P*K, 2, 3) sweep) plus the partial
   segment to the outcome's stop (one (U_c*P, 2, 3) sweep); the contact points and normals go
   into every particle's frame, one ``nearest`` call of (U_c*P, 3) points. All "no contact"
   outcomes give the same posterior and are one row. ``tests/test_information.py`` checks this
   against ``MeasurementModel.log_likelihood`` called hypothesis by hypothesis, particle by
   particle, so gain and filter update agree.
4. Entropy: the particle-filter entropy estimate of Boers et al. (2010, "Particle filter based
   entropy"; the estimator the paper adopts in Section 7.3, its ref. [5]):

       H(x_t+1 | z) ~ log sum_i L_i w_i - sum_i w'_i log(L_i q_i),  w'_i = L_i w_i / sum_j L_j w_j

   with L_i = P(z | x_i) and q_i = sum_j w_j p(x_i | x_j) the predicted density at particle i.
   The object does not move, so the transition p(x_i | x_j) is replaced by a Gaussian kernel:
   bandwidth per DOF from Silverman's rule on the subsample's spread, never below the filter's
   contact transition noise sigma_contact (Eq. 24). The prior entropy is the same estimate with
   L = 1, H(x_t) ~ -sum_i w_i log q_i, so an uninformative move scores exactly 0 and prior and
   posterior share one density estimate. Why not the histogram of ``ParticleBelief.entropy``:
   on the space's resolution a converging belief fits in a few cells and every candidate then
   scores ~0 just when act-reason spends most time on entropy; the kernel estimate scales with
   the belief. Cost: one (P, P) kernel sum per decision, O(P) per outcome after that.
   Entropies are differential, in nats of the space's units (m, rad).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from actsense.primitives.actions import GuardedMove
from actsense.primitives.belief import ParticleBelief, weighted_sum
from actsense.primitives.inference import MeasurementModel, ParticleFilter, systematic_resample
from actsense.primitives.logsumexp import logsumexp
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.screening import ScreenResult
from actsense.primitives.screening import screen as screen_moves
from actsense.primitives.transforms import object_frames, rotation_matrices, to_object_frame, vectors_to_object_frame


@dataclass
class Outcomes:
    """Predicted observations of one move under U hypotheses (world frame, metres).

    contact   : (U,) bool
    stop      : (U, 3) probe centre where the move ends (the contact centre, or the last waypoint)
    point     : (U, 3) contact point z_P (NaN where no contact); normal : (U, 3) unit z_n
    travelled : (U,) m along the path before stopping
    counts    : (U,) int, how many of the M hypotheses each row stands for
    """

    contact: np.ndarray
    stop: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    travelled: np.ndarray
    counts: np.ndarray


@dataclass
class GainSample:
    """One decision's shared sample (see ``InformationGain.prepare``).

    poses    : (P, 6) subsample of the belief (full poses); log_w : (P,) normalised log-weights
    log_q    : (P,) log predicted density at each particle (Boers' q_i, kernel estimate)
    h_prior  : nats, H(x_t) ~ -sum w log q
    hyp_poses: (U, 6) distinct hypotheses; hyp_counts : (U,) int, summing to M
    bandwidth: (D,) kernel bandwidth per DOF (m, rad)
    work     : counted work of ``prepare`` by kind (see ``InformationGain.gain_work``), for a
               cost-model clock (``clock.charge(kind, units)``)
    """

    poses: np.ndarray
    log_w: np.ndarray
    log_q: np.ndarray
    h_prior: float
    hyp_poses: np.ndarray
    hyp_counts: np.ndarray
    bandwidth: np.ndarray
    work: dict = field(default_factory=dict)


@dataclass
class GainResult:
    """gain : nats, Eq. 26's expected r(a); h_prior, h_post : nats; p_contact : share of the M
    hypotheses that touch; outcomes : distinct outcomes scored (no-contact ones count once);
    work : counted work of this evaluation by kind (``InformationGain.gain_work``);
    travelled, counts : (U,) m along the move before it stops (its full length without
    contact) under each distinct hypothesis, and how many of the M each stands for: the
    belief's prediction of how long the move runs (``GuardedMove.durations``)."""

    gain: float
    h_prior: float
    h_post: float
    p_contact: float
    outcomes: int
    work: dict = field(default_factory=dict)
    travelled: np.ndarray | None = None
    counts: np.ndarray | None = None


def kernel_log_density(
    particles: np.ndarray, log_w: np.ndarray, bandwidth: np.ndarray, angular: np.ndarray
) -> np.ndarray:
    """log q_i = log sum_j w_j N(x_i - x_j; diag(bandwidth^2)) -> (P,).

    particles : (P, D) metres / radians; log_w : (P,) normalised; bandwidth : (D,) > 0;
    angular : (D,) bool, differences of these DOFs are wrapped into [-pi, pi).
    One (P, P) array per DOF (no loop over particles).
    """
    p, d = particles.shape
    sq = np.zeros((p, p))
    for k in range(d):
        diff = particles[:, None, k] - particles[None, :, k]
        if angular[k]:
            diff = (diff + np.pi) % (2.0 * np.pi) - np.pi
        sq += (diff / bandwidth[k]) ** 2
    log_norm = -0.5 * d * np.log(2.0 * np.pi) - float(np.sum(np.log(bandwidth)))
    return logsumexp(-0.5 * sq + log_w[None, :], axis=1) + log_norm


def boers_entropy(loglik: np.ndarray, log_w: np.ndarray, log_q: np.ndarray) -> np.ndarray:
    """Boers et al. (2010) entropy of the posterior for each row of ``loglik``.

    loglik : (G, P) log P(z_g | x_i); log_w : (P,) normalised prior log-weights;
    log_q : (P,) log predicted density -> (G,) nats. A row that no particle explains (all
    -inf) has no defined posterior; it gets the prior entropy (no information), never NaN.
    """
    ll = np.where(np.isnan(loglik), -np.inf, loglik)
    lw = ll + log_w[None, :]
    with np.errstate(invalid="ignore"):
        log_z = logsumexp(lw, axis=1)
    ok = np.isfinite(log_z)
    h_prior = -float(np.exp(log_w) @ log_q)
    out = np.full(ll.shape[0], h_prior)
    if ok.any():
        wpost = np.exp(lw[ok] - log_z[ok, None])
        terms = np.where(wpost > 0, ll[ok] + log_q[None, :], 0.0)
        out[ok] = log_z[ok] - np.sum(wpost * terms, axis=1)
    return out


class InformationGain:
    """Expected information gain of guarded moves (Eq. 26) with the filter's measurement model.

    model, kind : the object model and geometry kernel ("exact" / "grid") the filter uses
    measurement : the filter's MeasurementModel; radius : probe radius (m)
    hypotheses  : M, outcomes simulated per move; particles : P, the posterior's subsample
    min_bandwidth : (D,) or scalar floor of the kernel bandwidth (m, rad); default the filter's
                    sigma_contact (Eq. 24) via ``from_filter``
    """

    def __init__(
        self,
        model: ObjectModel,
        kind: str,
        measurement: MeasurementModel,
        radius: float,
        hypotheses: int = 100,
        particles: int = 1000,
        min_bandwidth: tuple[float, float] = (0.001, 0.005),
    ) -> None:
        if hypotheses < 1 or particles < 1:
            raise ValueError("hypotheses and particles must be at least 1")
        self.model = model
        self.kind = kind
        self.measurement = measurement
        self.radius = float(radius)
        self.hypotheses = int(hypotheses)
        self.particles = int(particles)
        self.min_bandwidth = min_bandwidth

    @classmethod
    def from_filter(cls, pf: ParticleFilter, hypotheses: int = 100, particles: int = 1000) -> "InformationGain":
        """The gain of the moves the filter ``pf`` will update on: same model, kernel, likelihood."""
        return cls(
            pf.model, pf.geometry, pf.measurement, pf.probe_radius, hypotheses, particles, tuple(pf.sigma_contact)
        )

    @property
    def geometry(self):
        return self.model.geometry(self.kind)

    # ------------------------------------------------------------------ the shared sample
    def bandwidth(self, belief_space, particles: np.ndarray, log_w: np.ndarray) -> np.ndarray:
        """(D,) Silverman's rule h_k = s_k (4 / ((D + 2) P))^(1 / (D + 4)), s_k the weighted spread
        (angles wrapped about the circular mean), floored at ``min_bandwidth`` (Eq. 24's noise)."""
        p, d = particles.shape
        w = np.exp(log_w)
        w = w / w.sum()
        b = ParticleBelief(belief_space, particles, log_w)
        dev = belief_space.difference(particles, b.estimate()[None, :])
        s = np.sqrt(weighted_sum(w, dev * dev))
        h = s * (4.0 / ((d + 2.0) * p)) ** (1.0 / (d + 4.0))
        floor = np.where(belief_space.angular_mask, self.min_bandwidth[1], self.min_bandwidth[0])
        return np.maximum(h, floor)

    def prepare(self, belief: ParticleBelief, rng: np.random.Generator) -> GainSample:
        """Draw the decision's P particles and M hypotheses by weight; the kernel density."""
        idx = systematic_resample(belief.log_w, min(self.particles, belief.n), rng)
        parts = belief.particles[idx]
        log_w = np.full(len(idx), -np.log(len(idx)))
        bw = self.bandwidth(belief.space, parts, log_w)
        log_q = kernel_log_density(parts, log_w, bw, belief.space.angular_mask)
        h_prior = -float(np.exp(log_w) @ log_q)
        hyp = belief.particles[systematic_resample(belief.log_w, self.hypotheses, rng)]
        uniq, counts = np.unique(hyp, axis=0, return_counts=True)  # copies are one outcome
        p, d = parts.shape
        work = {"density": float(p * p * d), "particles": float(belief.n + p + self.hypotheses), "call": 1.0}
        return GainSample(
            belief.space.full_poses(parts),
            log_w,
            log_q,
            h_prior,
            belief.space.full_poses(uniq),
            counts,
            bw,
            work,
        )

    def rehypothesize(self, sample: GainSample, belief: ParticleBelief, rng: np.random.Generator, m: int) -> GainSample:
        """The same decision's sample with ``m`` fresh hypotheses drawn from the belief by weight:
        the particles, their density and the prior entropy are shared (so gains of both samples
        are comparable), only the simulated outcomes differ. For re-scoring the best candidates
        of a screening without the winner's curse of the sample that picked them."""
        hyp = belief.particles[systematic_resample(belief.log_w, int(m), rng)]
        uniq, counts = np.unique(hyp, axis=0, return_counts=True)
        return GainSample(
            sample.poses,
            sample.log_w,
            sample.log_q,
            sample.h_prior,
            belief.space.full_poses(uniq),
            counts,
            sample.bandwidth,
            {"particles": float(m), "call": 1.0},
        )

    # ------------------------------------------------------------------ outcomes
    def simulate_outcomes(self, move: GuardedMove, hyp_poses: np.ndarray, counts: np.ndarray | None = None) -> Outcomes:
        """First hit of the swept probe against every hypothesis pose (U, 6) -> Outcomes.

        One sweep of (U*K, 2, 3) segments and one nearest query of the U_c contact centres.
        """
        contact, stop, point, normal, travelled, _ = self.simulate_moves(move.waypoints[None], hyp_poses)
        if counts is None:
            counts = np.ones(hyp_poses.shape[0], dtype=np.int64)
        return Outcomes(contact[0], stop[0], point[0], normal[0], travelled[0], np.asarray(counts))

    def simulate_moves(self, waypoints: np.ndarray, hyp_poses: np.ndarray) -> tuple:
        """``simulate_outcomes`` for G moves of K segments at once (the screen's batch).

        waypoints : (G, K+1, 3) world m; hyp_poses : (U, 6). One sweep of (U*G*K, 2, 3) segments,
        one nearest query of the contact centres. -> contact (G, U) bool; stop, point, normal
        (G, U, 3) world (point and normal NaN where no contact); travelled (G, U) m; work, the
        swept segments and nearest queries by kind (``sweep_<kind>``, ``nearest_<kind>``).
        """
        g, kp1 = waypoints.shape[:2]
        k, u = kp1 - 1, hyp_poses.shape[0]
        local = to_object_frame(waypoints.reshape(-1, 3), hyp_poses).reshape(u, g, kp1, 3)
        res = self.geometry.sweep_path(local.reshape(u * g, kp1, 3), self.radius, penetration=False)  # first hits
        hit = res.hit.reshape(u, g, k)
        t = res.t_first.reshape(u, g, k)
        contact = hit.any(axis=2)  # (U, G)
        j = np.argmax(hit, axis=2)
        uu, gg = np.meshgrid(np.arange(u), np.arange(g), indexing="ij")
        tj = np.where(contact, t[uu, gg, j], 1.0)
        j = np.where(contact, j, k - 1)
        lengths = np.linalg.norm(np.diff(waypoints, axis=1), axis=2)  # (G, K)
        cum = np.concatenate([np.zeros((g, 1)), np.cumsum(lengths, axis=1)], axis=1)
        travelled = cum[gg, j] + tj * lengths[gg, j]  # (U, G)
        stop = waypoints[gg, j] + tj[..., None] * (waypoints[gg, j + 1] - waypoints[gg, j])
        point = np.full((u, g, 3), np.nan)
        normal = np.full((u, g, 3), np.nan)
        cu, cg = np.nonzero(contact)
        if cu.size:
            a, b = local[cu, cg, j[cu, cg]], local[cu, cg, j[cu, cg] + 1]
            centre = a + tj[cu, cg, None] * (b - a)
            near = self.geometry.nearest(centre)
            offset = centre - near.point
            norm = np.linalg.norm(offset, axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                n_local = np.where(norm[:, None] > 1e-9, offset / norm[:, None], near.normal)
            R = rotation_matrices(hyp_poses[cu, 3:6])
            point[cu, cg] = np.einsum("nij,nj->ni", R, near.point) + hyp_poses[cu, :3]
            normal[cu, cg] = np.einsum("nij,nj->ni", R, n_local)
        work = {f"sweep_{self.kind}": float(u * g * k), f"nearest_{self.kind}": float(cu.size)}
        tr = lambda x: np.swapaxes(x, 0, 1)  # noqa: E731  (U, G, ...) -> (G, U, ...)
        return tr(contact), tr(stop), tr(point), tr(normal), tr(travelled), work

    # ------------------------------------------------------------------ screening
    def screen(self, sample: GainSample, moves: list[GuardedMove]) -> ScreenResult:
        """Cheap expected information of every move at once from the sample's hypotheses alone
        (``primitives.screening.screen``: Eq. 26's reward estimated in the observation's space)."""
        return screen_moves(self, sample, moves)

    # ------------------------------------------------------------------ likelihoods
    def outcome_log_likelihoods(
        self, move: GuardedMove, outcomes: Outcomes, poses: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """log P(z_g | x_i) for the distinct outcomes g and particles i.

        poses : (P, 6). Returns (loglik (G, P), counts (G,)): one row per contact outcome, then
        one row for all "no contact" outcomes together (if any). Equal to
        ``MeasurementModel.log_likelihood`` for each (outcome, particle) pair.
        """
        mm = self.measurement
        r = self.radius
        geo = self.geometry
        w = move.waypoints
        k = w.shape[0] - 1
        p = poses.shape[0]
        poses = object_frames(poses)  # the cos and sin of the yaws once for every transform below
        local_w = to_object_frame(w, poses)  # (P, K+1, 3)
        full = geo.sweep_path(local_w, r)
        pen_full = full.penetration.reshape(p, k)
        hit_full = full.hit.reshape(p, k)
        rows: list[np.ndarray] = []
        counts: list[np.ndarray] = []
        c = np.flatnonzero(outcomes.contact)
        if c.size:
            # the executed path as Observation.executed_path builds it: waypoints[:m] + stop
            cum = np.concatenate([[0.0], np.cumsum(move.lengths)])
            m = np.searchsorted(cum, outcomes.travelled[c], side="right")
            m = np.clip(m, 1, k)
            # full segments 0 .. m-2 precede the partial one
            cpen = np.concatenate([np.zeros((p, 1)), np.cumsum(pen_full, axis=1)], axis=1)
            chit = np.concatenate([np.zeros((p, 1), dtype=np.int64), np.cumsum(hit_full, axis=1)], axis=1)
            seg = w[m] - w[m - 1]  # (U_c, 3) the motion direction of each contact's segment
            seg = seg / np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-12)
            touch = self._fused_contact_terms if self._fuses(poses) else self.contact_terms
            pen, hit, d, dn = touch(
                poses, local_w, m, outcomes.stop[c], outcomes.point[c], outcomes.normal[c], seg, cpen, chit
            )
            log_free = mm.log_free_where(hit & (pen > 0), pen)  # (P, U_c)
            rows.append(mm.touch_log_likelihood(log_free, d, dn, m2=False)[0].T)
            counts.append(outcomes.counts[c])
        miss = ~outcomes.contact
        if miss.any():
            rows.append(mm.path_log_free(pen_full, hit_full)[None, :])
            counts.append(np.array([outcomes.counts[miss].sum()]))
        return np.vstack(rows), np.concatenate(counts)

    def contact_terms(self, frames, local_w, m, stops, points, normals, dirs, cpen, chit):
        """The contact outcomes' terms for P particles x U_c outcomes, kernel call by kernel call
        (any kernel, any frames; the reference of ``_fused_contact_terms``).

        frames : ObjectFrames of the P particles; local_w : (P, K+1, 3) the move in every frame;
        m : (U_c,) int, each stop lies on segment m-1 -> m; stops, points, normals, dirs :
        (U_c, 3) world (dirs: unit motion); cpen, chit : (P, K+1) penetration and hit count of
        the full segments before each waypoint -> pen, hit, d, dn, each (P, U_c): the executed
        path's penetration and whether it hit, the contact point's distance to its nearest
        face (Eq. 12) and ||z_n - n~|` (Eq. 13, ``normal_residual``).
        """
        mm, r, geo = self.measurement, self.radius, self.geometry
        p, u = len(frames), len(stops)
        local_stop = to_object_frame(stops, frames)  # (P, U_c, 3)
        starts = local_w[:, m - 1]  # (P, U_c, 3)
        part = geo.sweep(np.stack([starts, local_stop], axis=2).reshape(-1, 2, 3), r)
        pen = cpen[:, m - 1] + part.penetration.reshape(p, u)
        hit = (chit[:, m - 1] > 0) | part.hit.reshape(p, u)
        p_local = to_object_frame(points, frames)  # (P, U_c, 3)
        n_local = vectors_to_object_frame(normals, frames)
        near = geo.nearest(p_local.reshape(-1, 3))
        d = near.distance.reshape(p, u)
        d_local = vectors_to_object_frame(dirs, frames).reshape(-1, 3) if mm.friction > 0 else None
        dn = mm.normal_residual(n_local.reshape(-1, 3), near.normal, d_local).reshape(p, u)
        return pen, hit, d, dn

    def _fuses(self, frames) -> bool:
        """True when ``_fused_contact_terms`` applies: the compiled grid kernel, parts resting on
        the table (yaw-only frames), no friction or the arc model."""
        from actsense.primitives.geometry import compiled
        from actsense.primitives.geometry.grid import GridGeometry

        mm = self.measurement
        return (
            frames.yaw_only
            and (mm.friction <= 0.0 or mm.normal_model == "arc")
            and isinstance(self.geometry, GridGeometry)
            and compiled.enabled()
        )

    def _fused_contact_terms(self, frames, local_w, m, stops, points, normals, dirs, cpen, chit):
        """``contact_terms`` in one compiled pass over the (particle, outcome) rows
        (``compiled.touch_rows``), bit for bit: no (P, U_c, 3) array is made."""
        from actsense.primitives.geometry import compiled

        mm = self.measurement
        phi_max = float(np.arctan(mm.friction)) if mm.friction > 0.0 else None
        out = compiled.touch_rows(
            self.geometry,
            frames.t,
            frames.cos,
            frames.sin,
            local_w,
            m,
            stops,
            points,
            normals,
            dirs,
            cpen,
            chit,
            self.radius,
            phi_max,
        )
        p, u = len(frames), len(stops)
        return tuple(a.reshape(p, u) for a in out)

    # ------------------------------------------------------------------ the reward
    def gain(self, sample: GainSample, move: GuardedMove) -> GainResult:
        """Eq. 26's expected reward of ``move`` over the sample's hypotheses (nats)."""
        out = self.simulate_outcomes(move, sample.hyp_poses, sample.hyp_counts)
        loglik, counts = self.outcome_log_likelihoods(move, out, sample.poses)
        h = boers_entropy(loglik, sample.log_w, sample.log_q)
        p = counts / counts.sum()
        h_post = float(p @ h)
        return GainResult(
            gain=sample.h_prior - h_post,
            h_prior=sample.h_prior,
            h_post=h_post,
            p_contact=float(out.counts[out.contact].sum() / out.counts.sum()),
            outcomes=int(len(counts)),
            work=self.gain_work(move, len(sample.hyp_counts), int(out.contact.sum()), len(sample.log_w), len(counts)),
            travelled=out.travelled,
            counts=out.counts,
        )

    def gain_work(self, move: GuardedMove, u: int, u_contact: int, p: int, rows: int) -> dict:
        """Counted work of one ``gain`` call, by kind: swept segments and nearest queries on the
        kernel (``sweep_<kind>``, ``nearest_<kind>``), particle-row terms (``particles``) and
        one call. u hypotheses (u_contact touching), p particles, rows outcome rows."""
        k = len(move.waypoints) - 1
        return {
            f"sweep_{self.kind}": float(u * k + p * k + u_contact * p),
            f"nearest_{self.kind}": float(u_contact + u_contact * p),
            "particles": float(rows * p),
            "call": 1.0,
        }


__all__ = ["InformationGain", "GainSample", "GainResult", "Outcomes", "boers_entropy", "kernel_log_density"]
