"""Small statistics for reports: intervals a claim can stand on (pure functions)."""
from __future__ import annotations

import math

import numpy as np
from scipy import stats as _st


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float] | None:
    """The Wilson score interval of a share k / n (None when n = 0): unlike the normal one it
    stays inside [0, 1] and is honest at shares near 0 or 1 and small n."""
    if n <= 0:
        return None
    z = float(_st.norm.ppf(0.5 + confidence / 2.0))
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2.0 * n)) / d
    h = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def mean_interval(values, confidence: float = 0.95) -> tuple[float, float, float] | None:
    """(mean, low, high): Student's t interval of the mean (None for no values; the interval
    is the mean itself for one value)."""
    x = np.asarray(list(values), dtype=float)
    if x.size == 0:
        return None
    m = float(x.mean())
    if x.size < 2:
        return m, m, m
    h = float(_st.t.ppf(0.5 + confidence / 2.0, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return m, m - h, m + h
