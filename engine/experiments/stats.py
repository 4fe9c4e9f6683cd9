"""Confidence intervals for the summaries: t-based for means, Wilson score for rates (95 %)."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats


def mean_ci(values, level: float = 0.95) -> tuple[float | None, float | None]:
    """(mean, half-width of the t interval); half-width None below two values."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return None, None
    mean = float(v.mean())
    if v.size < 2:
        return mean, None
    sem = float(v.std(ddof=1)) / math.sqrt(v.size)
    return mean, float(stats.t.ppf(0.5 + level / 2, v.size - 1) * sem)


def wilson(successes: int, n: int, level: float = 0.95) -> tuple[float | None, float | None]:
    """Wilson score interval (lo, hi) of a success rate; (None, None) for n = 0."""
    if n <= 0:
        return None, None
    z = float(stats.norm.ppf(0.5 + level / 2))
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def diff_ci(a, b, level: float = 0.95) -> tuple[float | None, float | None]:
    """(mean(a) - mean(b), half-width of Welch's t interval); half-width None if either side
    has fewer than two values."""
    a = np.asarray([x for x in a if x is not None], dtype=float)
    b = np.asarray([x for x in b if x is not None], dtype=float)
    if a.size == 0 or b.size == 0:
        return None, None
    d = float(a.mean() - b.mean())
    if a.size < 2 or b.size < 2:
        return d, None
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = math.sqrt(va + vb)
    if se == 0:
        return d, 0.0
    dof = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    return d, float(stats.t.ppf(0.5 + level / 2, dof) * se)
