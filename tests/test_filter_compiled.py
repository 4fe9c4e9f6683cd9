"""The filter's weight arithmetic in compiled passes against the numpy code it replaces, bit for bit.

The golden runs reproduce every bit of a run, so each pass must give exactly what numpy gives:
``weighted_sum`` (numpy's summation order: pairwise for one column, the rows in turn for
more), ``MeasurementModel.touch_log_likelihood`` (the normal term's outlier mixture, the
log-likelihood and the squared Mahalanobis), ``systematic_resample`` and the regularised
filter's spread (``ParticleFilter._spread``), each against its ``*_numpy`` reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from actsense.primitives import belief as belief_mod
from actsense.primitives.belief import ParticleBelief, weighted_sum, weighted_sum_numpy
from actsense.primitives.geometry import compiled
from actsense.primitives.inference import (
    MeasurementModel,
    ParticleFilter,
    systematic_resample,
    systematic_resample_numpy,
)
from actsense.primitives.spaces import ConfigurationSpace

pytestmark = pytest.mark.skipif(
    not compiled.enabled(), reason="compiled loops disabled (ACTSENSE_NUMBA=0) or numba not importable"
)

SIZES = (1, 2, 7, 8, 9, 16, 17, 127, 128, 129, 257, 1000, 4099, 20000, 20001)


def _weights(rng, n, kind):
    if kind == "uniform":
        return np.full(n, 1.0 / n)
    if kind == "peaked":
        lw = rng.normal(size=n) * 30.0
        w = np.exp(lw - lw.max())
        return w / w.sum()
    w = rng.random(n)
    w[rng.random(n) < 0.3] = 0.0  # zero weights: runs of equal cumulative sums
    w[0] = max(w[0], 1e-3)
    return w / w.sum()


@pytest.mark.parametrize("cols", [1, 2, 3, 4, 6])
def test_weighted_sum_equals_numpy(cols):
    rng = np.random.default_rng(cols)
    for n in SIZES:
        for kind in ("uniform", "peaked", "random"):
            w = _weights(rng, n, kind)
            x = rng.normal(size=(n, cols)) * rng.uniform(0.01, 100.0)
            got = weighted_sum(w, x)
            assert got.shape == (cols,)
            np.testing.assert_array_equal(got, weighted_sum_numpy(w, x))


def test_weighted_sum_signed_zeros_and_other_layouts():
    # numpy sums from +0.0: a column of -0.0 sums to +0.0 (np.array_equal does not tell -0 from +0)
    for n, cols in ((5, 1), (300, 1), (5, 3), (300, 3)):
        got = weighted_sum(np.full(n, 1.0 / n), np.full((n, cols), -0.0))
        assert not np.signbit(got).any()
    rng = np.random.default_rng(3)
    w = _weights(rng, 500, "random")
    x = rng.normal(size=(500, 3))
    for v in (np.asfortranarray(x), x[:, :2], x[:, 1:2], x[::2].repeat(2, axis=0)):
        np.testing.assert_array_equal(weighted_sum(w, v), weighted_sum_numpy(w, v))


@pytest.mark.filterwarnings("ignore:invalid value encountered in logaddexp")  # the NaN edge, on purpose
@pytest.mark.parametrize("outlier", [0.0, 0.01, 0.3])
def test_touch_log_likelihood_equals_numpy(outlier):
    rng = np.random.default_rng(int(outlier * 100))
    mm = MeasurementModel(normal_outlier=outlier)
    for n in (1, 9, 5000, 40000):
        d = np.abs(rng.normal(size=n)) * rng.choice([1e-4, 5e-3, 0.05], size=n)
        dn = np.abs(rng.normal(size=n)) * rng.choice([1e-3, 0.1, 0.5, 2.0], size=n)
        log_free = np.where(rng.random(n) < 0.5, np.log1p(-mm.beta), np.log(rng.uniform(1e-3, 1.0, size=n)))
        if n > 8:  # the edges: a NaN residual, an exact floor, a -inf free term
            dn[0] = np.nan
            dn[1] = 0.0
            log_free[2] = -np.inf
            d[3] = 0.0
        ll, m2 = mm.touch_log_likelihood(log_free, d, dn)
        ref_ll, ref_m2 = mm.touch_log_likelihood_numpy(log_free, d, dn)
        np.testing.assert_array_equal(ll, ref_ll)
        np.testing.assert_array_equal(m2, ref_m2)
        # the decision's (P, U) rows, without m2
        shape = (n, 1) if n < 10 else (n // 10, 10)
        k = shape[0] * shape[1]
        ll2, none = mm.touch_log_likelihood(
            log_free[:k].reshape(shape), d[:k].reshape(shape), dn[:k].reshape(shape), m2=False
        )
        assert none is None and ll2.shape == shape
        np.testing.assert_array_equal(ll2, ref_ll[:k].reshape(shape))


@pytest.mark.parametrize("kind", ["uniform", "peaked", "random"])
def test_systematic_resample_equals_numpy(kind):
    rng = np.random.default_rng(7)
    for n in SIZES:
        with np.errstate(divide="ignore"):  # zero weights: log weight -inf
            log_w = np.log(_weights(rng, n, kind))
        for m in sorted({1, n, max(1, n // 3), 2 * n}):
            seed = int(rng.integers(1 << 30))
            got = systematic_resample(log_w, m, np.random.default_rng(seed))
            ref = systematic_resample_numpy(log_w, m, np.random.default_rng(seed))
            assert got.dtype == ref.dtype
            np.testing.assert_array_equal(got, ref)
    # weights whose cumulative sum passes 1 before its last entry (set to 1, below the one before)
    w = np.full(1000, 1.0 / 1000) * (1.0 + 1e-12)
    for seed in range(20):
        got = systematic_resample(np.log(w), 1000, np.random.default_rng(seed))
        np.testing.assert_array_equal(got, systematic_resample_numpy(np.log(w), 1000, np.random.default_rng(seed)))


def _space(dofs):
    lim = {"x": 0.1, "y": 0.1, "z": 0.05, "roll": 0.3, "pitch": 0.3, "yaw": np.pi}
    return ConfigurationSpace(
        "s", tuple(dofs), np.array([-lim[d] for d in dofs]), np.array([lim[d] for d in dofs]), {"z": 0.0}
    )


@pytest.mark.parametrize(
    "dofs", [("x", "y", "yaw"), ("yaw",), ("x", "y"), ("x",), ("x", "y", "z", "roll", "pitch", "yaw")]
)
def test_spread_equals_numpy(dofs, v_block, solid_rectangle):
    rng = np.random.default_rng(len(dofs))
    space = _space(dofs)
    for model in (v_block, solid_rectangle):
        pf = ParticleFilter(model, 0.005)
        for n in (1, 9, 1000, 20000):
            for kind in ("uniform", "peaked", "random"):
                with np.errstate(divide="ignore"):  # zero weights: log weight -inf, as the filter holds them
                    log_w = np.log(_weights(rng, n, kind))
                b = ParticleBelief(space, space.sample_uniform(n, rng), log_w)
                before = b.particles.copy()
                np.testing.assert_array_equal(pf._spread(b), pf._spread_numpy(b))
                np.testing.assert_array_equal(b.particles, before)  # the fold works on a copy
                sig = pf.jitter_sigma(b, b.particles)
                assert sig.shape == (len(dofs),) and np.all(np.isfinite(sig)) and np.all(sig >= 0)


def test_the_folding_path_is_exercised(solid_rectangle, v_block):
    # a part with a yaw symmetry folds its yaw (the fold's branch of the compiled pass runs)
    assert any(t > 0 for t in solid_rectangle.yaw_symmetries + v_block.yaw_symmetries)


def test_numpy_path_when_compiled_kernels_are_off(monkeypatch):
    rng = np.random.default_rng(1)
    w = _weights(rng, 300, "random")
    x = rng.normal(size=(300, 3))
    expected = weighted_sum(w, x)
    monkeypatch.setattr(belief_mod, "compiled_kernels_on", lambda: False)
    np.testing.assert_array_equal(weighted_sum(w, x), expected)


@pytest.mark.parametrize("segments", [1, 2, 3, 7, 8, 12])
def test_path_log_free_equals_numpy(segments):
    rng = np.random.default_rng(segments)
    mm = MeasurementModel()
    for n in (1, 9, 20000):
        hit = rng.random((n, segments)) < 0.4
        pen = np.where(hit, np.abs(rng.normal(size=(n, segments))) * rng.choice([0.0, 1e-4, 0.01], size=(n, 1)), 0.0)
        pen[rng.random((n, segments)) < 0.05] = -0.0
        got = mm.path_log_free(pen, hit)
        assert got.shape == (n,)
        np.testing.assert_array_equal(got, mm.path_log_free_numpy(pen, hit))
        # the penetration sums themselves, where they can differ from numpy's by the order
        if segments < 8:
            pen_sum, penetrated = compiled.path_terms(pen, hit)
            np.testing.assert_array_equal(pen_sum, pen.sum(axis=1))
            assert not np.signbit(pen_sum).any()  # sums from +0.0, as numpy's
            np.testing.assert_array_equal(penetrated, hit.any(axis=1) & (pen.sum(axis=1) > 0))


@pytest.mark.filterwarnings("ignore:invalid value encountered")  # the NaN and inf rows, on purpose
@pytest.mark.parametrize(
    "dofs", [("x", "y", "yaw"), ("yaw",), ("x", "y"), ("x", "y", "z", "roll", "pitch", "yaw"), ("x", "y", "z")]
)
def test_clip_equals_numpy_to_the_bit(dofs):
    """The compiled clip against numpy's, compared as bytes (so -0.0 against 0.0 and NaN
    payloads count): inside, outside, on the bounds, signed zeros, NaN and infinities."""
    space = _space(dofs)
    rng = np.random.default_rng(len(dofs))
    span = space.high - space.low
    for n in (1, 7, 20000):
        x = space.low + rng.uniform(-2.0, 3.0, size=(n, space.dim)) * span
        if n > 6:
            x[0], x[1] = space.low, space.high
            x[2] = 0.0
            x[3] = -0.0
            x[4] = np.nan
            x[5] = np.inf
            x[6] = -np.inf
        got, ref = space.clip(x), space.clip_numpy(x)
        assert got.dtype == ref.dtype and got.shape == ref.shape
        assert got.tobytes() == ref.tobytes()
    # a bound at zero: -0.0 clipped to it is numpy's +0.0
    half = ConfigurationSpace("h", ("x", "yaw"), np.array([0.0, 0.0]), np.array([0.1, 2 * np.pi]))
    x = np.array([[-0.0, -0.0], [0.0, 0.0], [-1e-300, -1e-300], [0.1, 2 * np.pi], [0.2, 7.0]])
    assert half.clip(x).tobytes() == half.clip_numpy(x).tobytes()


@pytest.mark.parametrize("dofs", [("x", "y", "yaw"), ("yaw",), ("x",), ("x", "y", "z", "roll", "pitch", "yaw")])
def test_jitter_equals_numpy_to_the_bit(dofs):
    """``space.jitter`` (the filter's noise added and the result clipped, one compiled pass)
    against numpy's ``clip_numpy(x + z * sig)``, as bytes: particles inside, outside and on the
    bounds, zero scales and signed zeros, NaN and infinite particles and noise."""
    space = _space(dofs)
    rng = np.random.default_rng(7 + len(dofs))
    span = space.high - space.low
    for n in (1, 9, 20000):
        x = space.low + rng.uniform(-0.5, 1.5, size=(n, space.dim)) * span
        z = rng.standard_normal(size=x.shape)
        sig = rng.uniform(0.0, 0.5, space.dim) * span
        if n > 8:
            x[0], x[1], x[2], x[3] = space.low, space.high, 0.0, -0.0
            z[2], z[3] = -0.0, 0.0
            x[4], z[5], x[6], z[7] = np.nan, np.nan, np.inf, -np.inf
            sig[0] = 0.0
        with np.errstate(invalid="ignore"):  # inf * 0 and inf % 2 pi are NaN, as intended
            got, ref = space.jitter(x, z, sig), space.clip_numpy(x + z * sig)
        assert got.dtype == ref.dtype and got.shape == ref.shape
        assert got.tobytes() == ref.tobytes()


def test_rotation_matrices_equal_numpy_to_the_bit():
    """The compiled nine products against numpy's, as bytes: random and large angles, each of
    roll and pitch alone, signed zeros, NaN and infinities (numpy's cosines feed both)."""
    from actsense.primitives.transforms import rotation_matrices, rotation_matrices_numpy

    rng = np.random.default_rng(7)
    for n in (2, 3, 17, 20000):
        rpy = rng.uniform(-4.0, 4.0, size=(n, 3))
        rpy[0] *= 1e6
        if n > 2:
            rpy[1] = [0.0, -0.0, 0.3]
            rpy[2] = [-0.0, 0.2, -0.0]
        if n > 16:
            rpy[3] = [np.nan, 0.1, 0.2]
            rpy[4] = [np.inf, -np.inf, 0.0]
            rpy[5, 1] = np.pi / 2
        with np.errstate(invalid="ignore"):
            got, ref = rotation_matrices(rpy), rotation_matrices_numpy(rpy)
        assert got.shape == ref.shape == (n, 3, 3) and got.dtype == ref.dtype
        assert got.tobytes() == ref.tobytes()
    # the strided rows of (N, 6) poses, as the frames pass them
    poses = rng.normal(size=(500, 6))
    assert rotation_matrices(poses[:, 3:6]).tobytes() == rotation_matrices_numpy(poses[:, 3:6]).tobytes()


@pytest.mark.parametrize("m", [1, 2, 3, 5, 9])
def test_frames_with_roll_or_pitch_equal_numpy_s_matmul_to_the_bit(m):
    """World points and directions into frames with roll and pitch: the compiled pass where it
    reproduces numpy's matmul here (``compiled.frame_order``), numpy's matmul where it does not;
    either way the bytes of (p - t) R, including signed zeros, NaN and infinities."""
    from actsense.primitives.transforms import object_frames, to_object_frame, vectors_to_object_frame

    rng = np.random.default_rng(m)
    poses = rng.normal(size=(3000, 6)) * [0.3, 0.3, 0.1, 0.4, 0.4, 2.0]
    frames = object_frames(poses)
    assert not frames.yaw_only
    pts = rng.normal(size=(m, 3)) * 0.1
    pts[0, 0] = -0.0
    if m > 2:
        pts[1] = [np.nan, 0.0, 1.0]
        pts[2, 2] = np.inf
    with np.errstate(invalid="ignore"):
        want_p = np.matmul(pts[None, :, :] - frames.t[:, None, :], frames.R)
        want_v = np.matmul(np.broadcast_to(pts[None, :, :], (len(frames), m, 3)), frames.R)
        got_p, got_v = to_object_frame(pts, frames), vectors_to_object_frame(pts, frames)
    assert got_p.shape == want_p.shape and got_p.tobytes() == want_p.tobytes()
    assert got_v.shape == want_v.shape and got_v.tobytes() == want_v.tobytes()


def test_the_frame_pass_orders_are_the_two_numpy_uses_here():
    """Each order of the frame pass is its own rounding (the fused one differs from the plain
    sums on random rows), so the check can tell which one numpy's matmul takes."""
    rng = np.random.default_rng(0)
    p, t, R = rng.normal(size=(4, 3)), rng.normal(size=(500, 3)), rng.normal(size=(500, 3, 3))
    fused, plain = np.empty((500, 4, 3)), np.empty((500, 4, 3))
    compiled._loops()._frame_rotate(p, t, R, True, fused)
    compiled._loops()._frame_rotate(p, t, R, False, plain)
    want = np.matmul(p[None] - t[:, None], R)
    assert np.allclose(fused, want, rtol=0, atol=1e-14) and np.allclose(plain, want, rtol=0, atol=1e-14)
    assert fused.tobytes() != plain.tobytes()
    assert compiled.frame_order(4, "points") in (True, False, None)


def test_the_filter_s_noise_is_rng_normal_s_draws():
    """predict and resample draw their noise with ``standard_normal``: the values ``rng.normal``
    gives for the same stream (but for a draw of exactly -0), and the stream left at the same
    place; and ``np.take`` of the resampled rows is plain indexing's copy."""
    for seed in range(5):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        for shape in ((20000, 3), (7, 6), (1, 1), (0, 3)):
            x, y = a.normal(size=shape), b.standard_normal(size=shape)
            assert x.tobytes() == y.tobytes()
        assert a.uniform() == b.uniform()
    rng = np.random.default_rng(9)
    parts = rng.normal(size=(5000, 4))
    idx = rng.integers(0, 5000, 5000)
    assert np.take(parts, idx, axis=0).tobytes() == parts[idx].tobytes()
