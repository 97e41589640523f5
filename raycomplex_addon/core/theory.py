"""The Poisson-model analysis of the provocative algorithm (section 5.1, eqs. 9 to 19).

Notation: a = rho pi r^3 (dimensionless), lambda = rho pi r^2 (1 / mean free path).

Exact value (derived here).  Take the eye in free space (no sphere contains it; the analysis needs
this, otherwise the ray starts inside a sphere).  Given the eye is free, the distance R to the first
hit is exponential with rate lambda: no centre may lie in the capsule of points within r of the
segment [0, R], of volume 4/3 pi r^3 + pi r^2 R, and the ball of radius r about the eye is empty by
the conditioning, so Pr{t > R | free} = exp(-lambda R) for every R >= 0.  (Eq. 13's branch for
R <= 2r is not this volume, and its two branches disagree at R = 2r; eqs. 16/17 as printed carry an
extra factor exp(-4a/3), the probability that the eye is free, which the conditional density drops.)
The provocative algorithm tests exactly the spheres with |c| - r < R (see provocative.py): the hit
sphere and the centres in the ball of radius R + r outside the capsule, so eq. 9 holds with
V(R) = 4/3 pi ((R + r)^3 - r^3) - pi r^2 R, the lower bound of eq. 10 (exact here for every R).
Integrating (1 + rho V(R)) lambda exp(-lambda R) with E[R^k] = k! / lambda^k gives

    E[N_I] = 8 / a^2 + 8 / a + 4.

Eq. 18, with the UPPER incomplete gamma Gamma(4, a) = 6 e^-a (1 + a + a^2/2 + a^3/6) (eq. 19 prints
the lower one, which makes the bounds negative), reduces to the lower bound 8/a^2 + 8/a + 4 + a/3 and
the upper bound 8/a^2 + 8/a + 4 + 19a/3 + 74a^2.  The exact value lies a/3 below eq. 18's lower
bound: eq. 18 integrates with the unconditional density, whose factor exp(-4a/3) (the eye being free)
shifts it; a/3 is 0.125 at c = 50 % and far below Monte Carlo resolution at low occupancy.
both are evaluated by :func:`eq18_bounds`.  The full theory module (issue 6) builds on this.
"""
from __future__ import annotations

import math


def _a(rho: float, r: float) -> float:
    if not (rho > 0 and r > 0 and math.isfinite(rho) and math.isfinite(r)):
        raise ValueError(f"rho and r must be finite and > 0, got rho={rho!r}, r={r!r}")
    return rho * math.pi * r**3


def upper_gamma4(z: float) -> float:
    """Gamma(4, z) = int_z^inf t^3 e^-t dt = 6 e^-z (1 + z + z^2/2 + z^3/6)."""
    return 6.0 * math.exp(-z) * (1.0 + z + z * z / 2.0 + z**3 / 6.0)


def eq18_bounds(rho: float, r: float = 1.0) -> tuple[float, float]:
    """Eq. 18's lower and upper bound on E[N_I], with the upper incomplete gamma (see module doc)."""
    a = _a(rho, r)
    main = 4.0 * math.exp(a) / (3.0 * a * a) * upper_gamma4(a)
    return main - a, main + 5.0 * a + 74.0 * a * a


def provocative_expected_tests(rho: float, r: float = 1.0) -> float:
    """Exact E[N_I] of the provocative algorithm for an eye in free space: 8/a^2 + 8/a + 4, a = rho pi r^3."""
    a = _a(rho, r)
    return 8.0 / (a * a) + 8.0 / a + 4.0
