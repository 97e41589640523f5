"""The ray-sphere kernel every algorithm shares, vectorised over (ray, sphere) pairs.

``pair_hits`` is the exact test, in the stable form of Haines, Guenther and Akenine-Moeller,
"Precision Improvements for Ray/Sphere Intersection" (Ray Tracing Gems, 2019, ch. 7).
``candidate_pairs`` is a conservative dense pre-filter for it; ``nearest`` keeps, per ray, the
smallest (t, index).

Invariants: the hit distance is the smallest root t > 0 (a touch at the ray's origin is not a hit; a
ray starting inside a sphere, or on its surface going inwards, hits its exit; a tangent ray at t > 0
hits); a ray leaving a sphere's surface excludes that sphere by index
(``Rays.origin_sphere``), never by an epsilon; callers pass the scene's own coordinates, so the same
pair gives the same bits in every algorithm (answers match the brute force exactly); the pre-filter
never drops a pair ``pair_hits`` could call a hit.  Lengths in the scene's unit.  Why this form, and
the filter's margin: docs/kernel.md.
"""
from __future__ import annotations

import numpy as np


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row dot products of (k, 3) arrays in one fixed order, (a0 b0 + a1 b1) + a2 b2: elementwise
    IEEE operations give the same bits on every numpy and machine, where einsum's, matmul's and
    norm's summation order depends on the SIMD path and the BLAS (Debian's numpy 2.2 and the wheels
    differ), and the compiled kernels sum alike."""
    return (a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]) + a[..., 2] * b[..., 2]


def norm3(a: np.ndarray) -> np.ndarray:
    """Row lengths of (k, 3) (or one (3,) vector), summed as :func:`dot3`."""
    return np.sqrt(dot3(a, a))


def pair_hits(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: np.ndarray, dtype=np.float64) -> np.ndarray:
    """Hit distance of each aligned pair (ray i: o[i], d[i]; sphere i: c[i], r[i]); inf for a miss.

    ``dtype=np.float32`` computes in single precision (the result is returned as float64)."""
    o, d, c, r = (np.asarray(a, dtype=dtype) for a in (o, d, c, r))
    # column arithmetic: 3-wide rows through einsum or sum(axis=1) are several times slower
    fx, fy, fz = o[:, 0] - c[:, 0], o[:, 1] - c[:, 1], o[:, 2] - c[:, 2]
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    b = -(fx * dx + fy * dy + fz * dz)
    lx, ly, lz = fx + b * dx, fy + b * dy, fz + b * dz
    rr = r * r
    disc = rr - (lx * lx + ly * ly + lz * lz)
    sq = np.sqrt(np.maximum(disc, 0))
    q = np.where(b >= 0, b + sq, b - sq)
    cterm = (fx * fx + fy * fy + fz * fz) - rr
    safe = q != 0  # q = 0 only when b = 0 and disc = 0: the ray grazes the sphere at its origin
    other = np.divide(cterm, q, out=np.zeros_like(q), where=safe)
    near, far = np.minimum(q, other), np.maximum(q, other)
    t = np.where(near > 0, near, far)  # t > 0: a root at the origin itself is not a hit
    return np.where((disc >= 0) & (t > 0), t, np.inf).astype(np.float64)


def filter_coordinates(x: np.ndarray, ref, dtype=np.float64) -> np.ndarray:
    """``x - ref`` [float64] for :func:`candidate_pairs`, from ``x`` as :func:`pair_hits` sees it:
    rounded to ``dtype`` first.  In float32 the kernel's inputs move by up to eps32 |x|, which for a
    scene far from 0 (|x| ~ 1e6) is far above the filter's margin on the shifted coordinates; shifting
    the rounded inputs leaves only the kernel's arithmetic on differences for the margin to cover.
    In float64 this is plain ``x - ref``."""
    x = np.asarray(x, dtype=np.float64)
    if np.dtype(dtype) != np.float64:
        x = x.astype(dtype).astype(np.float64)
        ref = np.asarray(ref, dtype=np.float64).astype(dtype).astype(np.float64)
    return x - ref


def candidate_pairs(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: np.ndarray, dtype=np.float64):
    """(ray, sphere) index pairs, within the block, that may hit; every pair that hits is among them.

    Inputs may be shifted by any common point (it improves the margin); in float32 shift the
    float32-rounded inputs (:func:`filter_coordinates`).  With o, c expanded,
    disc ~ r^2 - (|o|^2 - 2 o.c + |c|^2) + b^2 and b = d.c - d.o.  Each 3-term product and the sums
    carry a rounding error of at most ~17 eps (|o| + |c| + r)^2 in disc and ~5 eps (|o| + |c|) in b
    (standard dot-product bounds, any summation order; the products below have 4 and 5 terms, which
    stays within the same bound); the filter keeps pairs within twice that of the conditions
    disc >= 0 and b >= -r (the far root b + sqrt(disc) is >= 0 only then), which every hit (t > 0)
    meets."""
    eps = np.finfo(dtype).eps
    oo, cc = np.einsum("ij,ij->i", o, o), np.einsum("ij,ij->i", c, c)
    big = float(np.sqrt(np.max(oo, initial=0.0))) + float(np.sqrt(np.max(cc, initial=0.0))) + float(np.max(r, initial=0.0))
    # two augmented products, so that each full (rays x spheres) pass does one thing:
    # b = [d, d.o] . [c, -1] and g = [2o, -|o|^2, 1] . [c, 1, r^2 - |c|^2], disc ~ b^2 + g
    ones_b, ones_k = np.ones((o.shape[0], 1)), np.ones((c.shape[0], 1))
    b = np.hstack([d, np.einsum("ij,ij->i", o, d)[:, None]]) @ np.hstack([c, -ones_k]).T
    keep = b >= -(r[None, :] + 10.0 * eps * big)
    b *= b
    b += np.hstack([2.0 * o, -oo[:, None], ones_b]) @ np.hstack([c, ones_k, (r * r - cc)[:, None]]).T
    keep &= b >= -34.0 * eps * big * big
    return np.nonzero(keep)


def nearest(ray_ids: np.ndarray, t: np.ndarray, sphere_ids: np.ndarray, best_t: np.ndarray, best_i: np.ndarray) -> None:
    """Fold hits (ray_ids, t, sphere_ids) into best_t/best_i in place: smallest t, then lowest index.

    The tie rule (lowest sphere index among equal t) makes answers unique for duplicate spheres.
    Unbuffered ``ufunc.at`` reductions, no sort: a ray whose best t drops forgets its index, then
    the lowest index among the pairs at the new best t wins."""
    hit = np.isfinite(t)
    if not hit.all():
        ray_ids, t, sphere_ids = ray_ids[hit], t[hit], sphere_ids[hit]
    if ray_ids.size == 0:
        return
    better = t < best_t[ray_ids]
    best_i[ray_ids[better]] = np.iinfo(best_i.dtype).max
    np.minimum.at(best_t, ray_ids, t)
    win = t == best_t[ray_ids]
    np.minimum.at(best_i, ray_ids[win], sphere_ids[win])


def line_disc(fx: np.ndarray, fy: np.ndarray, fz: np.ndarray, b: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """r^2 - |f|^2 + (f.d)^2 (the sphere's radius squared less the squared distance from its centre
    to the ray's line) from f = e - q and ``b`` = f.d, in place: ``fx``, ``fy``, ``fz`` and ``b``
    are overwritten, ``b`` is returned.  The float32 cell filters of the grid and the octree; one
    order of operations, so both round alike."""
    b *= b
    b += r2
    fx *= fx
    fy *= fy
    fz *= fz
    b -= fx
    b -= fy
    b -= fz
    return b


def eye_filter_terms(c_rel: np.ndarray, r: np.ndarray, dtype=np.float64):
    """Per-sphere terms of :func:`candidate_pairs_from_eye` for centres ``c_rel`` relative to an eye:
    (r^2 - |c|^2, the b threshold -r - margin_b, the disc margin)."""
    eps = np.finfo(dtype).eps
    cc = np.einsum("ij,ij->i", c_rel, c_rel)
    big = float(np.sqrt(cc.max(initial=0.0)) + np.max(r, initial=0.0))
    return r * r - cc, -(r + 10.0 * eps * big), 34.0 * eps * big * big


def candidate_pairs_from_eye(d: np.ndarray, c_rel: np.ndarray, terms) -> tuple[np.ndarray, np.ndarray]:
    """:func:`candidate_pairs` for rays that all start at one eye (o = 0 after the shift): with
    b = d.c, disc ~ r^2 - |c|^2 + b^2; one matrix product and three passes."""
    w, b_min, margin = terms
    b = d @ c_rel.T
    keep = b >= b_min
    b *= b
    b += w
    keep &= b >= -margin
    return np.nonzero(keep)
