"""Poisson-model estimate of E[N_I] for the Voronoi-diagram method (Marton 1995; section 5.2, Table 6).

APPROXIMATE: the cells are made of the same centres the ray hits, and no exact reduction was found.
From exact facts of the Poisson-Voronoi tessellation (Okabe et al. 2000, table 5.5.1; Moller 1989:
surface 5.821 rho^(-2/3), mean breadth 1.458 rho^(-1/3), line crossings 1.455 rho^(1/3) per unit
length) and three named approximations (A1 cells visited as for a line independent of the sites, A2
spheres per visited cell m(r) by Steiner, A3 no mailboxing nor depletion):

    E[N_I] ~ (1 + 1.455 rho^(1/3) E[t*]) m(r)    (exact criterion; no number for the weak one)

Units: rho in 1/unit^3, r and t in the scene's unit.  The approximations' directions and the
comparison with Table 6: docs/algorithms/voronoi.md.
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
