"""The global re-check of a verification: poses far from the estimate that explain the run's
touches about as well as it does, found over the whole configuration space.

A belief that lost the true pose cannot offer it as an alternative: its tail and the estimate's
shifted copies (primitives/verification.py) are stand-ins. The re-check searches the subtask's
whole space against every contact and miss of ``RunContext.evidence`` with the filter's own
measurement model (``MeasurementModel.log_likelihood``, Eqs. 7-17), summed over the evidence:

    L(x) = sum_e log P(z_e | x, a_e)

1. Proposals (``proposals``): half drawn uniformly over the space, half placed on a logged
   contact: a surface point p of the mesh (drawn by area) with its face normal n_f, the free
   angles drawn uniformly, yaw (when free) turned so that R n_f points along the measured normal
   in the horizontal plane, and the free linear DOFs t = z_P - R p: each proposal explains one
   contact exactly (``contact_proposals``).
2. Refinement (``rounds``): the ``keep`` best, ``copies`` Gaussian copies each at a spread
   halved every round (from ``spread``: m for linear DOFs, m over the bounding radius for
   angles), best kept.
   Poses whose target lies within ``beyond`` (twice the tolerance radius) of the estimate's
   score -inf: the survivors go to the modes away from the estimate.
3. The survivors rescored on the filter's own kernel; those within ``margin`` nats of the
   reference L_ref (the best of the estimate and the belief's poses within tolerance) are
   alternatives, one per cluster of targets within the tolerance radius of each other, best
   first.

Every pass is batched over candidates: one likelihood call of all candidates per logged move (the
only loops are over the evidence, the rounds and the at most ``keep`` survivors' clustering).
Counted work (``evidence_work``) is returned for the run's clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actsense.primitives.belief import ParticleBelief
from actsense.primitives.context import Evidence
from actsense.primitives.inference import ParticleFilter
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transforms import rotation_matrices, to_world_frame


@dataclass(frozen=True)
class Recheck:
    """Settings of the global re-check (module docstring).

    proposals : candidate poses of the first pass; keep : survivors refined per round
    copies : Gaussian copies of each survivor per round; rounds : refinement rounds
    spread : m, the first round's spread (angles: m over the bounding radius), halved per round
    margin : nats below L_ref a pose may explain the evidence and still be an alternative
    alternatives : at most this many distinct alternatives are returned
    kernel : the geometry kernel of the search ("grid": cheap; "exact"); the survivors are
             always rescored on the filter's own kernel
    beyond : m, an alternative's target lies farther than this from the estimate's (None: twice
             the tolerance radius); nearer poses are the belief's own spread, its tail's business
    """

    proposals: int = 2000
    keep: int = 64
    copies: int = 8
    rounds: int = 4
    spread: float = 0.01
    margin: float = 6.0
    alternatives: int = 8
    kernel: str = "grid"
    beyond: float | None = None

    def beyond_of(self, radius: float) -> float:
        """m: how far an alternative's target lies from the estimate's at least (``beyond``;
        None: twice the tolerance radius, the error a run must never end localized with)."""
        return 2.0 * radius if self.beyond is None else float(self.beyond)


def evidence_work(pf: ParticleFilter, kind: str, n: int, evidence) -> dict:
    """Counted work (kind -> units) of scoring n poses against ``evidence`` on kernel ``kind``:
    swept segments of every executed path, nearest queries of the contacts, particle rows."""
    segs = sum(max(len(e.obs.executed_path(e.move)) - 1, 0) for e in evidence)
    touches = sum(bool(e.obs.contact) for e in evidence)
    return {
        f"sweep_{kind}": float(n * segs),
        f"nearest_{kind}": float(n * touches),
        "filter_rows": float(n * len(evidence)),
    }


def usable_evidence(pf: ParticleFilter, space: ConfigurationSpace, evidence) -> list[Evidence]:
    """The (move, observation) pairs the filter accepts, cleaned as it cleans them (a refused
    observation never reached the belief either)."""
    probe = ParticleBelief(space, space.low[None].copy(), np.zeros(1))
    out = []
    for e in evidence:
        check = pf.check(probe, e.move, e.obs)
        if not check.refused:
            out.append(Evidence(e.move, check.observation))
    return out


def evidence_log_likelihood(pf: ParticleFilter, kind: str, poses: np.ndarray, evidence) -> np.ndarray:
    """(N,) L(x) = sum of the filter's log-likelihoods of every (move, observation) of ``evidence``
    (already cleaned: ``usable_evidence``) for (N, 6) full ``poses``, on kernel ``kind``."""
    total = np.zeros(poses.shape[0])
    for e in evidence:
        ll, _ = pf.measurement.log_likelihood(pf.model, kind, e.move, e.obs, poses, pf.probe_radius)
        total += ll
    return np.where(np.isnan(total), -np.inf, total)


def _surface_points(mesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points drawn uniformly on the mesh's surface (object frame, m) and (n, 3) their
    faces' unit normals."""
    area = np.asarray(mesh.area_faces, dtype=float)
    face = np.searchsorted(np.cumsum(area) / area.sum(), rng.uniform(size=n), side="right").clip(0, len(area) - 1)
    tri = np.asarray(mesh.triangles)[face]  # (n, 3, 3)
    u, v = rng.uniform(size=(2, n))
    s = np.sqrt(u)
    w = np.stack([1.0 - s, s * (1.0 - v), s * v], axis=1)
    return np.einsum("nk,nkc->nc", w, tri), np.asarray(mesh.face_normals)[face]


def contact_proposals(
    model, space: ConfigurationSpace, points: np.ndarray, normals: np.ndarray, n: int, rng: np.random.Generator
) -> np.ndarray:
    """(n, D) poses that each put a random surface point of ``model`` on one of the logged contacts.

    points, normals : (C, 3) world contact points z_P and unit normals z_n (C >= 1). The free
    angles are drawn uniformly over the space; a free yaw is turned so that the surface point's
    rotated face normal points along z_n in the horizontal plane (both at least 0.3 horizontal,
    else left as drawn); the free linear DOFs are z_P - R p, the fixed ones keep their values.
    """
    pick = rng.integers(len(points), size=n)
    z_p, z_n = points[pick], normals[pick]
    p, n_f = _surface_points(model.surface, n, rng)
    full = space.full_poses(space.sample_uniform(n, rng))  # (n, 6): free DOFs drawn, fixed ones set
    if "yaw" in space.dofs:
        tilted = full[:, 3:6].copy()
        tilted[:, 2] = 0.0
        n0 = np.einsum("nij,nj->ni", rotation_matrices(tilted), n_f)
        ok = (np.hypot(n0[:, 0], n0[:, 1]) > 0.3) & (np.hypot(z_n[:, 0], z_n[:, 1]) > 0.3)
        yaw = np.arctan2(z_n[:, 1], z_n[:, 0]) - np.arctan2(n0[:, 1], n0[:, 0])
        full[:, 5] = np.where(ok, yaw, full[:, 5])
    t = z_p - np.einsum("nij,nj->ni", rotation_matrices(full[:, 3:6]), p)
    for i, name in enumerate(("x", "y", "z")):
        if name in space.dofs:
            full[:, i] = t[:, i]
    return space.clip(space.from_full_poses(full))


def search(
    pf: ParticleFilter,
    space: ConfigurationSpace,
    evidence,
    settings: Recheck,
    rng: np.random.Generator,
    target: np.ndarray | None = None,
    centre: np.ndarray | None = None,
    beyond: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Steps 1-2 of the module docstring over ``evidence`` (cleaned) -> (the ``keep`` best poses
    (K, D), their L on the search's kernel (K,), counted work by kind). With ``target`` ((3,)
    object frame) and ``centre`` ((3,) world m), poses whose target lies within ``beyond`` m of
    ``centre`` score -inf: the search spends its survivors on the modes away from the estimate."""
    work: dict = {}

    def score(cands: np.ndarray, kind: str) -> np.ndarray:
        for k, u in evidence_work(pf, kind, len(cands), evidence).items():
            work[k] = work.get(k, 0.0) + u
        full = space.full_poses(cands)
        ll = evidence_log_likelihood(pf, kind, full, evidence)
        if target is None or centre is None:
            return ll
        near = np.linalg.norm(to_world_frame(target[None], full)[:, 0] - centre, axis=1) <= beyond
        return np.where(near, -np.inf, ll)

    contacts = [e.obs for e in evidence if e.obs.contact]
    n_on = settings.proposals // 2 if contacts else 0
    cands = space.sample_uniform(settings.proposals - n_on, rng)
    if n_on:
        pts = np.array([o.point for o in contacts], dtype=float)
        nrm = np.array([o.normal for o in contacts], dtype=float)
        cands = np.concatenate([cands, contact_proposals(pf.model, space, pts, nrm, n_on, rng)])
    ll = score(cands, settings.kernel)
    step = np.where(space.angular_mask, settings.spread / max(pf.model.bounding_radius, 1e-9), settings.spread)
    for r in range(settings.rounds):
        top = np.argsort(-ll, kind="stable")[: settings.keep]
        base = np.repeat(cands[top], settings.copies, axis=0)
        moved = space.clip(base + rng.normal(size=base.shape) * (step * 0.5**r)[None])
        cands = np.concatenate([cands[top], moved])
        ll = np.concatenate([ll[top], score(moved, settings.kernel)])
    top = np.argsort(-ll, kind="stable")[: settings.keep]
    return cands[top], ll[top], work


def distinct(targets: np.ndarray, order: np.ndarray, radius: float, most: int) -> np.ndarray:
    """Indices (into targets) of at most ``most`` poses, taken in ``order``, whose (3,) target
    lies farther than ``radius`` from every one taken before (one per cluster)."""
    taken: list[int] = []
    for i in order:  # at most ``keep`` survivors
        if len(taken) >= most:
            break
        if not taken or np.min(np.linalg.norm(targets[taken] - targets[i], axis=1)) > radius:
            taken.append(int(i))
    return np.asarray(taken, dtype=int)


def screen(
    pf: ParticleFilter,
    space: ConfigurationSpace,
    evidence,
    reference: np.ndarray,
    found: np.ndarray,
    target: np.ndarray,
    radius: float,
    settings: Recheck,
) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """Step 3 of the module docstring: (K, D) ``found`` poses and (R, D) ``reference`` poses (the
    estimate first, then the belief's poses within tolerance) scored on the filter's kernel over
    ``evidence`` (cleaned) -> (alternatives (A, D), their L (A,), L_ref, counted work by kind)."""
    both = np.concatenate([reference, found])
    work = evidence_work(pf, pf.geometry, len(both), evidence)
    ll = evidence_log_likelihood(pf, pf.geometry, space.full_poses(both), evidence)
    l_ref, ll = float(np.max(ll[: len(reference)])), ll[len(reference) :]
    centre = to_world_frame(target[None], space.full_poses(reference[:1]))[0, 0]
    tgt = to_world_frame(target[None], space.full_poses(found))[:, 0]
    far = np.linalg.norm(tgt - centre, axis=1) > settings.beyond_of(radius)
    far &= np.isfinite(ll) & (ll >= l_ref - settings.margin)  # a pose a logged move rules out is none
    order = np.flatnonzero(far)[np.argsort(-ll[far], kind="stable")]
    pick = distinct(tgt, order, radius, settings.alternatives)
    return found[pick], ll[pick], l_ref, work


def alternatives(
    pf: ParticleFilter,
    space: ConfigurationSpace,
    evidence,
    reference: np.ndarray,
    target: np.ndarray,
    radius: float,
    settings: Recheck,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """The global re-check (module docstring): ``search``, then ``screen``.

    evidence : the run's (move, observation) pairs (``RunContext.evidence``; cleaned here)
    reference : (R, D) the estimate first, then the belief's poses within tolerance: L_ref is
    the best of their L; target : (3,) object frame; radius : m, the tolerance radius
    -> (alternatives (A, D), their L (A,), L_ref, counted work by kind); none without evidence.
    """
    ev = usable_evidence(pf, space, evidence)
    if not ev:
        return np.zeros((0, space.dim)), np.zeros(0), 0.0, {}
    centre = to_world_frame(target[None], space.full_poses(reference[:1]))[0, 0]
    found, _, work = search(pf, space, ev, settings, rng, target, centre, settings.beyond_of(radius))
    alts, ll, l_ref, more = screen(pf, space, ev, reference, found, target, radius, settings)
    for k, u in more.items():
        work[k] = work.get(k, 0.0) + u
    return alts, ll, l_ref, work


__all__ = [
    "Recheck",
    "alternatives",
    "contact_proposals",
    "distinct",
    "evidence_log_likelihood",
    "screen",
    "search",
    "usable_evidence",
]
