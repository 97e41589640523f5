"""The naive algorithm compiled: every ray against every sphere (section 1), rays in parallel.

Rays go four at a time through the sphere loop (each sphere read once for four rays: a quarter of
the memory traffic, four independent tests in flight); each ray still sees the spheres in index
order with the strict ``t < best`` rule, so a tie keeps the lower index, as one ray at a time would."""
from __future__ import annotations

import numpy as np
from numba import njit

from .sphere import pair_hit

RAYS = 4  # rays per pass over the spheres


@njit(cache=True, error_model="numpy")
def one_ray(k, o, d, c, r, own, t_out, i_out):
    ox, oy, oz, dx, dy, dz = o[k, 0], o[k, 1], o[k, 2], d[k, 0], d[k, 1], d[k, 2]
    skip = own[k]
    best_t, best_i = np.inf, -1
    for j in range(c.shape[0]):
        if j == skip:
            continue
        t = pair_hit(ox, oy, oz, dx, dy, dz, c[j, 0], c[j, 1], c[j, 2], r[j])
        if t < best_t:
            best_t, best_i = t, j
    t_out[k], i_out[k] = best_t, best_i


@njit(cache=True, error_model="numpy")
def four_rays(k, o, d, c, r, own, t_out, i_out):
    """Rays k..k+3 of :func:`intersect` in one pass over the spheres."""
    ax, ay, az, adx, ady, adz = o[k, 0], o[k, 1], o[k, 2], d[k, 0], d[k, 1], d[k, 2]
    bx, by, bz, bdx, bdy, bdz = o[k + 1, 0], o[k + 1, 1], o[k + 1, 2], d[k + 1, 0], d[k + 1, 1], d[k + 1, 2]
    cx_, cy_, cz_, cdx, cdy, cdz = o[k + 2, 0], o[k + 2, 1], o[k + 2, 2], d[k + 2, 0], d[k + 2, 1], d[k + 2, 2]
    ex, ey, ez, edx, edy, edz = o[k + 3, 0], o[k + 3, 1], o[k + 3, 2], d[k + 3, 0], d[k + 3, 1], d[k + 3, 2]
    sa, sb, sc, se = own[k], own[k + 1], own[k + 2], own[k + 3]
    ta, tb, tc, te = np.inf, np.inf, np.inf, np.inf
    ia, ib, ic, ie = -1, -1, -1, -1
    for j in range(c.shape[0]):
        px, py, pz, pr = c[j, 0], c[j, 1], c[j, 2], r[j]
        t = pair_hit(ax, ay, az, adx, ady, adz, px, py, pz, pr)
        if t < ta and j != sa:
            ta, ia = t, j
        t = pair_hit(bx, by, bz, bdx, bdy, bdz, px, py, pz, pr)
        if t < tb and j != sb:
            tb, ib = t, j
        t = pair_hit(cx_, cy_, cz_, cdx, cdy, cdz, px, py, pz, pr)
        if t < tc and j != sc:
            tc, ic = t, j
        t = pair_hit(ex, ey, ez, edx, edy, edz, px, py, pz, pr)
        if t < te and j != se:
            te, ie = t, j
    t_out[k], t_out[k + 1], t_out[k + 2], t_out[k + 3] = ta, tb, tc, te
    i_out[k], i_out[k + 1], i_out[k + 2], i_out[k + 3] = ia, ib, ic, ie


@njit(nogil=True, cache=True, error_model="numpy")
def intersect(lo, hi, o, d, c, r, own, t_out, i_out):
    """First hits of rays lo..hi-1 of (o, d) (m, 3) among spheres (c (n, 3), r (n,)), skipping sphere
    ``own[k]``; spheres in index order, so a tie keeps the lower index (rays in parallel chunks:
    ``runtime.parallel_for``; ``lo`` a multiple of RAYS except at a chunk's tail)."""
    k = lo
    while k + RAYS <= hi:
        four_rays(k, o, d, c, r, own, t_out, i_out)
        k += RAYS
    for q in range(k, hi):
        one_ray(q, o, d, c, r, own, t_out, i_out)
