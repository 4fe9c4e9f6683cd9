"""primitives.logsumexp against scipy.special.logsumexp, bit for bit: the belief's log-weight
normalisation, the decision's kernel density and entropy use it, and the golden runs depend on
every bit of them."""

import numpy as np
import pytest
from scipy.special import logsumexp as scipy_logsumexp

from actsense.primitives.logsumexp import logsumexp


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return (
        a.shape == b.shape
        and a.dtype == b.dtype
        and np.array_equal(a, b, equal_nan=True)
        and np.array_equal(np.signbit(a), np.signbit(b))
    )


def _arrays(rng, count):
    for t in range(count):
        shape = [
            (int(rng.integers(1, 30000)),),
            (int(rng.integers(1, 40)), int(rng.integers(1, 2000))),
            (int(rng.integers(1, 6)), int(rng.integers(1, 8)), int(rng.integers(1, 300))),
        ][t % 3]
        a = rng.normal(size=shape) * rng.choice([1e-3, 1.0, 30.0, 700.0])
        if t % 5 == 0:
            a[rng.random(shape) < 0.3] = -np.inf
        if t % 7 == 0:
            a = np.round(a)  # ties at the maximum
        if t % 11 == 0:
            a[rng.random(shape) < 0.01] = np.nan
        if t % 13 == 0:
            a.flat[0] = np.inf
        if t % 17 == 0:
            a[...] = -np.inf
        yield a


def test_equal_to_scipy_bit_for_bit():
    rng = np.random.default_rng(0)
    checked = 0
    for a in _arrays(rng, 240):
        for axis in [None, *range(a.ndim), -1]:
            assert _same(logsumexp(a, axis=axis), scipy_logsumexp(a, axis=axis)), (a.shape, axis)
            checked += 1
    assert checked > 600


@pytest.mark.parametrize("a", [[], 3.0, [1, 2], [-np.inf, -np.inf], [np.nan, 0.0], [np.inf, 1.0], np.float32([1, 2])])
def test_edge_cases_as_scipy(a):
    assert _same(logsumexp(np.asarray(a)), scipy_logsumexp(np.asarray(a)))
