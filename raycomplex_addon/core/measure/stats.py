"""Confidence intervals for heavy-tailed per-ray counts.

Rays of one scene are independent given the scene, but N_I is heavy-tailed (the provocative count
grows like R^3 with an exponential R), so the plain standard error of the mean is unreliable for a
few thousand rays.  We use batch means: the rays, in order, are split into ``BATCHES`` equal batches
whose means are close to normal by the central limit theorem even when single counts are not; the
half-width is t_{0.975, B-1} * sd(batch means) / sqrt(B).  Below 2 B values, each value is its own
batch (B = m).  Across independent scenes (seeds), pass one mean per scene to ``mean_ci``.
"""
from __future__ import annotations

import math

import numpy as np

BATCHES = 30
# two-sided 95 % Student-t quantiles t_{0.975, dof} for small dof; 1.96 beyond the table
_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262,
         10: 2.228, 11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120, 17: 2.110,
         18: 2.101, 19: 2.093, 20: 2.086, 21: 2.080, 22: 2.074, 23: 2.069, 24: 2.064, 25: 2.060,
         26: 2.056, 27: 2.052, 28: 2.048, 29: 2.045, 30: 2.042, 40: 2.021, 60: 2.000, 120: 1.980}


def t975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom (table; 1.96 beyond 120)."""
    if dof < 1:
        return math.inf
    for k in sorted(_T975):
        if dof <= k:
            return _T975[k] if dof == k else _T975[max(j for j in _T975 if j <= dof)]
    return 1.96


def mean_ci(x, batches: int = BATCHES) -> tuple[float, float]:
    """Mean of ``x`` and its 95 % confidence half-width by batch means (see the module docstring)."""
    x = np.asarray(x, dtype=float)
    m = x.size
    if m == 0:
        return math.nan, math.nan
    mean = float(x.mean())
    if m == 1:
        return mean, math.inf
    b = batches if m >= 2 * batches else m
    means = np.array([part.mean() for part in np.array_split(x, b)])
    return mean, float(t975(b - 1) * means.std(ddof=1) / math.sqrt(b))


def prefix_mean_ci(csum: np.ndarray, m: int, batches: int = BATCHES) -> tuple[float, float]:
    """:func:`mean_ci` of the first ``m`` of integer counts x, from their running sums ``csum``
    (``csum[i]`` = x[0] + ... + x[i-1], int64): O(batches) instead of O(m), for a measure loop that
    checks its growing prefix every block.  The batches are :func:`mean_ci`'s (np.array_split: the
    first m % B one longer) and, the sums being exact integers below 2^53, the means are the same
    bits as its float sums give."""
    if m == 0:
        return math.nan, math.nan
    mean = float(int(csum[m]) / m)
    if m == 1:
        return mean, math.inf
    b = batches if m >= 2 * batches else m
    counts = np.full(b, m // b, dtype=np.int64)
    counts[: m % b] += 1
    ends = np.cumsum(counts)
    means = (csum[ends] - csum[ends - counts]).astype(float) / counts
    return mean, float(t975(b - 1) * means.std(ddof=1) / math.sqrt(b))
