"""Mixed radii from a finite set (section 5.4): E[N_I] of the provocative algorithm, eye in free space.

Model: a marked Poisson process, centres of intensity rho [1/unit^3], each sphere's radius r_i with
probability p_i (independent marks): class i is a Poisson process of intensity rho_i = rho p_i.  The
eye (origin) is conditioned free: no class-i centre within r_i of it.

What the algorithm counts.  ``provocative.py`` sorts by centre distance |c| and stops before sphere
k when the suffix minimum of |c_j| - r_j (j >= k) exceeds the best hit; its count is
N = #{k : min_{j >= k} s_j <= t*} with s_j = |c_j| - r_j, i.e. N = #{spheres with |c| <= D} where
D = max{|c_j| : |c_j| - r_j <= t*} (the farthest-centred sphere that could start before the hit).

First hit.  Class i's spheres met within R have centres in the capsule of radius r_i about [0, R];
the free eye's balls lie inside them, so Pr{t* > R} = exp(-Lam R) with Lam = pi rho E[r^2]: the first
hit is exponential, and the hit class h has probability p_h r_h^2 / E[r^2], independent of R.  The
hit sphere's centre is c_h = R e + (x, sqrt(r_h^2 - x^2)) in the hit's local frame with the offset x
uniform on the disc of radius r_h, so with w = sqrt(r_h^2 - |x|^2) (density 2 w / r_h^2 on [0, r_h]),
|c_h| = sqrt(R^2 + r_h^2 + 2 R w).

Given the hit (R, class h, w), the other centres are Poisson outside the capsules.  By the Mecke
(Slivnyak) formula a class-j centre at distance s is counted iff s <= D, which is certain for
s <= M_j = max(|c_h|, R + r_j) and otherwise has probability 1 - exp(-mu(s)), mu(s) the mean number of
eligible centres beyond s: mu(s) = sum_k rho_k int_s^{R + r_k} A_k(u) du, A_k(u) the area of the
sphere of radius u outside class k's capsule.  Hence, exactly,

  E[N | R, h, w] = 1 + sum_j rho_j [ 4/3 pi M_j^3 - (4/3 pi r_j^3 + pi r_j^2 R)
                                     + int_{M_j}^{R + r_max} 4 pi s^2 (1 - e^{-mu(s)}) ds ]

  A_k(u) = 2 pi u^2 (1 + cos th(u)),  cos th = sqrt(1 - r_k^2/u^2)            (r_k < u <= sqrt(R^2 + r_k^2))
                                     cos th = (u^2 + R^2 - r_k^2) / (2 R u)   (up to R + r_k)
  (0 below r_k: inside the eye's ball; 4 pi u^2 beyond R + r_k), the part of the sphere of radius u
  outside the capsule being the cap about the ray's direction, cut by the cylinder or the end ball.

  E[N_I] = sum_h p_h r_h^2 / E[r^2]  int_0^inf Lam e^{-Lam R}  E_w[E[N | R, h, w]] dR.

For one radius, M = R + r, the last integral is empty and this is 8/alpha^2 + 8/alpha + 4.  We found
no closed form for several radii: :func:`mixed_expected_tests` evaluates the exact integral
numerically (Gauss-Laguerre in Lam R, Gauss-Legendre in w split at the kinks of M_j, trapezoid in s on
a fine grid, mu in closed form).  The count exceeds the equal-radius value at the same Lam: a big
sphere that might start before the hit makes every nearer small sphere count.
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
    evaluated numerically; ``n_*`` are quadrature sizes (the defaults: ~3e-5 relative, a few ms)."""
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
