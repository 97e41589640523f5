"""Worst-case scenes for the spatial subdivisions (section 2 and Table 2).

Section 2's object spaces on which the octree (and the regular grid, Table 2: Q(n) = O(n)) run in
linear time, as n spheres of radius ``r`` [scene unit]: ``common_point_scene`` (every sphere through
one point P), ``packed_scene`` (centres in a ball of radius ``spread`` * r about P), ``line_scene``
(centres on a segment through P) and ``embedded_cluster_scene`` (a Poisson scene with a packed cluster
at its centre).  No resolution rule helps: N_I of a ray reaching the cluster is Theta(n).

Invariants: ``box_lo``/``box_hi`` is the region the centres were drawn from; ``rho`` is n over the
volume of ``bounds`` (the box holding the spheres whole), since these are not Poisson scenes.
Each generator's geometry: docs/model.md.
"""
from __future__ import annotations

import numpy as np

from .._validate import as_finite_array, check_positive
from .scene import Scene, poisson_scene, scene_rng

WORST_CASES = ("common_point", "packed", "line", "embedded_cluster")


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    """n directions uniform on the unit sphere (Archimedes: z uniform in [-1, 1])."""
    u = rng.random((n, 2))
    z = 2.0 * u[:, 0] - 1.0
    phi = 2.0 * np.pi * u[:, 1]
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got n={n!r}")
    return int(n)


def _scene(centres: np.ndarray, r: float, lo: np.ndarray, hi: np.ndarray, model: dict) -> Scene:
    radii = np.full(centres.shape[0], float(r))
    vol = float(np.prod(hi - lo + 2.0 * r))
    return Scene(np.ascontiguousarray(centres + 0.0), radii, lo.astype(float), hi.astype(float),
                 centres.shape[0] / vol, model)


def common_point_scene(n: int, r: float = 1.0, point=(0.0, 0.0, 0.0), seed: int = 0) -> Scene:
    """n spheres of radius r all passing through ``point``: centres uniform on the sphere of radius r
    around it.  Region of the centres: the cube point +- r."""
    n = _check_n(n)
    check_positive(r, "r")
    p = as_finite_array(point, "point", shape=(3,))
    centres = p + r * _unit_vectors(scene_rng(seed), n)
    model = dict(kind="worst", case="common_point", n=n, r=float(r), point=p.tolist(), seed=int(seed))
    return _scene(centres, r, p - r, p + r, model)


def packed_scene(n: int, r: float = 1.0, spread: float = 0.5, point=(0.0, 0.0, 0.0), seed: int = 0) -> Scene:
    """n spheres of radius r with centres uniform in the ball of radius ``spread`` * r around
    ``point`` (spread < 1: every sphere contains the point).  Region: the cube point +- spread r."""
    n = _check_n(n)
    check_positive(r, "r")
    check_positive(spread, "spread")
    p = as_finite_array(point, "point", shape=(3,))
    rng = scene_rng(seed)
    dirs = _unit_vectors(rng, n)
    rad = spread * r * np.cbrt(rng.random(n))  # uniform in the ball: P(|x| < s) ~ s^3
    centres = p + rad[:, None] * dirs
    model = dict(kind="worst", case="packed", n=n, r=float(r), spread=float(spread), point=p.tolist(), seed=int(seed))
    return _scene(centres, r, p - spread * r, p + spread * r, model)


def line_scene(n: int, r: float = 1.0, length: float = 4.0, direction=(1.0, 0.0, 0.0), point=(0.0, 0.0, 0.0)) -> Scene:
    """n spheres of radius r with centres equally spaced on the segment of ``length`` [scene unit]
    centred at ``point`` along ``direction``.  Deterministic.  Region: the segment's bounding box."""
    n = _check_n(n)
    check_positive(r, "r")
    check_positive(length, "length")
    p = as_finite_array(point, "point", shape=(3,))
    u = as_finite_array(direction, "direction", shape=(3,))
    norm = float(np.sqrt(u @ u))
    if norm == 0:
        raise ValueError(f"direction must be non-zero, got direction={u.tolist()!r}")
    u = u / norm
    s = (np.arange(n) / max(n - 1, 1) - 0.5) * length if n > 1 else np.zeros(1)
    centres = p + s[:, None] * u
    lo, hi = centres.min(axis=0), centres.max(axis=0)
    model = dict(kind="worst", case="line", n=n, r=float(r), length=float(length), direction=u.tolist(), point=p.tolist())
    return _scene(centres, r, lo, hi, model)


def embedded_cluster_scene(n: int, c: float = 5.0, fraction: float = 0.5, spread: float = 0.5, seed: int = 0) -> Scene:
    """A Poisson scene of n spheres (r = 1, occupancy ``c`` [%]) in which a ``fraction`` of them is
    packed around the cube's centre instead (centres in the ball of radius ``spread``).  The box and
    rho are the Poisson scene's, so every resolution rule sees an ordinary scene; one cell holds the
    cluster (shoot the 'eye' origin model from the centre to hit it with every ray)."""
    n = _check_n(n)
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must be in [0, 1], got fraction={fraction!r}")
    base = poisson_scene(n=n, c=c, seed=seed)
    k = int(round(fraction * n))
    cluster = packed_scene(k, 1.0, spread, base.centre, seed=seed + 1).centres if k else np.zeros((0, 3))
    centres = np.concatenate([cluster, base.centres[k:]])
    model = dict(base.model, kind="worst", case="embedded_cluster", fraction=float(fraction), spread=float(spread))
    return Scene(np.ascontiguousarray(centres), base.radii.copy(), base.box_lo, base.box_hi, base.rho, model)


def worst_case_scene(case: str, n: int, seed: int = 0, **kwargs) -> Scene:
    """The worst-case scene ``case`` (one of :data:`WORST_CASES`) with n spheres."""
    if case == "common_point":
        return common_point_scene(n, seed=seed, **kwargs)
    if case == "packed":
        return packed_scene(n, seed=seed, **kwargs)
    if case == "line":
        return line_scene(n, **kwargs)
    if case == "embedded_cluster":
        return embedded_cluster_scene(n, seed=seed, **kwargs)
    raise ValueError(f"worst case must be one of {', '.join(WORST_CASES)}; got {case!r}")
