"""log sum exp over real arrays: ``scipy.special.logsumexp``'s arithmetic in fewer passes.

scipy's function (1.17) pays for array-API dispatch, copies the input twice and always computes
a second, unshifted ``log(sum(exp(a)))`` that it only uses where the shifted result is not
finite. This module does the same operations in the same order on the same shapes, so the
result is bit for bit scipy's (``tests/test_logsumexp.py`` compares them), and computes the
unshifted fallback only where it is used:

    a_max = max(a);  m = count(a == a_max);  s = sum(exp(a' - a_max)) / m  (a' = a, maxima -> -inf)
    out   = log1p(s) + log(m) + a_max,  where not finite: log(sum(exp(a)))
"""

from __future__ import annotations

import numpy as np


def logsumexp(a: np.ndarray, axis: int | None = None) -> np.ndarray | np.float64:
    """log(sum(exp(a))) over ``axis`` (None: every element) of a real array, as
    ``scipy.special.logsumexp(a, axis=axis)`` computes it (no ``b``, no ``keepdims``)."""
    a = np.asarray(a)
    if not np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    if a.ndim == 0:
        a = a.reshape(1)
    axes = tuple(range(a.ndim)) if axis is None else (int(axis) % a.ndim,)
    if a.size == 0:
        shape = list(a.shape)
        for k in axes:
            shape[k] = 1
        out = np.full(shape, -np.inf, dtype=a.dtype)
    else:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            a_max = np.max(a, axis=axes, keepdims=True)
            is_max = a == a_max
            m = np.sum(is_max, axis=axes, keepdims=True, dtype=a.dtype)
            s = np.sum(np.exp(np.where(is_max, -np.inf, a) - a_max), axis=axes, keepdims=True, dtype=a.dtype)
            s = np.where(s == 0, s, s / m)
            out = np.log1p(s) + np.log(m) + a_max
            finite = np.isfinite(out)
            if not finite.all():
                out = np.where(finite, out, np.log(np.sum(np.exp(a), axis=axes, keepdims=True)))
    out = np.squeeze(out, axis=axes)
    return out[()] if out.ndim == 0 else out


__all__ = ["logsumexp"]
