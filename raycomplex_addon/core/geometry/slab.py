"""Robust ray/box clipping (the slab test), vectorised over rays.

Kay and Kajiya's slab test in the robust form of Williams et al. 2005 ("An Efficient and Robust
Ray-Box Intersection Algorithm", JGT 10(1)) and Ize 2013 ("Robust BVH Ray Traversal", JCGT 2(2)):

- a zero direction component (either sign) never divides: the ray is parallel to that slab, and the
  slab is (-inf, inf) when the origin lies in it (closed: on a face counts as inside) and empty
  otherwise.  So 0 * inf = NaN never appears and -0.0 behaves as +0.0;
- the far distance is scaled by 1 + 2 gamma(3) (gamma(k) = k eps / (1 - k eps)), which makes the
  interval conservative against the rounding of (plane - o) / d: a ray that touches the box in exact
  arithmetic is never reported as a miss.

Units: t is the ray parameter in the scene's length unit (directions are unit vectors).
Used by the uniform grid (section 5.2, regular space partitioning) to enter its box; any
box-bounded structure may reuse it.
"""
from __future__ import annotations

import numpy as np

_EPS = np.finfo(np.float64).eps / 2  # unit roundoff of float64
GAMMA3 = 3 * _EPS / (1 - 3 * _EPS)


def slab_axes(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Per-axis entry and exit parameters (m, 3) of rays o + t d against the slabs lo <= x <= hi.

    Parallel axes give (-inf, inf) if the origin is inside the slab, (inf, -inf) otherwise."""
    o = np.asarray(o, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64) + 0.0  # -0.0 -> +0.0
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    zero = d == 0
    safe = np.where(zero, 1.0, d)
    ta = (lo - o) / safe
    tb = (hi - o) / safe
    near = np.minimum(ta, tb)
    far = np.maximum(ta, tb)
    inside = (o >= lo) & (o <= hi)
    near = np.where(zero, np.where(inside, -np.inf, np.inf), near)
    far = np.where(zero, np.where(inside, np.inf, -np.inf), far)
    return near, far


def clip(o: np.ndarray, d: np.ndarray, lo, hi, t_min: float = 0.0):
    """Parameter interval [t0, t1] of each ray inside the closed box [lo, hi], clipped to t >= t_min.

    Returns (t0, t1, hit) with ``hit`` = t0 <= t1; for a miss t0 > t1.  The exit is widened by
    2 gamma(3) |t1| (Ize 2013), so every ray meeting the box in exact arithmetic has hit = True."""
    near, far = slab_axes(o, d, lo, hi)
    t0 = np.maximum(near.max(axis=1), t_min)
    t1 = far.min(axis=1)
    t1 = t1 + np.where(np.isfinite(t1), np.abs(t1), 0.0) * (2.0 * GAMMA3)
    return t0, t1, t0 <= t1
