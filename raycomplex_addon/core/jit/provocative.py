"""The provocative algorithm compiled (section 5.1): per ray, the spheres in centre-distance order, rays
in parallel.

The same walk as :meth:`..algorithms.provocative.Provocative._intersect`, one ray at a time: chunks of
``first_chunk`` spheres doubling after each, every sphere of a chunk tested (the conservative eye
filter first, then the exact kernel), and the ray retired after the chunk [s, e) once its best hit
lies below ``suffix_min[e] - stop_margin``.  Testing whole chunks, as the NumPy code does, keeps the
answer bit-identical to it even where float32 rounding puts a later sphere's t below its start.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .sphere import closer, pair_hit


@njit(parallel=True, cache=True)
def intersect(o, d, dk, c, r, c_rel, w, b_min, filter_margin, order, own, suffix_min, stop_margin,
              t_out, i_out, k_out):
    """First hits of rays (o, d) (m, 3) from the eye among the spheres in test order (c (n, 3), r (n,),
    ``order[k]`` the scene index of position k), skipping sphere ``own[q]``.  ``dk`` (m, 3) the float64
    directions and ``c_rel``, ``w``, ``b_min``, ``filter_margin`` the filter's terms
    (:func:`..geometry.kernel.eye_filter_terms`); writes t, index and the order position of the hit."""
    n = c.shape[0]
    for q in prange(o.shape[0]):
        ox, oy, oz, dx, dy, dz = o[q, 0], o[q, 1], o[q, 2], d[q, 0], d[q, 1], d[q, 2]
        ex, ey, ez = dk[q, 0], dk[q, 1], dk[q, 2]
        best_t, best_i, best_k = np.inf, -1, -1
        for k in range(n):
            if best_t < suffix_min[k] - stop_margin:
                break  # every sphere from k on starts beyond the best hit, rounding included
            b = ex * c_rel[k, 0] + ey * c_rel[k, 1] + ez * c_rel[k, 2]
            # both filter conditions without a branch between them: b >= b_min is a coin toss per
            # sphere (half lie behind the eye), a mispredicted branch costs more than the test
            if (b >= b_min[k]) & (b * b + w[k] >= -filter_margin):
                j = order[k]
                if j != own[q]:
                    t = pair_hit(ox, oy, oz, dx, dy, dz, c[k, 0], c[k, 1], c[k, 2], r[k])
                    if closer(t, j, best_t, best_i):
                        best_t, best_i, best_k = t, j, k
        t_out[q], i_out[q], k_out[q] = best_t, best_i, best_k
