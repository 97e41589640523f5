"""Poisson-model prediction of E[N_I] for the uniform grid (FTK86 3DDDA; section 5.2, Table 3).

Model.  Centres Poisson(rho), radius r; cubic cells of width ``a`` [unit]; the ray starts at a point
uniform in space (origin model ``volume``: possibly inside spheres, and then the exit of such a sphere
is its hit, the kernel's rule) or uniform in free space (``outside``), in a uniform direction; the
grid's phase relative to the origin is uniform.  The grid visits cells C_0, C_1, ... in ray order and
stops in the first cell whose exit is at or beyond the best hit (the nearest hit lies in that cell, so
it stops exactly in the cell holding the true first hit t*).  Cell k lists the spheres that meet it
(``exact``: centre within r of the cube, the rounded cube L of volume a^3 + 6a^2 r + 3 pi a r^2 +
4/3 pi r^3 by Steiner's formula) or whose bounding box overlaps it (``weak``: the box grown by r,
(a + 2r)^3).  Without mailboxing N_I sums the lists of the visited cells; with it a sphere is tested
once.

First hit.  Pr{t* > t} = S(t) = exp(-rho v(t)): ``outside``: v = pi r^2 t (see provocative.py);
``volume``: no centre in the capsule about [0, t] minus the lens of the two end balls (a sphere holding
both ends is not left before t): v = 2 pi r^2 t - pi t^3/12 for t <= 2r, 4/3 pi r^3 + pi r^2 t beyond
(this is an eq. 13 with two branches that do meet at 2r).  E[t*] = int S.

Cells.  Given the direction d, cell-plane crossings of axis i form a periodic sequence of rate |d_i|/a
with a uniform phase, independent of the spheres, so E[cells visited] = 1 + (3/2a) E[t*] exactly
(E|d_x| + E|d_y| + E|d_z| = 3/2), and a cell entered at t is visited iff t* >= t, probability S(t).

Mailboxing: exact.  By the Mecke formula E[N_I] = rho sum_k E[S(t_k) vol(New_k \\ H(t_k))] where
New_k = L_k minus the earlier cells' L and H(t) the centres hit before t.  A sphere hit before t_k has
its hit point in an earlier cell, which lists it, so New_k & H(t_k) is empty: E[N_I] = rho sum_k
E[S(t_k) vol(New_k)].  For a >= 2r only the last three cells can overlap L_k, and:
  weak:  vol(New_k) = a (a + 2r)^2 for every k >= 1 (the grown boxes of a monotone staircase);
  exact: vol(New_k) = F - E_c [steps k-1, k on different axes] - V_c [steps k-2, k-1, k all different],
         F = a^3 + 4 a^2 r + pi a r^2 (Steiner for the 2a x a x a box minus one rounded cube),
         E_c = (1 - pi/4) r^2 (a + 4r/3) (the corner of two edge-diagonal rounded cubes outside the
         middle one), V_c = (pi/2 - 4/3) r^3 (the vertex analogue).
The step-pattern rates come from the independent uniform phases: a crossing of axis i at t has its
previous crossing on another axis, after the start, with probability 1 - prod_{j != i}(1 -
min(P_i, t, P_j)/P_j), P_i = a/|d_i|; the three-distinct case likewise (:func:`_pattern_rates`).  They
are averaged over directions by Gauss-Legendre quadrature on the octant and integrated against S(t).
With an ``outside`` origin the eye's ball, inside L_0, is empty: subtract 4/3 pi r^3 from cell 0.

Without mailboxing: E[N_I] = rho sum_k E[S(t_k) (vol L - vol(L_k & H(t_k)))].  The first term is
exact, rho vol(L) E[cells], and an upper bound; the mailbox value is a lower bound.  The depletion
vol(L_k & H(t_k)) (spheres listed in cell k but hit before the ray reached it) depends on how the ray
enters the cell; we APPROXIMATE it by the face seen as a half-space: a ray crossing at angle th to the
face normal has the capsule part pi r^2 min(r / cos th, b / sin th, t) + 2/3 pi r^3 within r of the
face, b = a/2 + r the mean lateral room on the grown face (a heuristic cap for grazing rays), averaged
over the crossing-angle distribution 2 cos th sin th dth.  This is the one approximate number here;
:func:`grid_expected_tests` returns the exact bounds with it.

Against the paper (Table 3, a in [1, 2] rho^(-1/3), r = 1; ours: weak criterion, no mailbox, volume
origin, at a = rho^(-1/3) and 2 rho^(-1/3)):

  c [%]    ours          paper's theory     paper measured
  0.5      77 .. 239     [483.6, 1154.3]    48 .. 162
  1        55 .. 166     [304.6, 747.7]     51 .. 136
  5        29 .. 79      [104.2, 290.1]     37 .. 82
  10       24 .. 61      [65.6, 202.9]      32 .. 69
  50       18 .. 44      [22.4, 114.3]      28 .. 61

(``python scripts/theory.py -- grid --c C --a A --cell-test weak --no-mailbox``.)  Our range covers the
measurements at c >= 5 % (the sawtooth of the power-of-two resolution moves a within [1, 2)
rho^(-1/3)), while the paper's interval lies 2 to 6 times above its own measurements at low occupancy.
The paper blames finite scenes (rays that leave without a hit); that explains measured < model, but
not an interval above our exact upper bound (the no-depletion value): the thesis's interval is a
loose bound, not the mean.  At c = 50 % the paper's upper end 114 is 2.6 times ours: the weak
criterion, which the paper offers as the reason for its measured excess, is already in our number.
Checked against the core grid (tests/core/test_theory.py; 16 scenes of 47,000 spheres: exact-criterion
mailbox values within 0.4 % and the approximate no-mailbox values within 1 %).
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
