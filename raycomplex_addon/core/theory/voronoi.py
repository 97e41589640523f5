"""Poisson-model estimate of E[N_I] for the Voronoi-diagram method (Marton 1995; section 5.2, Table 6).

APPROXIMATE: unlike the grid, the cells here are made of the same centres that the ray hits, and we
did not find an exact reduction.  What is exact and what is not:

Exact facts about the Poisson-Voronoi tessellation of intensity rho (Okabe, Boots, Sugihara and Chiu,
"Spatial Tessellations", 2000, table 5.5.1; Moller 1989): typical cell volume 1/rho, surface
E[S] = (256 pi/3)^(1/3) Gamma(5/3) rho^(-2/3) = 5.821 rho^(-2/3), mean breadth E[b] = 1.458 rho^(-1/3),
2 + 48 pi^2/35 = 15.54 faces.  Faces per unit volume S_V = rho E[S] / 2 = 2.910 rho^(1/3), so a line
independent of the sites crosses S_V / 2 = 1.455 rho^(1/3) faces per unit length (stereology,
P_L = S_V / 2).  A convex body K at a uniform point meets rho E[vol(Z + K)] cells on average (Z the
typical cell), by Steiner: for a ball of radius r, m(r) = 1 + E[S] rho r + 2 pi E[b] rho r^2 +
4/3 pi rho r^3.

Approximations (each one named):
 (A1) cells visited: 1 + 1.455 rho^(1/3) E[t*], as if the ray were independent of the sites.  It is
      not: the segment before the hit has no centre within r, so the cells along it are larger than
      typical and this OVERESTIMATES, the more so at high occupancy (r comparable to rho^(-1/3)).
 (A2) spheres listed per visited cell (exact criterion: the sphere meets the cell): m(r), the number of
      cells a ball at a uniform point meets.  By mass transport the mean list of the typical cell is
      the mean number of cells a ball about a TYPICAL SITE meets, which is smaller (a site lies deep in
      its own cell); visited cells are breadth-biased (larger), which pushes the other way.
 (A3) no mailboxing, and no depletion of the visited cells' lists by the empty capsule.
 E[N_I] ~ (1 + 1.455 rho^(1/3) E[t*]) m(r).  The weak criterion (a sphere listed when no face plane
 separates it from the cell) lists the centres in the cell with every face pushed out by r, whose
 corners reach far beyond Z + B_r at the acute vertices of Voronoi cells: we give no number for it,
 only the observation that it grows fastest at high occupancy.

Against the paper (Table 6, r = 1): ours (exact criterion, volume origin) is about 72 at c = 0.5 %,
52 at 1 %, 27 at 5 %, 21 at 10 % and 15 at 50 %, against [7.5, 5571.7], [4.7, 2218.4], [1.6, 266.7],
[1.1, 110.1] and [0.4, 20.8]: our values sit inside every interval, which are 3 to 4 decades wide
(its lower ends are below one test, impossible for a method that tests at least the hit sphere).  The
measured 19 to 28 at c = 0.5 % are below ours because rays leave the finite scene (mean free path 267
against a cube side of 203 at n = 10,000); the measured 78 to 83 at c = 50 %, far above the paper's
upper end and ours, is the weak criterion, as the paper itself says.
"""
from __future__ import annotations

import math

from .grid import mean_first_hit
from .provocative import _check

SURFACE = (256.0 * math.pi / 3.0) ** (1.0 / 3.0) * math.gamma(5.0 / 3.0)   # E[S] rho^(2/3) = 5.821
BREADTH = 1.458                                                               # E[b] rho^(1/3) (Okabe et al.)
FACES = 2.0 + 48.0 * math.pi**2 / 35.0                                        # 15.54
CROSSINGS = SURFACE / 4.0                                                     # faces per unit length / rho^(1/3)


def cells_met_by_ball(rho: float, r: float) -> float:
    """m(r) = rho E[vol(Z + B_r)]: the mean number of cells a ball of radius r at a uniform point meets."""
    _check(rho, r)
    x = rho ** (1.0 / 3.0) * r
    return 1.0 + SURFACE * x + 2.0 * math.pi * BREADTH * x * x + 4.0 / 3.0 * math.pi * x**3


def voronoi_expected_tests(rho: float, r: float = 1.0, origin: str = "volume") -> dict:
    """Approximate E[N_I] of the Voronoi method, exact cell criterion, no mailboxing (module doc)."""
    _check(rho, r)
    et = mean_first_hit(rho, r, origin)
    cells = 1.0 + CROSSINGS * rho ** (1.0 / 3.0) * et
    m = cells_met_by_ball(rho, r)
    return {"N_I": cells * m, "cells": cells, "list": m, "mean_first_hit": et, "crossings_per_unit": CROSSINGS * rho ** (1.0 / 3.0),
            "origin": origin, "cell_test": "exact", "exact": False}
