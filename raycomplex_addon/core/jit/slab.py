"""The slab test for one ray and one axis, compiled: the scalar form of :func:`..geometry.slab.slab_axes`
(the same operations, so the grid's and the octree's kernels clip as their NumPy paths do)."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def slab(o, d, lo, hi):
    """(near, far) parameters of the slab lo <= x <= hi along one axis (a parallel ray: the whole line
    or nothing)."""
    d = d + 0.0
    if d == 0:
        inside = o >= lo and o <= hi
        return (-np.inf, np.inf) if inside else (np.inf, -np.inf)
    ta, tb = (lo - o) / d, (hi - o) / d
    return (ta, tb) if ta < tb else (tb, ta)
