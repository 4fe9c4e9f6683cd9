"""The likelihood terms' compiled passes against their numpy references, bit for bit.

The golden runs reproduce every bit of a run, so each compiled pass must give exactly what
the numpy code it replaces gives (``MeasurementModel.normal_residual_numpy`` and the numpy
paths of ``transforms``); a per-row loop with ``math`` checks the arc model's geometry too.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from actsense.primitives.geometry import compiled
from actsense.primitives.inference import MeasurementModel

pytestmark = pytest.mark.skipif(
    not compiled.enabled(), reason="compiled loops disabled (ACTSENSE_NUMBA=0) or numba not importable"
)


def _unit(x):
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _normals(rng, n, spread):
    """(z_n, n*, d): measured normals about face normals, motion directions; a third of the
    motions along the face normal (no tangent part: the u = 0 branch and arctan2 of +-0) and a
    fifth of the measured normals equal to the face's."""
    nf = _unit(rng.normal(size=(n, 3)))
    z = _unit(nf + rng.normal(size=(n, 3)) * spread)
    d = _unit(rng.normal(size=(n, 3)))
    d[: n // 3] = nf[: n // 3] * rng.choice([-1.0, 1.0], size=(n // 3, 1))
    z[n - n // 5 :] = nf[n - n // 5 :]
    return z, nf, d


@pytest.mark.parametrize("friction", [0.0, 0.3, 1.5])
@pytest.mark.parametrize("spread", [0.01, 0.3, 3.0])
def test_normal_residual_equals_numpy_bit_for_bit(friction, spread):
    rng = np.random.default_rng(int(friction * 10 + spread * 100))
    mm = MeasurementModel(friction=friction)
    for n in (1, 7, 5000, 40000):
        z, nf, d = _normals(rng, n, spread)
        np.testing.assert_array_equal(mm.normal_residual(z, nf, d), mm.normal_residual_numpy(z, nf, d))


def test_normal_residual_strided_and_read_only_inputs():
    rng = np.random.default_rng(5)
    z, nf, d = _normals(rng, 3000, 0.3)
    wide = np.concatenate([z, nf], axis=1)  # strided views
    nf.setflags(write=False)
    mm = MeasurementModel(friction=0.3)
    expected = mm.normal_residual_numpy(wide[:, :3], nf, d)
    np.testing.assert_array_equal(mm.normal_residual(wide[:, :3], nf, d), expected)


def _arc_loop(z, n, d, mu):
    """The arc model row by row: n rotated toward the reversed motion's tangent part by the
    angle in [0, min(atan mu, angle(n, -d))] that comes nearest z."""
    out = np.empty(len(z))
    for i in range(len(z)):
        w = -d[i]
        t = w - np.dot(w, n[i]) * n[i]
        st = math.sqrt(float(np.dot(t, t)))
        u = t / st if st > 1e-9 else np.zeros(3)
        limit = min(math.atan(mu), math.atan2(st, float(np.dot(w, n[i]))))
        phi = min(max(math.atan2(float(np.dot(z[i], u)), float(np.clip(np.dot(z[i], n[i]), -1, 1))), 0.0), limit)
        out[i] = float(np.linalg.norm(z[i] - (math.cos(phi) * n[i] + math.sin(phi) * u)))
    return out


def test_arc_model_against_a_looped_reference():
    rng = np.random.default_rng(7)
    z, nf, d = _normals(rng, 400, 0.5)
    got = MeasurementModel(friction=0.4).normal_residual(z, nf, d)
    np.testing.assert_allclose(got, _arc_loop(z, nf, d, 0.4), rtol=0, atol=1e-12)
    # the comparison can fail: no friction allowance gives other residuals on these rows
    assert np.max(np.abs(_arc_loop(z, nf, d, 0.0) - got)) > 1e-3


def test_compiled_terms_add_no_version_after_warm_up():
    """warm_up compiles the normal term's passes with the types the filter calls them with."""
    compiled.warm_up()
    loops = compiled._loops()
    names = ("_arc_prepare", "_arc_finish", "_chord")
    before = {k: len(getattr(loops, k).signatures) for k in names}
    assert all(v == 1 for v in before.values()), before
    rng = np.random.default_rng(3)
    z, nf, d = _normals(rng, 50, 0.3)
    nf.setflags(write=False)
    MeasurementModel(friction=0.3).normal_residual(z, nf, d)
    MeasurementModel(friction=0.0).normal_residual(z, nf[::-1], d)
    assert {k: len(getattr(loops, k).signatures) for k in names} == before
