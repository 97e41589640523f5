"""Local coordinates: every structure is built, and every ray traversed, relative to a point of the
scene's box, so rounding scales with the box, not with where the box sits.

``local_origin`` picks ``ref`` (0 for a scene already near the origin, so the paper's cubes build bit
for bit as in world coordinates); translating a scene by a multiple of its ``unit`` leaves every local
coordinate unchanged, so structures, N_I and steps do not depend on where the scene sits, while the
exact test (:func:`kernel.pair_hits`) still runs on the raw coordinates.  Invariant: the list pads
(2^-30 of the local scale H; the octree's 2^-40) cover every rounding of the shift, the traversal and
the exact test for origins within ``FAR`` (octree: ``FAR_OCTREE``) scales, (36 F + 46) u H in all;
farther rays get :func:`brute_force`.  In float32 the pads and filter margins also cover the float32
rounding of the raw inputs (:func:`float32_shift`).  The derivation: docs/kernel.md.
"""
from __future__ import annotations

import math

import numpy as np

FAR = 2.0**16  # rays whose origin lies farther than this many local scales from ref: brute force
FAR_OCTREE = 2.0**6  # the same for the octree's smaller margin (see the module docstring)
F32_PAD = 2.0**-19  # float32 pad per local scale: 16 eps32, the float32 kernel's arithmetic on o - c
EPS32 = float(np.finfo(np.float32).eps)


def float32_shift(scale: float, ref: np.ndarray) -> float:
    """How far a float32 kernel may see a sphere or a ray moved: its inputs are the raw coordinates
    rounded to float32, each by up to eps32 / 2 |x|, with |x| <= 2 (|ref| + H) for the rays
    :func:`far_rays` lets through in float32 (with a factor 4 to spare: 8 eps32 of that magnitude)."""
    return 8.0 * EPS32 * 2.0 * (float(np.max(np.abs(ref))) + scale)


def float32_pad(scale: float, ref: np.ndarray) -> float:
    """The list pad a float32 kernel needs: :func:`float32_shift` plus its arithmetic on o - c
    (``F32_PAD`` H).  Pre-filters in float32 widen their margins by the same shift."""
    return F32_PAD * scale + float32_shift(scale, ref)


def local_origin(centres: np.ndarray) -> np.ndarray:
    """The reference point ``ref`` (3,) of the local coordinates of a scene with these centres."""
    centres = np.asarray(centres, dtype=np.float64)
    if centres.size == 0:
        return np.zeros(3)
    cmin, cmax = centres.min(axis=0), centres.max(axis=0)
    extent = float(np.max(cmax - cmin))
    unit = math.ldexp(1.0, math.frexp(extent)[1]) if extent > 0 else 1.0  # a power of two > extent
    ref = np.floor(cmin / unit) * unit + 0.0  # exact: a power-of-two scaling and a floor
    return np.where(np.abs(ref) <= 2.0 * unit, 0.0, ref)


def to_world(local: np.ndarray, ref: np.ndarray, lower: bool) -> np.ndarray:
    """A local box corner in world coordinates, rounded outward (ref + x rounds by at most
    u (|x| + |ref|); 4 u of that is added) so the world box still holds what the local one does."""
    world = local + ref
    slack = np.where(ref != 0, 4.0 * np.finfo(np.float64).eps * (np.abs(local) + np.abs(ref)), 0.0)
    return world - slack if lower else world + slack


class WorldBox:
    """``lo`` and ``hi``: a structure's box, kept local (``_lo``, ``_hi`` relative to ``ref``), in
    world coordinates by :func:`to_world` (the grid's and Voronoi's box)."""

    @property
    def lo(self) -> np.ndarray:
        return to_world(self._lo, self.ref, lower=True)

    @property
    def hi(self) -> np.ndarray:
        return to_world(self._hi, self.ref, lower=False)


def local_scale(lo: np.ndarray, hi: np.ndarray) -> float:
    """H: the local box's largest extent plus its largest |coordinate| (lo, hi relative to ref)."""
    return float(np.max(hi - lo) + np.max(np.abs(np.concatenate([lo, hi]))))


def far_rays(o_local: np.ndarray, scale: float, limit: float = FAR, ref=None, dtype=np.float64) -> np.ndarray:
    """Mask of rays whose local origin lies beyond ``limit`` local scales (answered by the brute force);
    in float32 (``ref`` given) also those whose world origin is beyond :func:`float32_pad`'s cover."""
    far = np.max(np.abs(o_local), axis=1, initial=0.0) > limit * scale
    if ref is not None and np.dtype(dtype) == np.float32:
        world = np.max(np.abs(o_local + ref), axis=1, initial=0.0)
        far |= world > 2.0 * (float(np.max(np.abs(ref))) + scale)
    return far


def brute_force(origins, directions, own, centres, radii, ref, dtype, ids, best_t, best_i, chunk: int = 1024) -> np.ndarray:
    """The brute force (as the naive algorithm: conservative filter on local coordinates, exact test
    on raw ones) for rays ``ids``; folds hits into best_t/best_i; returns their N_I (n, less 1 for a
    ray leaving a sphere)."""
    from .kernel import candidate_pairs, filter_coordinates, nearest, pair_hits

    o, d, own_ = origins[ids], directions[ids], own[ids]
    o_local = filter_coordinates(o, ref, dtype)
    n = centres.shape[0]
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        ri, si = candidate_pairs(o_local, d, filter_coordinates(centres[s:e], ref, dtype), radii[s:e], dtype)
        si = si + s
        keep = si != own_[ri]
        ri, si = ri[keep], si[keep]
        t = pair_hits(o[ri], d[ri], centres[si], radii[si], dtype)
        nearest(ids[ri], t, si, best_t, best_i)
    return np.full(ids.size, n, np.int64) - (own_ >= 0)
