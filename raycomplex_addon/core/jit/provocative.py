"""The provocative algorithm compiled (section 5.1): per ray, the spheres in centre-distance order, rays
in parallel chunks (``runtime.parallel_for``).

The walk of :meth:`..algorithms.provocative.Provocative._intersect` one ray at a time: blocks of
``BLOCK`` spheres through the conservative eye filter, the exact kernel on the survivors, and the ray
retired before block k0 once its best hit lies below ``suffix_min[k0] - stop_margin``.  The NumPy
code retires rays only at its chunk ends; the answers are the same bits because, by that margin, a
sphere starting beyond the best hit plus the margin cannot return a t at or below it (the spheres
one walk tests and the other does not change nothing): docs/algorithms/provocative.md.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .sphere import closer, pair_hit, row3


BLOCK = 8  # spheres filtered per step: one stop check, one branch on "any survivor", a SIMD loop


@njit(inline="always", cache=True)
def _count_at_most(a, x):
    """``np.searchsorted(a, x, side="right")`` for ascending ``a``, by bisection with NumPy's order (NaN
    after every number): the same count; NumPy's generic searchsorted costs about a second of compile."""
    lo, hi = 0, a.size
    while lo < hi:
        mid = (lo + hi) >> 1
        v = a[mid]
        if x < v or (v != v and x == x):
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def intersect(lo, hi, o, d, dk, c, r, o_s, d_s, c_s, r_s, single, cx, cy, cz, w, b_min, filter_margin, order, own,
              suffix_min, stop_margin, t_out, i_out, k_out, tests_out):
    """First hits of rays lo .. hi - 1 of (o, d) (m, 3) from the eye among the spheres in test order (c (n, 3), r (n,),
    ``order[k]`` the scene index of position k), skipping sphere ``own[q]``.  ``dk`` (m, 3) the float64
    directions and ``cx``, ``cy``, ``cz`` (the centres relative to the eye, one array per axis),
    ``w``, ``b_min``, ``filter_margin`` the filter's terms (:func:`..geometry.kernel.eye_filter_terms`);
    writes t, index, the order position of the hit and N_I: the spheres whose ``suffix_min`` lies at
    or below t (at least up to the hit), as :meth:`..algorithms.provocative.Provocative._intersect_numba`
    counted it with one NumPy pass (the same exact comparisons).  One chunk of ``runtime.parallel_for``.
    The exact test in float64 (o, d, c, r) or, ``single``, in float32 (o_s, d_s, c_s, r_s): one compiled
    signature serves both dtypes (the unused arrays are empty), both tests in one compile."""
    n = order.shape[0]
    smin = suffix_min[:n]
    keep = np.empty(BLOCK, np.bool_)
    for q in range(lo, hi):
        ox, oy, oz = row3(o, q, not single)
        dx, dy, dz = row3(d, q, not single)
        sx, sy, sz = row3(o_s, q, single)
        vx, vy, vz = row3(d_s, q, single)
        ex, ey, ez = dk[q, 0], dk[q, 1], dk[q, 2]
        best_t, best_i, best_k = np.inf, -1, -1
        for k0 in range(0, n, BLOCK):
            if best_t < suffix_min[k0] - stop_margin:
                break  # every sphere from k0 on starts beyond the best hit, rounding included
            k1 = min(k0 + BLOCK, n)
            any_kept = False
            for k in range(k0, k1):  # the filter, branch-free ("behind the eye" is a coin toss)
                b = ex * cx[k] + ey * cy[k] + ez * cz[k]
                kept = (b >= b_min[k]) & (b * b + w[k] >= -filter_margin)
                keep[k - k0] = kept
                any_kept |= kept
            if not any_kept:
                continue
            for k in range(k0, k1):
                if keep[k - k0]:
                    j = order[k]
                    if j != own[q]:
                        if single:
                            t = pair_hit(sx, sy, sz, vx, vy, vz, c_s[k, 0], c_s[k, 1], c_s[k, 2], r_s[k])
                        else:
                            t = pair_hit(ox, oy, oz, dx, dy, dz, c[k, 0], c[k, 1], c[k, 2], r[k])
                        if closer(t, j, best_t, best_i):
                            best_t, best_i, best_k = t, j, k
        t_out[q], i_out[q], k_out[q] = best_t, best_i, best_k
        tests_out[q] = max(_count_at_most(smin, best_t), best_k + 1)
