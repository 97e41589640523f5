"""The Poisson-model analysis of the provocative algorithm (section 5.1, eqs. 8 to 19), corrected.

Model: centres a Poisson process of intensity ``rho`` [1/unit^3], equal radii ``r`` [unit], one ray
from the eye in a uniform direction; alpha = rho pi r^3 (c = 100 * 4/3 alpha %) and lam = rho pi r^2
[1/unit].  Origin models ``free`` (eye in free space: v(R) = pi r^2 R), ``capsule`` (the paper's
literal eq. 13) and ``volume`` (exits count as hits: capsule minus lens).

Results: eq. 9 exactly E[N | R] = 1 + rho V(R) with V(R) = 4/3 pi ((R + r)^3 - r^3) - pi r^2 R;
eq. 11 exactly E[N_I] = 8/alpha^2 + 8/alpha + 4 (:func:`provocative_expected_tests`; numerically
:func:`provocative_expected_tests_integral`); the printed eq. 13 branch (:func:`v_eq13_printed`), eq. 18
with eq. 19's lower gamma (:func:`eq18_bounds_lower_gamma`) and eqs. 16, 17 (:func:`eq16_17_printed`)
are kept for the record; :func:`eq18_corrected` gives the valid bounds.  Units: R, r in the scene's
unit, rho in 1/unit^3, N_I dimensionless.  The corrections, step by step: docs/algorithms/provocative.md.
"""
from __future__ import annotations

import math

import numpy as np

ORIGINS = ("free", "capsule", "volume")


def _check(rho: float, r: float) -> None:
    for name, x in (("rho", rho), ("r", r)):
        if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) or not math.isfinite(x) or x <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {name}={x!r}")


def alpha(rho: float, r: float = 1.0) -> float:
    """alpha = rho pi r^3 (dimensionless; occupancy c = 100 * 4/3 alpha per cent)."""
    _check(rho, r)
    return rho * math.pi * r**3


def _origin(origin: str) -> None:
    if origin not in ORIGINS:
        raise ValueError(f"origin must be one of {', '.join(ORIGINS)}, got origin={origin!r}")


# -- eq. 13 and eq. 14: the empty region and the first-hit distribution ---------------------------
def capsule_volume(R, r: float = 1.0):
    """Volume of the points within r of a segment of length R: 4/3 pi r^3 + pi r^2 R [unit^3]."""
    R = np.asarray(R, dtype=float)
    return 4.0 / 3.0 * math.pi * r**3 + math.pi * r * r * R


def lens_volume(R, r: float = 1.0):
    """Volume of B(0, r) & B(R, r): pi/12 (4r + R)(2r - R)^2 for R <= 2r, else 0 [unit^3]."""
    R = np.asarray(R, dtype=float)
    return np.where(R < 2 * r, math.pi / 12.0 * (4 * r + R) * (2 * r - np.minimum(R, 2 * r)) ** 2, 0.0)


def v(R, r: float = 1.0, origin: str = "free"):
    """Corrected eq. 13: the volume that holds no centre iff the first hit lies beyond R (module doc)."""
    _origin(origin)
    R = np.asarray(R, dtype=float)
    if np.any(R < 0):
        raise ValueError(f"R must be >= 0, got R={R!r}")
    if origin == "free":
        return math.pi * r * r * R
    if origin == "capsule":
        return capsule_volume(R, r)
    return capsule_volume(R, r) - lens_volume(R, r)


def v_eq13_printed(R, r: float = 1.0):
    """Eq. 13 exactly as printed (its R <= 2r branch is not a volume we could identify)."""
    R = np.asarray(R, dtype=float)
    small = math.pi * (11.0 / 6.0 * r * r * R - 2.0 / 3.0 * R * R * r + R**3 / 12.0)
    return np.where(R > 2 * r, capsule_volume(R, r), small)


def survival(R, rho: float, r: float = 1.0, origin: str = "free"):
    """Eq. 14: Pr{t > R} = exp(-rho v(R)) (for ``capsule`` this is < 1 already at R = 0)."""
    _check(rho, r)
    return np.exp(-rho * v(R, r, origin))


def f_t(R, rho: float, r: float = 1.0, origin: str = "free"):
    """Corrected eq. 15: the density of the first-hit distance, -d/dR Pr{t > R} [1/unit].

    ``capsule`` has, besides this density, an atom 1 - exp(-4 alpha/3) at R = 0 (:func:`atom_at_zero`)."""
    _check(rho, r)
    R = np.asarray(R, dtype=float)
    lam = rho * math.pi * r * r
    if origin == "volume":
        dv = np.where(R < 2 * r, 2 * math.pi * r * r - math.pi * R * R / 4.0, math.pi * r * r)
        return rho * dv * survival(R, rho, r, origin)
    return lam * survival(R, rho, r, origin)


def atom_at_zero(rho: float, r: float = 1.0, origin: str = "free") -> float:
    """Pr{t = 0}: 1 - exp(-4 alpha/3) for ``capsule`` (eye inside a sphere), 0 otherwise."""
    _origin(origin)
    return -math.expm1(-4.0 / 3.0 * alpha(rho, r)) if origin == "capsule" else 0.0


def f_t_eq15_printed(R, rho: float, r: float = 1.0):
    """Eq. 15 as printed (both branches; the R <= 2r one is the derivative of the printed eq. 13)."""
    _check(rho, r)
    R = np.asarray(R, dtype=float)
    big = np.exp(-rho * math.pi * (4.0 * r**3 / 3.0 + r * r * R)) * rho * r * r * math.pi
    dv = math.pi * (11.0 / 6.0 * r * r - 4.0 / 3.0 * R * r + R * R / 4.0)
    small = np.exp(-rho * v_eq13_printed(np.minimum(R, 2 * r), r)) * rho * dv
    return np.where(R > 2 * r, big, small)


# -- eqs. 9 to 11: the tests given the hit distance, and their expectation ------------------------
def V(R, r: float = 1.0):
    """Exact eq. 9/10 volume (free eye): 4/3 pi ((R + r)^3 - r^3) - pi r^2 R [unit^3], every R >= 0."""
    R = np.asarray(R, dtype=float)
    return 4.0 / 3.0 * math.pi * ((R + r) ** 3 - r**3) - math.pi * r * r * R


def V_bounds_eq10(R, r: float = 1.0):
    """Eq. 10's (lower, upper) bounds on V(R); the lower one is V itself for a free eye."""
    low = V(R, r)
    return low, low + 4.0 / 3.0 * math.pi * r**3


def expected_tests_given_R(R, rho: float, r: float = 1.0):
    """Eq. 9: E[N_I | first hit at R] = 1 + rho V(R)."""
    _check(rho, r)
    return 1.0 + rho * V(R, r)


def provocative_expected_tests(rho: float, r: float = 1.0) -> float:
    """Exact E[N_I] of the provocative algorithm, eye in free space: 8/alpha^2 + 8/alpha + 4."""
    a = alpha(rho, r)
    return 8.0 / (a * a) + 8.0 / a + 4.0


def provocative_expected_tests_integral(rho: float, r: float = 1.0, tol: float = 1e-10) -> float:
    """Eq. 11 integrated numerically (scipy.integrate.quad, relative tolerance ``tol``) with the exact
    V(R) and the free-eye density; equals :func:`provocative_expected_tests` within ``tol``."""
    from scipy.integrate import quad

    _check(rho, r)
    if not (isinstance(tol, (int, float)) and 0 < tol < 1):
        raise ValueError(f"tol must be in (0, 1), got tol={tol!r}")
    lam = rho * math.pi * r * r
    # substitute u = lam R: int_0^inf (1 + rho V(u / lam)) e^-u du, a smooth integrand on [0, inf)
    val, _ = quad(lambda u: float(expected_tests_given_R(u / lam, rho, r)) * math.exp(-u), 0.0, math.inf,
                  epsabs=0.0, epsrel=tol, limit=200)
    return val


# -- eqs. 16 to 19 ---------------------------------------------------------------------------------
def upper_gamma4(z: float) -> float:
    """Gamma(4, z) = int_z^inf t^3 e^-t dt = 6 e^-z (1 + z + z^2/2 + z^3/6)."""
    return 6.0 * math.exp(-z) * (1.0 + z + z * z / 2.0 + z**3 / 6.0)


def upper_gamma(x: float, z: float) -> float:
    """Upper incomplete gamma Gamma(x, z) = int_z^inf t^(x-1) e^-t dt, x > 0 (scipy gammaincc * gamma)."""
    from scipy.special import gamma, gammaincc

    return float(gammaincc(x, z) * gamma(x))


def lower_gamma(x: float, z: float) -> float:
    """Lower incomplete gamma gamma(x, z) = int_0^z t^(x-1) e^-t dt: what eq. 19 prints."""
    from scipy.special import gamma, gammainc

    return float(gammainc(x, z) * gamma(x))


def eq18_main(rho: float, r: float = 1.0) -> float:
    """Eq. 18's common term 4 e^alpha Gamma(4, alpha) / (3 alpha^2) = 8/alpha^2 + 8/alpha + 4 + 4 alpha/3."""
    a = alpha(rho, r)
    return 4.0 * math.exp(a) / (3.0 * a * a) * upper_gamma4(a)


def eq18_bounds(rho: float, r: float = 1.0) -> tuple[float, float]:
    """Eq. 18's (lower, upper) bound as printed, with the UPPER incomplete gamma (module doc).

    The exact free-eye value lies alpha/3 below the printed lower bound."""
    a = alpha(rho, r)
    main = eq18_main(rho, r)
    return main - a, main + 5.0 * a + 74.0 * a * a


def eq18_bounds_lower_gamma(rho: float, r: float = 1.0) -> tuple[float, float]:
    """Eq. 18 with eq. 19's LOWER incomplete gamma, as printed: not bounds of anything (below 1 test)."""
    a = alpha(rho, r)
    main = 4.0 * math.exp(a) / (3.0 * a * a) * lower_gamma(4.0, a)
    return main - a, main + 5.0 * a + 74.0 * a * a


def eq18_corrected(rho: float, r: float = 1.0) -> tuple[float, float]:
    """Valid bounds by eq. 16/17's recipe with the free-eye density: (main - 4 alpha/3, main + 14 alpha/3
    + 74 alpha^2); the lower one is the exact value (V equals its lower bound)."""
    a = alpha(rho, r)
    main = eq18_main(rho, r)
    return main - 4.0 * a / 3.0, main + 14.0 * a / 3.0 + 74.0 * a * a


def eq16_17_printed(rho: float, r: float = 1.0, tol: float = 1e-10) -> tuple[float, float]:
    """Eqs. 17 (lower) and 16 (upper) as printed, integrated numerically: the printed density
    lam exp(-rho pi (4/3 r^3 + r^2 R)) carries exp(-4 alpha/3).  Closed forms: eq. 17 =
    exp(-4 alpha/3) (8/alpha^2 + 8/alpha + 4); eq. 16 = 74 alpha^2 + 6 alpha + exp(-4 alpha/3) main."""
    from scipy.integrate import quad

    _check(rho, r)
    lam = rho * math.pi * r * r
    dens = lambda R: math.exp(-rho * math.pi * (4.0 * r**3 / 3.0 + r * r * R)) * lam  # noqa: E731
    lo = lambda R: 1.0 + rho * float(V_bounds_eq10(R, r)[0])  # noqa: E731
    hi_v = lambda R: 1.0 + rho * float(V_bounds_eq10(R, r)[1])  # noqa: E731
    low = quad(lambda u: lo(u / lam) * dens(u / lam) / lam, 0.0, math.inf, epsabs=0.0, epsrel=tol, limit=200)[0]
    first = quad(lambda R: hi_v(R) * 3.0 * r * r * rho * math.pi, 0.0, 2 * r, epsabs=0.0, epsrel=tol)[0]
    second = quad(lambda u: hi_v(u / lam) * dens(u / lam) / lam, 0.0, math.inf, epsabs=0.0, epsrel=tol, limit=200)[0]
    return low, first + second


def summary(rho: float, r: float = 1.0) -> dict:
    """Every provocative-analysis number for one (rho, r): what ``scripts/theory.py provocative`` prints."""
    a = alpha(rho, r)
    lo, hi = eq18_bounds(rho, r)
    clo, chi = eq18_corrected(rho, r)
    p17, p16 = eq16_17_printed(rho, r, tol=1e-9)
    return {"rho": rho, "r": r, "c": 100.0 * 4.0 / 3.0 * a, "alpha": a, "mean_free_path": 1.0 / (rho * math.pi * r * r),
            "exact": provocative_expected_tests(rho, r), "exact_integral": provocative_expected_tests_integral(rho, r, 1e-9),
            "eq18_lower": lo, "eq18_upper": hi, "exact_minus_eq18_lower": provocative_expected_tests(rho, r) - lo,
            "corrected_lower": clo, "corrected_upper": chi, "eq17_printed": p17, "eq16_printed": p16,
            "free_eye_probability": math.exp(-4.0 * a / 3.0)}
