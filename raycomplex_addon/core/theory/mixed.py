"""Mixed radii from a finite set (section 5.4): E[N_I] of the provocative algorithm, eye in free space.

Model: a marked Poisson process of intensity rho [1/unit^3], radius r_i with probability p_i
(class i: intensity rho p_i), the eye conditioned free.  The provocative count is
N = #{spheres with |c| <= D}, D = max{|c_j| : |c_j| - r_j <= t*}; the first hit is exponential with
rate Lam = pi rho E[r^2] and the hit class h has probability p_h r_h^2 / E[r^2].

Invariants: :func:`mixed_expected_tests` evaluates the exact integral (Mecke/Slivnyak; no closed form
found for several radii) numerically, Gauss-Laguerre in Lam R, Gauss-Legendre in w, trapezoid in s;
for one radius it equals 8/alpha^2 + 8/alpha + 4.  Lengths in the scene's unit.  The derivation:
docs/algorithms/provocative.md.
"""
from __future__ import annotations

import math

import numpy as np

from .provocative import _check


def _mix(radii, proportions):
    r = np.atleast_1d(np.asarray(radii, dtype=float)).ravel()
    if r.size == 0 or not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise ValueError(f"radii must be finite and > 0, got radii={radii!r}")
    if proportions is None:
        p = np.full(r.size, 1.0 / r.size)
    else:
        p = np.atleast_1d(np.asarray(proportions, dtype=float)).ravel()
        if p.size != r.size or not np.all(np.isfinite(p)) or np.any(p < 0) or p.sum() <= 0:
            raise ValueError(f"proportions must be {r.size} finite values >= 0 with a positive sum, got proportions={proportions!r}")
        p = p / p.sum()
    return r, p


def outside_area(u, R, rk):
    """A_k(u): area of the sphere |x| = u outside the capsule of radius rk about [0, R] e (R > 0)."""
    u, R = np.broadcast_arrays(np.asarray(u, float), np.asarray(R, float))
    s1 = np.sqrt(R * R + rk * rk)
    cyl = np.sqrt(np.maximum(0.0, 1.0 - rk * rk / np.maximum(u * u, 1e-300)))
    cap = (u * u + R * R - rk * rk) / (2.0 * R * np.maximum(u, 1e-300))
    cos = np.where(u <= s1, cyl, np.minimum(cap, 1.0))
    return np.where(u <= rk, 0.0, np.where(u >= R + rk, 4.0 * math.pi * u * u, 2.0 * math.pi * u * u * (1.0 + cos)))


def outside_volume(u, R, rk):
    """W_k(u) = int_0^u A_k: volume of the ball of radius u outside class k's capsule (closed form)."""
    u, R = np.broadcast_arrays(np.asarray(u, float), np.asarray(R, float))
    s1 = np.sqrt(R * R + rk * rk)
    top = R + rk

    def f1(x):
        return 2.0 * math.pi * x**3 / 3.0 + 2.0 * math.pi / 3.0 * np.maximum(x * x - rk * rk, 0.0) ** 1.5

    def f2(x):
        return 2.0 * math.pi * x**3 / 3.0 + math.pi / R * (x**4 / 4.0 + (R * R - rk * rk) * x * x / 2.0)

    x1 = np.clip(u, rk, s1)
    x2 = np.clip(u, s1, top)
    w = (f1(x1) - f1(np.full_like(x1, rk))) + (f2(x2) - f2(s1))
    full = 4.0 / 3.0 * math.pi * (u**3 - rk**3) - math.pi * rk * rk * R
    return np.where(u >= top, full, w)


def mixed_expected_tests(rho: float, radii, proportions=None, *, n_R: int = 32, n_w: int = 8, n_s: int = 128) -> float:
    """Exact E[N_I] of the provocative algorithm for radii ``radii`` in ``proportions`` (module doc),
    evaluated numerically; ``n_*`` are quadrature sizes (the defaults: ~3e-5 relative, a few ms).

    ``rho`` [1/unit^3] is the intensity of all centres, ``radii`` [unit] the radius classes, ``proportions``
    their probabilities (default equal).  Gauss-Laguerre in Lam R (``n_R``), Gauss-Legendre in w split at
    the kinks of M_j (``n_w``), trapezoid in s on ``n_s`` points, mu in closed form.  Returns the expected
    number of tests (dimensionless); for a single radius it equals 8/alpha^2 + 8/alpha + 4."""
    r, p = _mix(radii, proportions)
    _check(rho, float(r.max()))
    rho_k = rho * p
    lam = math.pi * float(np.sum(rho_k * r * r))
    u, wu = np.polynomial.laguerre.laggauss(n_R)
    R = u / lam                                                    # (n_R,)
    rmin, rmax = float(r.min()), float(r.max())
    # the tail term int_M^{R + rmax} 4 pi s^2 (1 - e^{-mu}) ds, tabulated per R on s in [R + rmin, R + rmax]
    if rmax > rmin:
        s = R[:, None] + np.linspace(rmin, rmax, n_s)[None, :]    # (n_R, n_s)
        mu = np.zeros_like(s)
        for k in range(r.size):
            mu += rho_k[k] * np.maximum(0.0, outside_volume(R + r[k], R, r[k])[:, None] - outside_volume(s, R[:, None], r[k]))
        g = 4.0 * math.pi * s * s * (-np.expm1(-mu))
        ds = (rmax - rmin) / (n_s - 1)
        tail_from = np.concatenate([np.cumsum(((g[:, 1:] + g[:, :-1]) * ds / 2.0)[:, ::-1], axis=1)[:, ::-1],
                                    np.zeros((R.size, 1))], axis=1)  # int_{s_i}^{R + rmax}
    gl, glw = np.polynomial.legendre.leggauss(n_w)
    total = 0.0
    for h in range(r.size):
        rh = r[h]
        # kinks of M_j = max(|c_h|, R + r_j) in w: |c_h| = R + r_j at w = r_j - (r_h^2 - r_j^2) / (2 R);
        # one Gauss-Legendre panel between consecutive cuts (clipped to [0, r_h]; empty panels weigh 0)
        small = r[r < rh]
        cuts = np.sort(np.concatenate([np.zeros((R.size, 1)), np.full((R.size, 1), rh),
                                       np.clip(small[None, :] - (rh * rh - small[None, :] ** 2) / (2.0 * R[:, None]), 0.0, rh)], axis=1), axis=1)
        lo, hi = cuts[:, :-1, None], cuts[:, 1:, None]          # (n_R, panels, 1)
        w = (hi - lo) / 2.0 * gl + (hi + lo) / 2.0              # (n_R, panels, n_w)
        weight = (hi - lo) / 2.0 * glw * 2.0 * w / (rh * rh)
        Rb = R[:, None, None]
        ch = np.sqrt(Rb * Rb + rh * rh + 2.0 * Rb * w)
        n = np.ones_like(w)
        for j in range(r.size):
            M = np.maximum(ch, Rb + r[j])
            n += rho_k[j] * (4.0 / 3.0 * math.pi * M**3 - (4.0 / 3.0 * math.pi * r[j] ** 3 + math.pi * r[j] ** 2 * Rb))
            if rmax > rmin:
                # tail_from is tabulated on s = R + linspace(rmin, rmax): interpolate in M - R
                pos = np.clip((M - Rb - rmin) / (rmax - rmin) * (n_s - 1), 0.0, n_s - 1.0)
                k0 = np.minimum(pos.astype(np.int64), n_s - 2)
                frac = pos - k0
                rows = np.arange(R.size)[:, None, None]
                n += rho_k[j] * ((1.0 - frac) * tail_from[rows, k0] + frac * tail_from[rows, k0 + 1])
        inner = np.sum(weight * n, axis=(1, 2))
        total += rho_k[h] * rh * rh / float(np.sum(rho_k * r * r)) * float(np.sum(wu * inner))
    return total
