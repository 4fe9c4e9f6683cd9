"""act-reason's screening: the expected information of many guarded moves at once, from a
decision's hypotheses alone, to rank them before Eq. 26's full estimate (``InformationGain.gain``).

Eq. 26's reward is the mutual information of the pose and the observation,

    r(a) = H(x) - E_z[ H(x | z) ] = I(x; z) = H(z) - H(z | x),

so it can be estimated in the observation's space instead of the state's: each of the U
distinct hypotheses of the decision's sample predicts an observation (contact point and normal,
or no contact), the filter's noise makes each a density, and the information of the mixture
follows from the hypotheses' pairwise divergences (Kolchinsky & Tracey 2017, "Estimating mixture
entropy with pairwise distances"). No posterior over the P particles is formed, so the cost is
that of the outcomes alone: one vectorised sweep of every move's segments under every hypothesis
and one ``nearest`` query of the contact centres for all N moves, then (N, U, U) pair terms.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from actsense.primitives.actions import GuardedMove
from actsense.primitives.logsumexp import logsumexp

if TYPE_CHECKING:
    from actsense.primitives.information import GainSample, InformationGain


@dataclass
class ScreenResult:
    """Cheap expected information of N moves from the decision's hypotheses alone
    (``InformationGain.screen``).

    mi        : (N,) nats, I(x; z) estimated in measurement space (see ``screen``)
    p_contact : (N,) share of the M hypotheses under which each move touches
    travelled : (N, U) m along each move before it stops under each distinct hypothesis (its
                full length without contact); counts : (U,) how many of the M each stands for
    work      : counted work by kind, for a cost-model clock
    """

    mi: np.ndarray
    p_contact: np.ndarray
    travelled: np.ndarray
    counts: np.ndarray
    work: dict = field(default_factory=dict)


def pairwise_information(d: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Mutual information of a mixture from pairwise distances between its components.

    d : (N, U, U) Kullback-Leibler divergences between the observation densities of U
    hypotheses, for N moves; w : (U,) hypothesis weights summing to 1 -> (N,) nats,
    I ~ -sum_i w_i log sum_j w_j exp(-d_ij): the estimator of Kolchinsky & Tracey (2017,
    "Estimating mixture entropy with pairwise distances"; with the KL divergence an upper
    bound), exact when the components are identical (0) or far apart (the entropy of w).
    """
    return -np.einsum("u,nu->n", w, logsumexp(-d + np.log(w)[None, None, :], axis=2))


def screen(gain: "InformationGain", sample: "GainSample", moves: list[GuardedMove]) -> ScreenResult:
    """Expected information of every move at once, from the sample's hypotheses alone: a
    cheap ranking before Eq. 26's full estimate.

    r(a) of Eq. 26 is the mutual information I(x; z) of the state and the move's
    observation, which also equals H(z) - H(z | x): it can be estimated in the observation's
    space instead of the state's. Each distinct hypothesis predicts an observation
    (``InformationGain.simulate_moves``: one vectorised sweep of every move's segments under
    every hypothesis, one ``nearest`` query of the contact centres); the filter's noise makes each a density, and the mixture's
    information follows from the hypotheses' pairwise KL divergences
    (``pairwise_information``):
      both touch   (d_p^2 / sigma_p^2 + d_n^2 / sigma_n^2) / 2, d_p the distance of one
                   contact point from the other's tangent plane (the filter's point term
                   measures distance to the surface: sliding along a face tells nothing),
                   averaged both ways; d_n the normals' difference, less the friction cone's
                   width when the filter allows friction
      one touches  -log(alpha_min): what a miss costs a pose the path penetrates deeply
                   (the filter's alpha(l) floor)
      neither      0
    Unlike ``gain`` it leaves out the free-space evidence along the path and the posterior
    over the particles; its cost is that of the outcomes alone, a small share of
    ``gain``'s. -> ScreenResult.
    """
    hyp, counts = sample.hyp_poses, np.asarray(sample.hyp_counts)
    u, n = hyp.shape[0], len(moves)
    w = counts / counts.sum()
    mi, p_contact, travelled = np.zeros(n), np.zeros(n), np.zeros((n, u))
    work = {f"sweep_{gain.kind}": 0.0, f"nearest_{gain.kind}": 0.0, "pair_rows": float(n * u * u), "call": 1.0}
    by_k: dict[int, list[int]] = {}  # moves batched by their number of waypoints
    for i, m in enumerate(moves):
        by_k.setdefault(len(m.waypoints), []).append(i)
    for idx in by_k.values():
        wps = np.stack([moves[i].waypoints for i in idx])  # (G, K+1, 3)
        contact, _, point, normal, trav, swept = gain.simulate_moves(wps, hyp)
        for kind, units in swept.items():
            work[kind] += units
        point, normal = np.nan_to_num(point), np.nan_to_num(normal)  # no contact: not used, 0
        gi = np.asarray(idx)
        mi[gi] = pairwise_information(divergences(gain.measurement, contact, point, normal), w)
        p_contact[gi] = contact.astype(float) @ w
        travelled[gi] = trav
    return ScreenResult(mi, p_contact, travelled, counts, work)


def divergences(mm, contact: np.ndarray, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(G, U, U) KL divergences between the hypotheses' observation densities under the
    filter's noise (``MeasurementModel`` mm): see ``screen`` for the three cases.

    contact : (G, U) bool; point, normal : (G, U, 3) world m and unit vectors."""
    slack = 2.0 * np.sin(0.5 * np.arctan(mm.friction)) if mm.friction > 0 else 0.0  # the cone's chord
    pn = point @ normal.transpose(0, 2, 1)  # (G, U, U): p_i . n_j
    own = np.einsum("guc,guc->gu", point, normal)  # p_j . n_j
    to_plane = np.abs(pn - own[:, None, :])  # |(p_i - p_j) . n_j|
    d_p = 0.5 * (to_plane + to_plane.transpose(0, 2, 1))
    cos = np.clip(normal @ normal.transpose(0, 2, 1), -1.0, 1.0)
    d_n = np.maximum(np.sqrt(np.maximum(2.0 - 2.0 * cos, 0.0)) - slack, 0.0)  # |n_i - n_j|
    both = contact[:, :, None] & contact[:, None, :]
    one = contact[:, :, None] ^ contact[:, None, :]
    d = np.where(both, ((d_p / mm.sigma_p) ** 2 + (d_n / mm.sigma_n) ** 2) / 2.0, 0.0)
    return np.where(one, -np.log(mm.alpha_min), d)


__all__ = ["ScreenResult", "divergences", "pairwise_information", "screen"]
