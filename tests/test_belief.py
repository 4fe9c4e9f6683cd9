"""Belief invariants: normalised weights, ESS in [1, N], no NaN, mass and entropy by loops."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from actsense.primitives.belief import ParticleBelief, normalize_log_weights
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transforms import pose_matrices

SPACE = ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.4, -0.05, -0.5]), np.array([0.6, 0.05, 0.5]))

log_weights = arrays(
    np.float64,
    st.integers(1, 200),
    elements=st.one_of(st.floats(-1e6, 50), st.just(-np.inf), st.just(np.nan)),
)


@given(log_weights)
@settings(max_examples=200, deadline=None)
def test_normalized_weights_sum_to_one_and_never_nan(lw):
    out = normalize_log_weights(lw)
    assert not np.isnan(out).any()
    w = np.exp(out)
    assert w.sum() == pytest.approx(1.0, abs=1e-9)


@given(log_weights.filter(lambda a: a.size >= 2))
@settings(max_examples=100, deadline=None)
def test_ess_between_one_and_n(lw):
    b = ParticleBelief(SPACE, np.zeros((lw.size, 3)), lw)
    assert 1.0 - 1e-9 <= b.ess() <= lw.size + 1e-9


def test_all_ruled_out_gives_uniform_not_nan():
    b = ParticleBelief(SPACE, np.zeros((5, 3)), np.full(5, -np.inf))
    assert np.allclose(b.weights, 0.2)


def test_mass_within_matches_a_loop(rng):
    b = ParticleBelief(SPACE, SPACE.sample_uniform(500, rng), rng.normal(size=500))
    target = np.array([0.05, 0.02, 0.03])
    radius = 0.03
    w = b.weights
    pts = []
    for pose in b.poses():  # slow reference: one matrix per particle
        T = pose_matrices(pose[None])[0]
        pts.append(T[:3, :3] @ target + T[:3, 3])
    pts = np.array(pts)
    centre = sum(wi * p for wi, p in zip(w, pts))
    expected = sum(wi for wi, p in zip(w, pts) if np.linalg.norm(p - centre) <= radius)
    assert b.mass_within(target, radius) == pytest.approx(expected, abs=1e-12)


def test_entropy_of_uniform_belief_is_log_volume(rng):
    b = ParticleBelief.uniform(SPACE, 400_000, rng)
    volume = np.prod(SPACE.high - SPACE.low)
    # plug-in histogram estimator: biased low by about (cells - 1) / (2 N) (Miller-Madow)
    cells = np.prod((SPACE.high - SPACE.low) / SPACE.resolution)
    bias = (cells - 1) / (2 * b.n)
    assert b.entropy() == pytest.approx(np.log(volume) - bias, abs=0.01)


def test_entropy_drops_when_concentrated(rng):
    wide = ParticleBelief.uniform(SPACE, 5000, rng)
    narrow = ParticleBelief(SPACE, 0.5 + 0.001 * rng.normal(size=(5000, 3)) * [1, 1, 0], np.zeros(5000))
    assert narrow.entropy() < wide.entropy() - 3


def test_circular_estimate_of_yaw_across_pi():
    space = ConfigurationSpace("C", ("yaw",), np.array([-np.pi]), np.array([np.pi]))
    b = ParticleBelief(space, np.array([[np.pi - 0.1], [-np.pi + 0.1]]), np.zeros(2))
    assert abs(abs(b.estimate()[0]) - np.pi) < 1e-9


def test_derived_values_are_kept_per_belief_and_handed_out_read_only():
    """weights, poses, target points and the estimate are computed once per belief: the same
    values as a fresh belief's, read-only arrays, and a new field value drops them."""
    from actsense.primitives.spaces import ConfigurationSpace

    space = ConfigurationSpace("s", ("x", "y", "yaw"), np.array([0.0, 0.0, -np.pi]), np.array([0.1, 0.1, np.pi]))
    rng = np.random.default_rng(3)
    b = ParticleBelief(space, space.sample_uniform(500, rng), rng.normal(size=500))
    target = np.array([0.01, 0.02, 0.03])
    first = (b.weights, b.poses(), b.target_points(target), b.estimate(), b.entropy())
    assert b.weights is first[0] and b.poses() is first[1] and b.target_points(target) is first[2]
    for a in first[:3]:
        assert not a.flags.writeable
        with pytest.raises(ValueError):
            a[0] = 1.0
    est = b.estimate()
    est[0] = 99.0  # the estimate is a copy: changing it changes nothing kept
    assert b.estimate()[0] == first[3][0] != 99.0
    fresh = ParticleBelief(space, b.particles.copy(), b.log_w.copy())
    assert np.array_equal(fresh.weights, first[0]) and np.array_equal(fresh.estimate(), first[3])
    assert fresh.entropy() == first[4]
    other = target + 0.01
    assert not np.array_equal(b.target_points(other), first[2])  # kept per target
    b.log_w = np.zeros(500) - np.log(500)  # a new value: what was kept is dropped
    assert np.allclose(b.weights, 1.0 / 500) and not np.array_equal(b.weights, first[0])
    assert not np.array_equal(b.estimate(), first[3])
    import pickle

    copy = pickle.loads(pickle.dumps(b))
    assert "_derived" not in copy.__dict__ and np.array_equal(copy.estimate(), b.estimate())


@pytest.mark.parametrize("spread", [0.002, 0.05])
def test_entropy_counts_cells_as_the_unique_keys_do_to_the_bit(spread):
    """A shrunken belief's histogram counted straight into its cells gives the entropy the
    sorted unique keys give, bit for bit (zero weights, and a spread belief on the unique path)."""
    from actsense.primitives.spaces import ConfigurationSpace

    dofs = ("x", "y", "z", "roll", "pitch", "yaw")
    space = ConfigurationSpace("s", dofs, np.full(6, -0.5), np.full(6, 0.5))
    rng = np.random.default_rng(11)
    x = np.clip(rng.normal(scale=spread, size=(20000, 6)), -0.5, 0.5)
    lw = rng.normal(size=20000) * 3.0
    lw[::7] = -np.inf
    b = ParticleBelief(space, x, lw)
    idx = np.floor((b.particles - space.low) / space.resolution).astype(np.int64)
    idx -= idx.min(axis=0)
    dims = tuple(idx.max(axis=0) + 1)
    _, inverse = np.unique(np.ravel_multi_index(idx.T, dims), return_inverse=True)
    p = np.bincount(inverse.ravel(), weights=b.weights)
    p = p[p > 0]
    want = float(-np.sum(p * np.log(p)) + np.sum(np.log(space.resolution)))
    assert (np.prod(np.array(dims, float)) <= 4 * 20000) == (spread < 0.01)  # both paths taken
    assert b.entropy() == want


@pytest.mark.parametrize("dofs", [("x", "y", "yaw"), ("x", "y", "z", "roll", "pitch", "yaw"), ("z", "roll")])
def test_full_poses_are_c_contiguous_and_in_pose_order(dofs):
    """The compiled passes take C-contiguous rows (anything else is copied first), so full poses
    come out that way, whatever DOFs the space has."""
    from actsense.primitives.spaces import DOF_NAMES, ConfigurationSpace

    space = ConfigurationSpace("s", dofs, np.full(len(dofs), -0.3), np.full(len(dofs), 0.3))
    x = space.sample_uniform(50, np.random.default_rng(0))
    poses = space.full_poses(x)
    assert poses.shape == (50, 6) and poses.flags.c_contiguous and poses.dtype == np.float64
    for j, name in enumerate(dofs):
        assert np.array_equal(poses[:, DOF_NAMES.index(name)], x[:, j])
    assert not np.shares_memory(poses, x)


def test_a_reweighted_belief_carries_only_what_depends_on_the_particles():
    from actsense.primitives.spaces import ConfigurationSpace

    dofs = ("x", "y", "z", "roll", "pitch", "yaw")
    space = ConfigurationSpace("s", dofs, np.full(6, -0.2), np.full(6, 0.2))
    rng = np.random.default_rng(5)
    b = ParticleBelief(space, space.sample_uniform(400, rng), np.zeros(400))
    target = np.array([0.01, 0.0, 0.02])
    poses, frames, pts, w, est = b.poses(), b.frames(), b.target_points(target), b.weights, b.estimate()
    raw = rng.normal(size=400)
    r = b.reweighted(raw)
    assert r.poses() is poses and r.frames() is frames and r.target_points(target) is pts
    assert r.weights is not w and not np.array_equal(r.estimate(), est)
    fresh = ParticleBelief(space, b.particles.copy(), raw.copy())
    assert fresh.target_points(target).tobytes() == pts.tobytes()
    assert fresh.estimate().tobytes() == r.estimate().tobytes()


def test_equal_weights_skip_a_normalising_pass_that_would_change_nothing():
    """``equally_weighted`` (resampling, a uniform draw) and ``moved`` (a prediction) give the
    log-weights the normalising constructor gives, to the bit, for every N tried."""
    from actsense.primitives.spaces import ConfigurationSpace

    space = ConfigurationSpace("s", ("x", "y", "yaw"), np.array([-0.1, -0.1, -np.pi]), np.array([0.1, 0.1, np.pi]))
    rng = np.random.default_rng(4)
    skipped = 0
    for n in [*range(1, 400), 999, 1000, 1024, 4096, 20000, 65537, 240000]:
        x = space.sample_uniform(n, rng)
        want = ParticleBelief(space, x, np.full(n, -np.log(n)))
        got = ParticleBelief.equally_weighted(space, x)
        assert got.log_w.view(np.uint64).tolist() == want.log_w.view(np.uint64).tolist(), n
        skipped += bool(got.__dict__.get("_derived", {}).get("equal_weights"))
        moved = got.moved(x + 0.001)
        assert np.array_equal(moved.log_w.view(np.uint64), want.log_w.view(np.uint64))
        assert np.array_equal(moved.weights, want.weights)
    assert skipped > 300  # the pass is skipped for most N (the rest take the normalising path)
    weighted = ParticleBelief(space, x, rng.normal(size=len(x)))
    moved = weighted.moved(x + 0.001)  # unequal weights: normalised as the constructor does
    assert np.array_equal(moved.log_w, ParticleBelief(space, x + 0.001, weighted.log_w).log_w)
    assert "equal_weights" not in moved.__dict__.get("_derived", {})
