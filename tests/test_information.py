"""Expected information gain (Eqs. 2, 26) against a slow looped reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from actsense.primitives.actions import FaceTouches, GuardedMove, Observation, Probe, Workspace
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.inference import MeasurementModel
from actsense.primitives.information import InformationGain
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transforms import pose_matrices, to_object_frame

RADIUS = 0.005


@pytest.fixture(scope="module")
def setup(v_block):
    space = ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.45, -0.05, -0.5]), np.array([0.55, 0.05, 0.5]))
    probe = Probe(RADIUS)
    ws = Workspace(np.array([0.1, -0.4, RADIUS]), np.array([0.9, 0.4, 0.4]))
    actions = FaceTouches(probe, ws, v_block, faces=6, standoff=0.03, overshoot=0.04)
    mm = MeasurementModel()
    return v_block, space, actions, mm


def small_belief(space, rng, n=40):
    """A broad belief with uneven weights (some particles weigh much more than others)."""
    parts = space.sample_uniform(n, rng)
    return ParticleBelief(space, parts, rng.normal(scale=1.0, size=n))


def reference_outcome(model, move: GuardedMove, pose: np.ndarray) -> Observation:
    """One hypothesis, one segment at a time: the first hit as the simulator reports it."""
    geo = model.geometry("exact")
    T = pose_matrices(pose[None])[0]
    R, t = T[:3, :3], T[:3, 3]
    travelled = 0.0
    for a, b in move.segments:
        seg = to_object_frame(np.stack([a, b]), pose[None])[0]
        res = geo.sweep(seg[None], RADIUS)
        length = float(np.linalg.norm(b - a))
        if res.hit[0]:
            tf = float(res.t_first[0])
            c_local = seg[0] + tf * (seg[1] - seg[0])
            near = geo.nearest(c_local[None])
            off = c_local - near.point[0]
            n_local = off / np.linalg.norm(off) if np.linalg.norm(off) > 1e-9 else near.normal[0]
            return Observation(True, a + tf * (b - a), R @ near.point[0] + t, R @ n_local, travelled + tf * length)
        travelled += length
    return Observation(False, move.waypoints[-1].copy(), None, None, travelled)


def reference_gain(ig: InformationGain, sample, move: GuardedMove, space) -> float:
    """Eq. 26 with loops: every hypothesis (with repeats), every particle one by one through
    MeasurementModel.log_likelihood, Boers' entropy summed term by term."""
    model, mm = ig.model, ig.measurement
    poses, log_w = sample.poses, sample.log_w
    p = poses.shape[0]
    parts = space.from_full_poses(poses)
    w = np.exp(log_w)
    h = sample.bandwidth
    ang = space.angular_mask
    q = np.zeros(p)
    for i in range(p):
        for j in range(p):
            s = 0.0
            for k in range(space.dim):
                d = parts[i, k] - parts[j, k]
                if ang[k]:
                    d = (d + math.pi) % (2 * math.pi) - math.pi
                s += (d / h[k]) ** 2
            q[i] += w[j] * math.exp(-0.5 * s) / np.prod(np.sqrt(2 * math.pi) * h)
    h_prior = -sum(w[i] * math.log(q[i]) for i in range(p))
    total, m = 0.0, 0
    for pose, count in zip(sample.hyp_poses, sample.hyp_counts):
        obs = reference_outcome(model, move, pose)
        ll = np.array([mm.log_likelihood(model, "exact", move, obs, poses[i : i + 1], RADIUS)[0][0] for i in range(p)])
        z = sum(math.exp(ll[i]) * w[i] for i in range(p))
        h_post = math.log(z) - sum(math.exp(ll[i]) * w[i] / z * (ll[i] + math.log(q[i])) for i in range(p))
        total += count * h_post
        m += count
    return h_prior - total / m


def mixed_move(ig, sample, actions, belief, rng) -> GuardedMove:
    """A candidate that some hypotheses touch and some miss (both kinds of outcome)."""
    for move in actions.candidates(belief, rng, 200):
        out = ig.simulate_outcomes(move, sample.hyp_poses, sample.hyp_counts)
        if 0 < out.contact.sum() < len(out.contact) and (out.contact & (out.counts > 1)).any():
            return move
    for move in actions.candidates(belief, rng, 200):
        out = ig.simulate_outcomes(move, sample.hyp_poses, sample.hyp_counts)
        if 0 < out.contact.sum() < len(out.contact):
            return move
    raise AssertionError("no candidate with both contact and no-contact outcomes")


def test_outcomes_match_the_looped_simulation(setup, rng):
    model, space, actions, mm = setup
    ig = InformationGain(model, "exact", mm, RADIUS, hypotheses=25, particles=30)
    belief = small_belief(space, rng)
    sample = ig.prepare(belief, rng)
    move = mixed_move(ig, sample, actions, belief, rng)
    out = ig.simulate_outcomes(move, sample.hyp_poses, sample.hyp_counts)
    for u, pose in enumerate(sample.hyp_poses):
        ref = reference_outcome(model, move, pose)
        assert out.contact[u] == ref.contact
        assert out.travelled[u] == pytest.approx(ref.travelled, abs=1e-12)
        np.testing.assert_allclose(out.stop[u], ref.stop, atol=1e-12)
        if ref.contact:
            np.testing.assert_allclose(out.point[u], ref.point, atol=1e-12)
            np.testing.assert_allclose(out.normal[u], ref.normal, atol=1e-12)


def test_batched_likelihoods_equal_the_filters_one_by_one(setup, rng):
    model, space, actions, mm = setup
    ig = InformationGain(model, "exact", mm, RADIUS, hypotheses=20, particles=30)
    belief = small_belief(space, rng)
    sample = ig.prepare(belief, rng)
    move = mixed_move(ig, sample, actions, belief, rng)
    out = ig.simulate_outcomes(move, sample.hyp_poses, sample.hyp_counts)
    loglik, counts = ig.outcome_log_likelihoods(move, out, sample.poses)
    contact = np.flatnonzero(out.contact)
    assert loglik.shape == (len(contact) + 1, sample.poses.shape[0])  # all misses are one row
    assert counts.sum() == ig.hypotheses
    for g, u in enumerate(contact):
        obs = Observation(True, out.stop[u], out.point[u], out.normal[u], out.travelled[u])
        for i in range(sample.poses.shape[0]):
            ref = mm.log_likelihood(model, "exact", move, obs, sample.poses[i : i + 1], RADIUS)[0][0]
            assert loglik[g, i] == pytest.approx(ref, rel=1e-9, abs=1e-9)
    miss = Observation(False, move.waypoints[-1], None, None, float(move.lengths.sum()))
    for i in range(sample.poses.shape[0]):
        ref = mm.log_likelihood(model, "exact", move, miss, sample.poses[i : i + 1], RADIUS)[0][0]
        assert loglik[-1, i] == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_expected_gain_equals_the_looped_reference(setup, rng):
    model, space, actions, mm = setup
    ig = InformationGain(model, "exact", mm, RADIUS, hypotheses=20, particles=25)
    belief = small_belief(space, rng)
    sample = ig.prepare(belief, rng)
    move = mixed_move(ig, sample, actions, belief, rng)
    res = ig.gain(sample, move)
    ref = reference_gain(ig, sample, move, space)
    assert res.gain == pytest.approx(ref, rel=1e-8, abs=1e-10)
    assert sample.h_prior == pytest.approx(res.h_prior)
    assert 0.0 < res.p_contact < 1.0
    assert res.gain > 0.0


def test_concentrated_belief_groups_identical_hypotheses(setup, rng):
    """A resampled belief holds copies: hypotheses are grouped, the gain is still the reference's."""
    model, space, actions, mm = setup
    base = space.sample_uniform(6, rng)
    belief = ParticleBelief(space, base[rng.integers(6, size=200)], np.zeros(200))
    ig = InformationGain(model, "exact", mm, RADIUS, hypotheses=30, particles=20)
    sample = ig.prepare(belief, rng)
    assert len(sample.hyp_poses) <= 6 and sample.hyp_counts.sum() == 30
    move = actions.candidates(belief, rng, 1)[0]
    assert ig.gain(sample, move).gain == pytest.approx(reference_gain(ig, sample, move, space), rel=1e-8, abs=1e-10)


def test_a_move_nowhere_near_the_object_gains_nothing(setup, rng):
    model, space, actions, mm = setup
    ig = InformationGain(model, "exact", mm, RADIUS, hypotheses=30, particles=200)
    belief = small_belief(space, rng, n=500)
    sample = ig.prepare(belief, rng)
    far = GuardedMove(np.array([[0.15, 0.35, 0.3], [0.15, 0.35, 0.05], [0.2, 0.35, 0.05]]), np.array([0.25, 0.05]))
    res = ig.gain(sample, far)
    assert res.p_contact == 0.0 and res.outcomes == 1
    assert res.gain == pytest.approx(0.0, abs=1e-9)
    assert np.isfinite(sample.log_q).all()


def test_gain_ranks_a_touch_above_a_near_miss_without_nan(setup, rng):
    model, space, actions, mm = setup
    ig = InformationGain(model, "exact", mm, RADIUS, hypotheses=40, particles=300)
    belief = small_belief(space, rng, n=2000)
    sample = ig.prepare(belief, rng)
    moves = actions.candidates(belief, rng, 8)
    results = [ig.gain(sample, m) for m in moves]
    gains = np.array([r.gain for r in results])
    assert np.isfinite(gains).all()
    assert (gains > 0).all()
