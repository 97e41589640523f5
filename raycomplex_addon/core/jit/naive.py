"""The naive algorithm compiled: every ray against every sphere (section 1), rays in parallel.

Rays go four at a time through the sphere loop (each sphere read once for four rays: a quarter of
the memory traffic, four independent tests in flight); each ray still sees the spheres in index
order with the strict ``t < best`` rule, so a tie keeps the lower index, as one ray at a time would."""
from __future__ import annotations

import numpy as np
from numba import njit

from .sphere import pair_hit

RAYS = 4  # rays per pass over the spheres


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def intersect(lo, hi, o, d, c, r, own, t_out, i_out):
    """First hits of rays lo..hi-1 of (o, d) (m, 3) among spheres (c (n, 3), r (n,)), skipping sphere
    ``own[k]``; spheres in index order, so a tie keeps the lower index (rays in parallel chunks:
    ``runtime.parallel_for``).  Four rays a pass over the spheres; at a chunk's tail the missing rays
    repeat its last one, whose answer is written again, the same (one loop body: a second, one-ray
    loop for the tail cost a quarter of this kernel's compile; the four tests are written out, as a
    helper each inlined copy of it cost a tenth more)."""
    last = hi - 1
    for k in range(lo, hi, RAYS):
        qa, qb, qc, qe = k, min(k + 1, last), min(k + 2, last), min(k + 3, last)
        ax, ay, az, adx, ady, adz = o[qa, 0], o[qa, 1], o[qa, 2], d[qa, 0], d[qa, 1], d[qa, 2]
        bx, by, bz, bdx, bdy, bdz = o[qb, 0], o[qb, 1], o[qb, 2], d[qb, 0], d[qb, 1], d[qb, 2]
        cx, cy, cz, cdx, cdy, cdz = o[qc, 0], o[qc, 1], o[qc, 2], d[qc, 0], d[qc, 1], d[qc, 2]
        ex, ey, ez, edx, edy, edz = o[qe, 0], o[qe, 1], o[qe, 2], d[qe, 0], d[qe, 1], d[qe, 2]
        sa, sb, sc, se = own[qa], own[qb], own[qc], own[qe]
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
            t = pair_hit(cx, cy, cz, cdx, cdy, cdz, px, py, pz, pr)
            if t < tc and j != sc:
                tc, ic = t, j
            t = pair_hit(ex, ey, ez, edx, edy, edz, px, py, pz, pr)
            if t < te and j != se:
                te, ie = t, j
        t_out[qa], t_out[qb], t_out[qc], t_out[qe] = ta, tb, tc, te
        i_out[qa], i_out[qb], i_out[qc], i_out[qe] = ia, ib, ic, ie
