"""Poisson-model prediction of E[N_I] for the uniform grid (FTK86 3DDDA; section 5.2, Table 3).

Model: centres Poisson(rho) [1/unit^3], radius r [unit], cubic cells of width ``a`` [unit] at a
uniform phase; the ray starts uniform in space (``volume``: an exit counts as a hit) or in free space
(``outside``), in a uniform direction.  First hit S(t) = exp(-rho v(t)); cells visited
1 + (3/2a) E[t*] exactly; with mailboxing E[N_I] = rho sum_k E[S(t_k) vol(New_k)] exactly (the
step-pattern rates by Gauss-Legendre quadrature over directions); without it an exact upper bound
and one named approximation (the depletion of a cell's list, face as a half-space).

Invariants: :func:`grid_expected_tests` returns the exact bounds with the approximate value between
them; criteria ``exact`` (rounded cube, Steiner) and ``weak`` (box grown by r).  The derivation and the
comparison with Table 3 (and the command behind it): docs/algorithms/grid.md.
"""
from __future__ import annotations

import math

import numpy as np

from .provocative import _check

CELL_TESTS = ("exact", "weak")
ORIGINS = ("volume", "outside")
_GL_T = np.polynomial.legendre.leggauss(48)
_GL_D = np.polynomial.legendre.leggauss(10)  # 1e-6 relative on N_I (checked against 40)


def _args(rho, r, a, cell_test, origin):
    _check(rho, r)
    if isinstance(a, bool) or not isinstance(a, (int, float, np.integer, np.floating)) or not math.isfinite(a) or a <= 0:
        raise ValueError(f"cell width a must be a finite number > 0, got a={a!r}")
    if cell_test not in CELL_TESTS:
        raise ValueError(f"cell_test must be one of {', '.join(CELL_TESTS)}, got cell_test={cell_test!r}")
    if origin not in ORIGINS:
        raise ValueError(f"origin must be one of {', '.join(ORIGINS)}, got origin={origin!r}")


def survival(t, rho: float, r: float = 1.0, origin: str = "volume"):
    """S(t) = Pr{t* > t} for the grid's origin models (module doc)."""
    t = np.asarray(t, dtype=float)
    if origin == "outside":
        return np.exp(-rho * math.pi * r * r * t)
    small = 2 * math.pi * r * r * t - math.pi * t**3 / 12.0
    big = 4.0 / 3.0 * math.pi * r**3 + math.pi * r * r * t
    return np.exp(-rho * np.where(t < 2 * r, small, big))


def _t_nodes(rho, r, origin):
    """Nodes and weights of int_0^inf S(t) g(t) dt: Gauss-Legendre on [0, 2r] and, beyond, in
    y = 1 - exp(-lam (t - 2r)) (S is exponential there)."""
    x, w = _GL_T
    lam = rho * math.pi * r * r
    t1 = r * (x + 1.0)
    w1 = r * w * survival(t1, rho, r, origin)
    y = (x + 1.0) / 2.0
    t2 = 2 * r - np.log1p(-y) / lam
    w2 = w / 2.0 / lam * float(survival(2 * r, rho, r, origin))
    return np.concatenate([t1, t2]), np.concatenate([w1, w2])


def mean_first_hit(rho: float, r: float = 1.0, origin: str = "volume") -> float:
    """E[t*] = int_0^inf S(t) dt [unit]: 1/lam for ``outside``."""
    _check(rho, r)
    if origin == "outside":
        return 1.0 / (rho * math.pi * r * r)
    t, w = _t_nodes(rho, r, origin)
    return float(np.sum(w))


def cells_visited(rho: float, r: float, a: float, origin: str = "volume") -> float:
    """E[cells visited] = 1 + 3/(2a) E[t*] (exact in the model)."""
    _args(rho, r, a, "exact", origin)
    return 1.0 + 1.5 / a * mean_first_hit(rho, r, origin)


def list_volume(a: float, r: float, cell_test: str) -> float:
    """Volume of the centres a cell lists: Steiner's rounded cube (exact) or (a + 2r)^3 (weak)."""
    if cell_test == "weak":
        return (a + 2 * r) ** 3
    return a**3 + 6 * a * a * r + 3 * math.pi * a * r * r + 4.0 / 3.0 * math.pi * r**3


def _directions():
    """Gauss-Legendre nodes on the positive octant (z = cos th in (0,1), phi in (0, pi/2)), weights sum 1."""
    x, w = _GL_D
    z, wz = (x + 1) / 2, w / 2
    phi, wp = (x + 1) * math.pi / 4, w / 2
    Z, PHI = np.meshgrid(z, phi, indexing="ij")
    s = np.sqrt(1 - Z * Z)
    d = np.stack([s * np.cos(PHI), s * np.sin(PHI), Z], axis=-1).reshape(-1, 3)
    return d, np.outer(wz, wp).ravel()


_DIRS = _directions()


def _pattern_rates(t, a):
    """Direction-averaged rates per unit length, at ray parameter t, of crossings whose previous
    crossing (after 0) is on another axis (q2) and whose two previous ones are on the two other
    axes (q3); see the module doc.  t: (T,) -> (q2, q3) each (T,)."""
    d, wd = _DIRS
    P = a / d                                           # (D, 3) periods
    T = np.asarray(t, float)[:, None]                   # (T, 1)
    q2 = np.zeros((T.shape[0], d.shape[0]))
    q3 = np.zeros_like(q2)
    for i in range(3):
        j, l = [k for k in range(3) if k != i]
        Pi = P[None, :, i]
        x = np.minimum(Pi, T)
        stay = 1.0
        for k in (j, l):
            stay = stay * np.maximum(0.0, 1.0 - x / P[None, :, k])
        q2 += (1.0 - stay) / Pi
        for jj, ll in ((j, l), (l, j)):
            Pj, Pl = P[None, :, jj], P[None, :, ll]
            A = np.minimum(x, Pl)
            # int_0^{Pj} max(0, min(A - u, Pj)) du
            I = np.where(A <= Pj, A * A / 2.0,
                         np.where(A >= 2 * Pj, Pj * Pj, Pj * (A - Pj) + (Pj * Pj - (A - Pj) ** 2) / 2.0))
            q3 += I / (Pj * Pl) / Pi
    return q2 @ wd, q3 @ wd


def _depletion(t, a, r):
    """Approximate mean vol(L_k & H(t)) of a cell entered at t (half-space model, module doc)."""
    x, w = _GL_T
    th = (x + 1) * math.pi / 4                          # (0, pi/2)
    wt = w * math.pi / 4 * 2 * np.cos(th) * np.sin(th)  # crossing-angle density 2 cos sin
    b = a / 2 + r
    length = np.minimum(r / np.cos(th), b / np.sin(th))[None, :]
    T = np.asarray(t, float)[:, None]
    return (math.pi * r * r * np.minimum(length, T)) @ wt + 2.0 / 3.0 * math.pi * r**3


def grid_expected_tests(rho: float, r: float = 1.0, a: float = 2.0, cell_test: str = "exact", mailbox: bool = True,
                        origin: str = "volume") -> dict:
    """Poisson-model E[N_I] of the uniform grid of cell width ``a`` (module doc).

    Returns ``N_I`` (exact with mailboxing; with the approximate depletion without), ``lower`` and
    ``upper`` (exact bounds; equal to N_I with mailboxing), ``cells`` (E[cells visited]),
    ``mean_first_hit`` and the model's name."""
    _args(rho, r, a, cell_test, origin)
    if not isinstance(mailbox, (bool, np.bool_)):
        raise ValueError(f"mailbox must be True or False, got mailbox={mailbox!r}")
    if a < 2 * r:
        raise ValueError(f"the grid prediction is derived for cells at least one sphere diameter wide (a >= 2r); "
                         f"got a={a!r}, r={r!r}")
    t, w = _t_nodes(rho, r, origin)
    Et = mean_first_hit(rho, r, origin)
    L = list_volume(a, r, cell_test)
    first = L - (4.0 / 3.0 * math.pi * r**3 if origin == "outside" else 0.0)
    cross = 1.5 / a * Et                                # E[sum_{k>=1} S(t_k)]
    if cell_test == "weak":
        new = a * (a + 2 * r) ** 2 * cross
    else:
        q2, q3 = _pattern_rates(t, a)
        Ec = (1 - math.pi / 4) * r * r * (a + 4 * r / 3)
        Vc = (math.pi / 2 - 4.0 / 3.0) * r**3
        new = (a**3 + 4 * a * a * r + math.pi * a * r * r) * cross - Ec * float(w @ q2) - Vc * float(w @ q3)
    mb = rho * (first + new)
    upper = rho * (first + L * cross)
    approx = upper - rho * 1.5 / a * float(w @ _depletion(t, a, r))
    value = mb if mailbox else min(max(approx, mb), upper)
    return {"N_I": value, "lower": mb, "upper": upper if not mailbox else mb, "cells": 1.0 + cross,
            "mean_first_hit": Et, "a": a, "cell_test": cell_test, "mailbox": bool(mailbox), "origin": origin,
            "exact": bool(mailbox)}
