"""The scalar ray-sphere kernel every compiled traversal inlines: :func:`..geometry.kernel.pair_hits`
for one (ray, sphere) pair, operation for operation, so both backends return the same t bits.

Arguments are scalars of one type (float64, or float32 for the single-precision kernel: the caller
passes arrays already rounded to it); the result is a float64 distance, inf for a miss (t > 0 rule).
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(inline="always", cache=True)
def pair_hit(ox, oy, oz, dx, dy, dz, cx, cy, cz, r):
    fx, fy, fz = ox - cx, oy - cy, oz - cz
    b = -(fx * dx + fy * dy + fz * dz)
    lx, ly, lz = fx + b * dx, fy + b * dy, fz + b * dz
    rr = r * r
    disc = rr - (lx * lx + ly * ly + lz * lz)
    if not disc >= 0:  # NaN too, as in pair_hits
        return np.inf
    sq = np.sqrt(disc)
    q = b + sq if b >= 0 else b - sq
    cterm = (fx * fx + fy * fy + fz * fz) - rr
    other = cterm / q if q != 0 else q - q  # q - q: a zero of q's type (pair_hits' zeros_like)
    near, far = (q, other) if q < other else (other, q)
    t = near if near > 0 else far
    return np.float64(t) if t > 0 else np.inf


@njit(inline="always", cache=True)
def closer(t, i, best_t, best_i) -> bool:
    """Whether hit (t, i) replaces (best_t, best_i): smaller t, then lower index (kernel.nearest)."""
    return t < best_t or (t == best_t and i < best_i and t < np.inf)


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def row3(a, k, on):
    """Row k of the (m, 3) array ``a`` as three scalars of its dtype when ``on``, else three zeros of that
    dtype (``a`` may then be empty): a ray's origin or direction in the exact test's dtype, where one
    kernel signature serves float64 and float32 (the unused dtype's arrays are empty)."""
    if on:
        return a[k, 0], a[k, 1], a[k, 2]
    z = a.dtype.type(0)
    return z, z, z


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def held(buf, n, j):
    """Whether ``j`` is among ``buf[:n]``: a small mailbox of the spheres a ray has tested, searched in
    order (the unbounded grid walk's; Voronoi's walk holds the same before it spills to stamps)."""
    for q in range(n):
        if buf[q] == j:
            return True
    return False
