"""The naive algorithm compiled: every ray against every sphere (section 1), rays in parallel."""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .sphere import pair_hit


@njit(parallel=True, cache=True)
def intersect(o, d, c, r, own, t_out, i_out):
    """First hits of rays (o, d) (m, 3) among spheres (c (n, 3), r (n,)), skipping sphere ``own[k]``;
    spheres in index order, so a tie keeps the lower index."""
    n = c.shape[0]
    for k in prange(o.shape[0]):
        ox, oy, oz, dx, dy, dz = o[k, 0], o[k, 1], o[k, 2], d[k, 0], d[k, 1], d[k, 2]
        best_t, best_i = np.inf, -1
        for j in range(n):
            if j == own[k]:
                continue
            t = pair_hit(ox, oy, oz, dx, dy, dz, c[j, 0], c[j, 1], c[j, 2], r[j])
            if t < best_t:
                best_t, best_i = t, j
        t_out[k], i_out[k] = best_t, best_i
