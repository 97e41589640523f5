"""The Poisson-model analysis (section 5): the provocative algorithm, mixed radii, the grid, Voronoi.

Modules (each documents its derivation and the paper's errata it corrects):
``provocative``  eqs. 8 to 19: v(R), f_t, V(R), the exact E[N_I] = 8/alpha^2 + 8/alpha + 4 (closed
                 form and eq. 11 integrated), eq. 18's bounds with the upper incomplete gamma, eqs. 16/17
                 as printed (the factor exp(-4 alpha/3)); alpha = rho pi r^3;
``mixed``        section 5.4: radii from a finite set, the exact integral evaluated numerically;
``grid``         the uniform grid: exact with mailboxing, bounds and an approximation without;
``voronoi``      the Voronoi method: an approximate estimate, its approximations named;
``montecarlo``   an independent Monte Carlo of the provocative count in the unbounded model.

Backwards compatible with the former ``theory.py``: ``provocative_expected_tests``, ``eq18_bounds``
and ``upper_gamma4`` are here under the same names.
"""
from .provocative import (alpha, eq16_17_printed, eq18_bounds, eq18_bounds_lower_gamma, eq18_corrected, eq18_main,
                          f_t, provocative_expected_tests, provocative_expected_tests_integral, upper_gamma,
                          upper_gamma4, v, V)
from .mixed import mixed_expected_tests
from .grid import cells_visited, grid_expected_tests, mean_first_hit
from .voronoi import voronoi_expected_tests
from .montecarlo import simulate_provocative

__all__ = ["alpha", "eq16_17_printed", "eq18_bounds", "eq18_bounds_lower_gamma", "eq18_corrected", "eq18_main", "f_t",
           "provocative_expected_tests", "provocative_expected_tests_integral", "upper_gamma", "upper_gamma4", "v", "V",
           "mixed_expected_tests", "cells_visited", "grid_expected_tests", "mean_first_hit", "voronoi_expected_tests",
           "simulate_provocative"]
