"""Verified localization: a confirming touch the estimate could fail, before "localized".

The stop rule (mass within the tolerance radius, the numerator of Eq. 28) trusts the belief. A
belief on a wrong mode that explains every touch so far can hold 97 % of its mass within 5 mm
and be 75 mm off (docs/trust.md, "Verified localization"). A confirming touch is a test the
estimate can fail: it is aimed where the estimate x^ and its alternatives predict different
outcomes, and passes only when the contact lands where x^ predicts, within the filter's noise:

    contact vs miss          as predicted under x^
    contact point            |(z_P - p^) . n^| <= k sigma_p         (Eq. 12's sigma_p)
    contact normal           ||z_n - n^||~     <= k sigma_n         (Eq. 13's sigma_n; the filter's
                                                                     friction allowance, ``normal_residual``)

with p^, n^ the contact point and normal predicted under x^ (noise-free, as the simulator reports
them: ``InformationGain.simulate_moves``), n^ also the predicted face's normal. x^ is the estimate
of the belief's heaviest mode in its angles (``mode_belief``): of a part symmetric under a half
turn the belief keeps two yaw modes, and their circular mean need not be either.

Which touch (``ConfirmSelector``): of the action space's candidates, the one whose test is most
discriminating: the most powerful among those whose false alarm is within ``false_alarm``,

    power(a) = P_alt[ test(a) fails ],   false(a) = P_in[ test(a) fails ],
    score(a) = power(a)        where false(a) <= false_alarm,
               -1 - false(a)   elsewhere (none qualifies: the least risky),

P_alt over the alternatives (up to ``hypotheses`` particles drawn by weight from the belief's
outer tail, whose target lies beyond the tolerance radius of the target estimate, and x^ shifted
by +-``shift`` 2^i, i < 4, along each DOF of the space: stand-ins for a wrong mode the belief no
longer holds, up to a part's width away), P_in over up to ``hypotheses`` particles drawn by weight from within the tolerance radius
(a failed test there would refute a pose that is within tolerance). Every outcome of every
candidate under every hypothesis is one batched sweep (``simulate_moves``); the test is applied
to the (G, H) outcomes at once, no loop over hypotheses or particles.

The stand-ins cannot hold a mode the belief lost, and touches on faces that mode shares with x^
rule every stand-in out and pass. With ``recheck`` (primitives/recheck.py) every decision also
searches the subtask's whole space against the run's evidence with the filter's measurement
model; poses that explain it within a margin of x^ and whose target lies beyond twice the
tolerance radius join the alternatives as global ones (touches aimed at them join the
candidates), and while one is not ruled out the power that scores a touch is its power against
those:

    power_g(a) = P_global[ test(a) fails ]  (alive global alternatives; the stand-ins' power
                                             breaks ties)

A touch counts only if it could have failed: a passed touch joins the streak only when its power
is at least ``min_power`` against the alive global alternatives, or above 0 against the stand-ins
when none is alive (``counts`` in the prediction). After ``patience`` decisions in a row without
such a touch, the touch fails whatever it observes (``untestable``, with the reason): the estimate
cannot be put to a test, and ``refuted`` says so.

The selector writes its prediction into ``Selection.info["confirm"]`` (JSON-able, logged); after
the touch the events ``confirmed`` / ``refuted`` read it and the observation (``verdict``). The
observation goes through the subtask's filter in either case, so a refuting touch is evidence.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from actsense.primitives.actions import ActionSpace, GuardedMove, Observation
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.context import RunContext
from actsense.primitives.inference import MeasurementModel, ParticleFilter, systematic_resample
from actsense.primitives.information import InformationGain
from actsense.primitives.recheck import Recheck, alternatives
from actsense.primitives.selection import ActionSelector, Selection, charge
from actsense.primitives.transforms import to_world_frame


#: The friction coefficient standing for "any": atan of it is 90 degrees to within 1e-4 degrees,
#: so the allowed arc ends at the reversed motion (``MeasurementModel.normal_residual``'s limit).
ANY_FRICTION = 1e6


@dataclass(frozen=True)
class Thresholds:
    """The acceptance test's bounds: point (m, along the predicted normal), normal (chord)."""

    point: float
    normal: float
    friction: float = 0.0
    normal_model: str = "arc"

    @classmethod
    def of(cls, mm: MeasurementModel, k: float, friction: str = "filter") -> "Thresholds":
        """The bounds for the filter ``mm`` at k sigmas. ``friction``: "filter" allows the normal
        the tilt of the filter's own mu; "any" (only where the filter models friction with the arc
        model) the whole arc from the face normal toward the reversed motion, whatever mu is: a
        probe with more friction than the filter assumes tilts its normals farther along that arc,
        which says nothing against the pose, while a wrong face still lies off the arc."""
        mu = mm.friction
        if friction == "any" and mu > 0 and mm.normal_model == "arc":
            mu = ANY_FRICTION
        return cls(k * mm.sigma_p, k * mm.sigma_n, mu, mm.normal_model)

    def normal_residual(self, z_n: np.ndarray, n_hat: np.ndarray, direction: np.ndarray | None) -> np.ndarray:
        """(N,) ||z_n - n~||: the filter's residual with its friction allowance."""
        mm = MeasurementModel(friction=self.friction, normal_model=self.normal_model)
        return mm.normal_residual(z_n, n_hat, direction if self.friction > 0 else None)


def fails(
    t: Thresholds,
    pred_contact: np.ndarray,
    pred_point: np.ndarray,
    pred_normal: np.ndarray,
    contact: np.ndarray,
    point: np.ndarray,
    normal: np.ndarray,
    direction: np.ndarray | None = None,
) -> np.ndarray:
    """Does the test fail? Broadcast over any leading shape S.

    pred_* : the prediction under x^ (S) bool, (S, 3) world m and unit normal (ignored where no
    contact is predicted); contact, point, normal : the outcome, same shapes; direction : (S, 3)
    unit motion at contact or None. -> (S,) bool: contact differs, or the point lies more than
    ``t.point`` from the predicted face's plane along its normal, or the normal residual exceeds
    ``t.normal``.
    """
    both = pred_contact & contact
    p_hat, n_hat = np.nan_to_num(pred_point), np.nan_to_num(pred_normal)
    z_p, z_n = np.nan_to_num(point), np.nan_to_num(normal)
    off = np.abs(np.einsum("...c,...c->...", z_p - p_hat, n_hat))
    shape = both.shape
    d = None if direction is None else np.broadcast_to(direction, shape + (3,)).reshape(-1, 3)
    dn = t.normal_residual(z_n.reshape(-1, 3), n_hat.reshape(-1, 3), d).reshape(shape)
    return (pred_contact != contact) | (both & ((off > t.point) | (dn > t.normal)))


def verdict(prediction: dict, obs: Observation) -> tuple[bool, str]:
    """The confirming touch's outcome against the logged prediction (``Selection.info["confirm"]``)
    -> (passed, why). A refused or NaN observation never passes; neither does any touch of a
    decision that found no test with power (its ``untestable`` reason, ``ConfirmSelector``)."""
    if prediction.get("untestable"):
        return False, prediction["untestable"]
    t = Thresholds(prediction["point_bound"], prediction["normal_bound"], prediction["friction"], prediction["model"])
    contact = bool(obs.contact)
    if contact and (obs.point is None or obs.normal is None):
        return False, "contact without a point or normal"
    point = np.asarray(obs.point if contact else [np.nan] * 3, dtype=float)
    normal = np.asarray(obs.normal if contact else [np.nan] * 3, dtype=float)
    if contact and not (np.all(np.isfinite(point)) and np.all(np.isfinite(normal))):
        return False, "contact with a non-finite point or normal"
    if contact:
        normal = normal / max(float(np.linalg.norm(normal)), 1e-12)
    p_hat = np.asarray(prediction["point"] if prediction["contact"] else [np.nan] * 3, dtype=float)
    n_hat = np.asarray(prediction["normal"] if prediction["contact"] else [np.nan] * 3, dtype=float)
    direction = None if prediction.get("direction") is None else np.asarray(prediction["direction"])[None]
    failed = fails(
        t,
        np.array([bool(prediction["contact"])]),
        p_hat[None],
        n_hat[None],
        np.array([contact]),
        point[None],
        normal[None],
        direction,
    )[0]
    if prediction["contact"] != contact:
        why = "contact where a miss was predicted" if contact else "a miss where contact was predicted"
    elif not contact:
        why = "a miss, as predicted"
    else:
        off = abs(float((point - p_hat) @ n_hat))
        why = f"point {1000 * off:.1f} mm off the predicted face (bound {1000 * t.point:.1f} mm)"
        dn = float(t.normal_residual(normal[None], n_hat[None], direction)[0])
        if dn > t.normal:
            why += f", normal {_chord_deg(dn):.1f} deg off what friction allows (bound {_chord_deg(t.normal):.1f} deg)"
    return (not bool(failed)), why


def _chord_deg(chord: float) -> float:
    """The angle (degrees) between two unit vectors whose difference has length ``chord``."""
    return float(np.degrees(2.0 * np.arcsin(min(chord / 2.0, 1.0))))


def shifted_poses(estimate: np.ndarray, space, shift: float, radius: float, scales: int = 4) -> np.ndarray:
    """(2 D scales, D) the estimate shifted by +-shift 2^i (m), i < scales, along each linear DOF and
    by +-shift 2^i / radius (rad) along each angular one (radius: the object's bounding radius, m),
    clipped into the space. The ladder reaches a look-alike mode a part's width away (a side face
    taken for a slot wall that faces the same way), where a touch on a face both poses share passes."""
    d = estimate.shape[0]
    step = np.where(space.angular_mask, shift / max(radius, 1e-9), shift)
    e = np.concatenate([np.eye(d) * (step * 2.0**i)[None, :] for i in range(scales)])
    return space.clip(np.concatenate([estimate[None] + e, estimate[None] - e]))


def mode_belief(belief: ParticleBelief, bins: int = 72) -> ParticleBelief:
    """The belief's heaviest mode in its angles: the particles within pi/2 of the weighted
    histogram's peak (``bins`` bins over the circle, smoothed over three) in every angular DOF.

    A part symmetric under a half turn keeps two antipodal yaw modes, and their circular mean
    (``ParticleBelief.estimate``) can lie anywhere between them while the target point, on the
    axis, is sure: a prediction under that mean would refute a right estimate. The mode's own
    estimate is one of the poses the belief holds. One histogram per angular DOF, vectorised over
    particles. -> a ParticleBelief over the same space (the whole belief without angles).
    """
    ang = np.flatnonzero(belief.space.angular_mask)
    if ang.size == 0:
        return belief
    w = belief.weights
    keep = np.ones(belief.n, bool)
    for j in ang:  # one histogram per angular DOF
        a = belief.particles[:, j]
        h = np.bincount(((np.mod(a + np.pi, 2 * np.pi)) * bins / (2 * np.pi)).astype(int) % bins, w, bins)
        h = h + np.roll(h, 1) + np.roll(h, -1)
        peak = -np.pi + (np.argmax(h) + 0.5) * 2 * np.pi / bins
        keep &= np.abs(np.mod(a - peak + np.pi, 2 * np.pi) - np.pi) < np.pi / 2
    if not keep.any():
        return belief
    return ParticleBelief(belief.space, belief.particles[keep], belief.log_w[keep])


def _draw(belief: ParticleBelief, mask: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """(<= m, D) distinct particles drawn by weight (systematic) among ``mask``; none if empty."""
    if m <= 0 or not mask.any():
        return belief.particles[:0]
    sub = np.flatnonzero(mask)
    idx = sub[systematic_resample(belief.log_w[sub], m, rng)]
    return np.unique(belief.particles[idx], axis=0)


class ConfirmSelector(ActionSelector):
    """The most discriminating confirming touch (see the module docstring), with its prediction.

    gain       : an ``InformationGain`` on the subtask's filter (its model, kernel and noise)
    target     : (3,) object-frame target point; radius : tolerance radius (m)
    candidates : moves drawn from the action space per decision; hypotheses : tail and inside
                 draws (each at most this many); k : the test's bound in sigmas; shift : m, the
                 synthetic alternatives' offset (None: twice the point bound, 2 k sigma_p); false_alarm : the
                 largest share of the inside draws a chosen touch may fail (a touch near an edge,
                 where a pose within tolerance meets another face, would refute a right estimate)
    pf         : the subtask's ``ParticleFilter``, for the global re-check (None: no re-check)
    recheck    : the re-check's settings (``primitives/recheck.py``; None: no re-check)
    aimed      : moves drawn from the action space aimed at each global alternative's pose
    min_power  : while an alternative of the global re-check stands, a passed touch counts towards
                 ``touches`` only when at least this share of those would have failed it; otherwise
                 only when one stand-in at least would have (a touch that could not fail never counts);
                 0: every passed touch counts, as before the bound (with ``recheck`` None, the
                 verification as it was without either)
    patience   : decisions in a row with no candidate of that power after which the touch of the
                 next decision fails whatever it observes (``untestable``): the estimate cannot be
                 put to a test, and the graph's ``refuted`` arc says so
    Compute per decision: one sweep of (G * H * K) segments and one nearest query of the contacts,
    H <= 2 hypotheses + 8 D + 1 + alternatives; the re-check's passes over the run's evidence;
    charged to ``ctx.clock`` as the kernel work it is.
    """

    def __init__(
        self,
        gain: InformationGain,
        target: np.ndarray,
        radius: float,
        candidates: int = 30,
        hypotheses: int = 32,
        k: float = 2.0,
        shift: float | None = None,
        touches: int = 2,
        false_alarm: float = 0.05,
        *,
        pf: ParticleFilter | None = None,
        recheck: Recheck | None = None,
        aimed: int = 10,
        min_power: float = 0.0,
        patience: int = 2,
        friction: str = "filter",
    ) -> None:
        self.gain = gain
        self.target = np.asarray(target, dtype=float)
        self.radius = float(radius)
        self.n = int(candidates)
        self.m = int(hypotheses)
        self.bounds = Thresholds.of(gain.measurement, float(k), friction)
        self.k = float(k)
        self.shift = 2.0 * self.bounds.point if shift is None else float(shift)
        self.touches = int(touches)
        self.false_alarm = float(false_alarm)
        self.pf = pf
        self.recheck = recheck if pf is not None else None
        self.aimed = int(aimed)
        self.min_power = float(min_power)
        self.patience = int(patience)

    def start_run(self) -> "ConfirmMemory":
        return ConfirmMemory()

    def enter_subtask(self, memory: "ConfirmMemory") -> "ConfirmMemory":
        return ConfirmMemory()  # a streak of passed touches starts over on every entry

    def _judge_last(self, ctx: RunContext, memory: "ConfirmMemory") -> None:
        """Move the previous confirming touch into the streak if it passed and counts (it had the
        power, ``min_power``); a passed touch without it leaves the streak as it is; a failure
        ends it."""
        pending, memory.pending = memory.pending, None
        last = ctx.evidence[-1] if ctx.evidence else None
        same = last is not None and pending is not None and last.move.waypoints.shape == pending[0].waypoints.shape
        if not (same and np.allclose(last.move.waypoints, pending[0].waypoints, rtol=0.0, atol=1e-9)):
            return
        if not verdict(pending[1], ctx.evidence[-1].obs)[0]:
            memory.streak.clear()
        elif pending[1].get("counts", True):
            memory.streak.append(pending)

    def hypotheses(
        self, belief: ParticleBelief, rng: np.random.Generator, found: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
        """-> (poses (1 + A + I + F, 6): the estimate of the belief's heaviest mode
        (``mode_belief``), A stand-in alternatives, I inside draws, the F global alternatives
        ``found`` ((F, D), the re-check's; None: none); is_alt (A + I + F,) bool; A's tail draws;
        is_global (A + I + F,) bool, the F)."""
        est = mode_belief(belief).estimate()
        pts = belief.target_points(self.target)
        inside = np.linalg.norm(pts - belief.target_estimate(self.target), axis=1) <= self.radius
        tail = _draw(belief, ~inside, self.m, rng)
        near = _draw(belief, inside, self.m, rng)
        shifted = shifted_poses(est, belief.space, self.shift, self.gain.model.bounding_radius)
        centre = to_world_frame(self.target[None], belief.space.full_poses(est[None]))[0, 0]
        moved = to_world_frame(self.target[None], belief.space.full_poses(shifted))[:, 0]
        shifted = shifted[
            np.linalg.norm(moved - centre, axis=1) > self.radius
        ]  # clipped into tolerance: no alternative
        found = belief.particles[:0] if found is None else found
        alt = np.concatenate([tail, shifted])
        poses = belief.space.full_poses(np.concatenate([est[None], alt, near, found]))
        is_alt = np.concatenate([np.ones(len(alt), bool), np.zeros(len(near), bool), np.ones(len(found), bool)])
        is_global = np.concatenate([np.zeros(len(alt) + len(near), bool), np.ones(len(found), bool)])
        return poses, is_alt, len(tail), is_global

    def caught(self, streak: list, poses: np.ndarray) -> tuple[np.ndarray, dict]:
        """(H,) bool: the hypotheses poses[1:] that a touch of the streak (passed, with its
        prediction) would have failed: alternatives already ruled out. -> (caught, work)."""
        out, work = np.zeros(poses.shape[0] - 1, bool), {}
        for move, pred in streak:
            contact, _, point, normal, _, swept = self.gain.simulate_moves(move.waypoints[None], poses[1:])
            for kind, units in swept.items():
                work[kind] = work.get(kind, 0.0) + units
            h = poses.shape[0] - 1
            p_hat = np.asarray(pred["point"] if pred["contact"] else [np.nan] * 3, dtype=float)
            n_hat = np.asarray(pred["normal"] if pred["contact"] else [np.nan] * 3, dtype=float)
            out |= fails(
                self.bounds,
                np.full(h, bool(pred["contact"])),
                np.broadcast_to(p_hat, (h, 3)),
                np.broadcast_to(n_hat, (h, 3)),
                contact[0],
                point[0],
                normal[0],
                np.broadcast_to(np.asarray(pred["direction"], dtype=float), (h, 3)),
            )
        return out, work

    def scores(
        self,
        moves: list[GuardedMove],
        poses: np.ndarray,
        is_alt: np.ndarray,
        caught: np.ndarray | None = None,
        is_global: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict]:
        """(G,) score of every move's test (module docstring); outcomes under poses[0] are the prediction.
        caught : (H,) bool, alternatives a passed touch of the streak already rules out (not counted
        in the power; None: none); is_global : (H,) bool, the global re-check's alternatives among
        is_alt (None: none). While a global alternative is not ruled out, the power that scores a
        move is its power against those (the stand-ins' power breaks ties); else against the
        stand-ins. -> (scores, {"power", "power_standins", "false_alarm", "prediction": (contact,
        point, normal) per move, "bad": (G, H) the test fails under poses[1:], "work"})."""
        inside = ~is_alt
        glob = np.zeros(len(is_alt), bool) if is_global is None else is_global
        stand = is_alt & ~glob
        alive = stand if caught is None else stand & ~caught
        alive = alive if alive.any() else stand  # every stand-in ruled out: count them all again
        alive_g = glob if caught is None else glob & ~caught
        g = len(moves)
        power, false, work = np.zeros(g), np.zeros(g), {}
        bad_all = np.zeros((g, len(is_alt)), bool)
        pc, pp, pn = np.zeros(g, bool), np.full((g, 3), np.nan), np.full((g, 3), np.nan)
        by_k: dict[int, list[int]] = {}  # moves batched by their number of waypoints
        for i, m in enumerate(moves):
            by_k.setdefault(len(m.waypoints), []).append(i)
        for idx in by_k.values():
            wps = np.stack([moves[i].waypoints for i in idx])  # (G', K+1, 3)
            contact, _, point, normal, _, swept = self.gain.simulate_moves(wps, poses)
            for kind, units in swept.items():
                work[kind] = work.get(kind, 0.0) + units
            direction = np.diff(wps, axis=1)[:, -1]  # the touch segment's direction (G', 3)
            direction = direction / np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
            h = poses.shape[0] - 1
            bad = fails(
                self.bounds,
                np.repeat(contact[:, :1], h, axis=1),
                np.repeat(point[:, :1], h, axis=1),
                np.repeat(normal[:, :1], h, axis=1),
                contact[:, 1:],
                point[:, 1:],
                normal[:, 1:],
                np.repeat(direction[:, None], h, axis=1),
            )  # (G', H)
            gi = np.asarray(idx)
            bad_all[gi] = bad
            power[gi] = bad[:, alive].mean(axis=1) if alive.any() else 0.0
            false[gi] = bad[:, inside].mean(axis=1) if inside.any() else 0.0
            pc[gi], pp[gi], pn[gi] = contact[:, 0], point[:, 0], normal[:, 0]
        within = false <= self.false_alarm + 1e-12
        if self.min_power > 0 and alive.sum() < stand.sum() and not (within & (power > 0)).any():
            # no touch could fail under a stand-in left standing: test them all again
            power = bad_all[:, stand].mean(axis=1)
        power_s = power
        if alive_g.any():
            power = bad_all[:, alive_g].mean(axis=1)
            score = np.where(false <= self.false_alarm + 1e-12, power + 1e-3 * power_s, -1.0 - false)
        else:
            score = np.where(false <= self.false_alarm + 1e-12, power, -1.0 - false)
        return score, {
            "power": power,
            "power_standins": power_s,
            "false_alarm": false,
            "prediction": (pc, pp, pn),
            "bad": bad_all,
            "work": work,
        }

    def _recheck(self, belief: ParticleBelief, poses: np.ndarray, is_alt: np.ndarray, ctx: RunContext, rng):
        """The global re-check's alternatives (``primitives/recheck.py``) over the run's evidence,
        with the estimate and the inside draws (poses[0], poses[1:][~is_alt]) as the reference
        -> ((F, D) alternatives, info for the log); charged to ``ctx.clock``."""
        if self.recheck is None or not ctx.evidence:
            return belief.particles[:0], {}
        space = belief.space
        ref = space.from_full_poses(np.concatenate([poses[:1], poses[1:][~is_alt]]))
        found, ll, l_ref, work = alternatives(
            self.pf, space, ctx.evidence, ref, self.target, self.radius, self.recheck, rng
        )
        charge(ctx.clock, work)
        info = {
            "global": int(len(found)),
            "l_ref": round(l_ref, 3) if np.isfinite(l_ref) else None,  # the log holds finite numbers only
            "l_global": [round(float(v), 3) for v in ll],
        }
        return found, info

    def select(self, belief, actions: ActionSpace, ctx: RunContext, rng, memory: "ConfirmMemory | None" = None):
        memory = ConfirmMemory() if memory is None else memory
        self._judge_last(ctx, memory)
        moves = actions.candidates(mode_belief(belief), rng, self.n)  # aimed at the mode's estimate
        if not moves:
            return Selection(None, 0)
        poses, is_alt, n_tail, _ = self.hypotheses(belief, rng)
        charge(ctx.clock, {"particles": float(3 * belief.n), "call": 1.0})
        found, global_info = self._recheck(belief, poses, is_alt, ctx, rng)
        if len(found):
            for alt in found:  # touches aimed at each alternative's faces, too (at most ``alternatives``)
                moves = moves + actions.candidates(
                    ParticleBelief(belief.space, alt[None], np.zeros(1)), rng, self.aimed
                )
            poses = np.concatenate([poses, belief.space.full_poses(found)])
            is_alt = np.concatenate([is_alt, np.ones(len(found), bool)])
        is_global = np.concatenate([np.zeros(len(is_alt) - len(found), bool), np.ones(len(found), bool)])
        caught, work = self.caught(memory.streak, poses)
        charge(ctx.clock, work)
        score, d = self.scores(moves, poses, is_alt, caught, is_global)
        charge(ctx.clock, d["work"])
        best = int(np.argmax(score))
        pc, pp, pn = d["prediction"]
        power = float(d["power"][best])
        alive_g = is_global & ~caught
        # a touch that passes rules out the alternatives it would have failed; one still standing
        # after the last touch of the streak needs one more
        standing = bool((alive_g & ~d["bad"][best]).any())
        # a passed touch counts only if it could have failed: with min_power against the global
        # alternatives while one stands, under at least one stand-in otherwise
        counts = (
            self.min_power <= 0
            or not is_alt.any()
            or (power >= self.min_power - 1e-12 if alive_g.any() else power > 0.0)
        )
        memory.powerless = 0 if counts else memory.powerless + 1
        index = len(memory.streak) + 1
        seg = moves[best].waypoints[-1] - moves[best].waypoints[-2]
        prediction = {
            "contact": bool(pc[best]),
            "point": np.round(pp[best], 6).tolist() if pc[best] else None,
            "normal": np.round(pn[best], 6).tolist() if pc[best] else None,
            "direction": np.round(seg / max(float(np.linalg.norm(seg)), 1e-12), 6).tolist(),
            "point_bound": self.bounds.point,
            "normal_bound": self.bounds.normal,
            "friction": self.bounds.friction,
            "model": self.bounds.normal_model,
            "index": index,  # this touch's place in the streak of passes
            "of": max(self.touches, index + 1) if standing else self.touches,  # passes in a row that confirm
        }
        if self.min_power > 0 or self.recheck is not None:
            prediction["counts"] = bool(counts)
            if memory.powerless >= self.patience:
                if alive_g.any():
                    short = f"power {self.min_power:g} against {int(alive_g.sum())} alternatives of the global re-check"
                else:
                    short = "any power against the stand-in alternatives"
                prediction["untestable"] = (
                    f"no confirming touch could fail: {memory.powerless} decisions in a row found no touch with "
                    f"{short} (best {power:.2f})"
                )
        memory.pending = (moves[best], prediction)
        return Selection(
            moves[best],
            len(moves),
            {
                "confirm": prediction,
                "power": power,
                "false_alarm": float(d["false_alarm"][best]),
                "alternatives": int(is_alt.sum()),
                "tail": n_tail,
                **global_info,
                "t_exec": float(actions.t_exec(moves[best], ctx.position)),
            },
        )


@dataclass
class ConfirmMemory:
    """A confirming selector's per-run memory: the touches that passed in a row in this entry of
    the subtask, each (move, prediction), the last touch chosen, not yet judged, and how many
    decisions in a row found no touch with the power to count (``min_power``)."""

    streak: list = field(default_factory=list)
    pending: tuple | None = None
    powerless: int = 0


def confirm_selector(pf: ParticleFilter, target, radius: float, **settings) -> ConfirmSelector:
    """A ``ConfirmSelector`` on the filter ``pf`` (same model, kernel and noise; its global
    re-check, when ``recheck`` is given, scores with ``pf`` too)."""
    return ConfirmSelector(InformationGain.from_filter(pf, 1, 1), target, radius, pf=pf, **settings)


__all__ = [
    "ConfirmMemory",
    "ConfirmSelector",
    "Thresholds",
    "confirm_selector",
    "fails",
    "mode_belief",
    "shifted_poses",
    "verdict",
]
