"""Monte Carlo of the Poisson model itself, for checking the theory (not an algorithm).

:func:`simulate_provocative` draws, for every ray, its OWN unbounded Poisson scene, lazily: the ray
points along +z (the model is isotropic), and centres are generated in spherical shells about the eye
only while they can still matter.  A shell [L_k, L_k+1] is drawn for a ray while its best hit t
satisfies t + r_max > L_k: centres beyond L_k can neither be hit before t (their hit distance exceeds
|c| - r > L_k - r_max) nor have |c| <= D <= t + r_max.  Centres within their own radius of the eye are
dropped (the eye is conditioned free; for a Poisson process that is exactly the conditional process).
The count is the provocative algorithm's: N = #{|c| <= D}, D = max{|c_j| : |c_j| - r_j <= t*} (see
``mixed.py``).  Rays are independent draws of the model, so the plain (or batch-means) confidence
interval is honest; the count is heavy-tailed (it grows like t*^3), so use many rays.
"""
from __future__ import annotations

import math

import numpy as np

from .mixed import _mix


def simulate_provocative(rho: float, radii=1.0, proportions=None, m: int = 10000, seed: int = 0):
    """(N_I, t*) for m rays of the free-eye Poisson model with radii ``radii`` in ``proportions``."""
    r, p = _mix(radii, proportions)
    if not (rho > 0 and math.isfinite(rho)):
        raise ValueError(f"rho must be finite and > 0, got rho={rho!r}")
    rng = np.random.default_rng(seed)
    rmax = float(r.max())
    lam = math.pi * rho * float(np.sum(p * r * r))
    h = max(1.0 / lam, rmax)
    best = np.full(m, np.inf)
    active = np.arange(m)
    rays, dist, start = [], [], []
    k = 0
    while active.size:
        lo, hi = k * h, (k + 1) * h
        cnt = rng.poisson(rho * 4.0 / 3.0 * math.pi * (hi**3 - lo**3), size=active.size)
        ray = np.repeat(active, cnt)
        q = ray.size
        s = np.cbrt(lo**3 + rng.random(q) * (hi**3 - lo**3))
        z = 2.0 * rng.random(q) - 1.0                 # cos of the angle to the ray
        rad = r[rng.choice(r.size, size=q, p=p)] if r.size > 1 else np.full(q, r[0])
        keep = s > rad
        ray, s, z, rad = ray[keep], s[keep], z[keep], rad[keep]
        perp2 = s * s * (1.0 - z * z)
        cz = s * z
        hit = (perp2 <= rad * rad) & (cz > 0)
        t = cz[hit] - np.sqrt(rad[hit] ** 2 - perp2[hit])
        np.minimum.at(best, ray[hit], t)
        rays.append(ray), dist.append(s), start.append(s - rad)
        k += 1
        active = active[best[active] + rmax > hi]
    ray, s, st = np.concatenate(rays), np.concatenate(dist), np.concatenate(start)
    eligible = st <= best[ray]
    D = np.zeros(m)
    np.maximum.at(D, ray[eligible], s[eligible])
    n = np.bincount(ray[s <= D[ray]], minlength=m)
    return n.astype(np.int64), best
