"""Flatland scenes: random disjoint discs (the 2D analogue of section 5's model), random segments,
and adversarial configurations (the 2D analogues of :mod:`..model.worst_case_scenes`).

``random_discs`` (a hard-core process at occupancy c [%], close to Poisson at c <= 20 %),
``random_segments`` (uniform centres and orientations, redrawn while they cross or touch),
``row_scene`` (discs touching in a row: lists of length n), ``cluster_scene`` (a packed cluster of tiny
discs at the centre: Theta(n) tests for a grid) and ``ring_scene`` (discs on a circle about the eye).

Invariant: every scene is a :class:`flatscene.FlatScene`, which validates disjoint interiors.
Lengths in the scene unit.  Each generator: docs/algorithms/complementer_plane.md.
"""
from __future__ import annotations

import math

import numpy as np

from .flatscene import FlatScene, flat_scene


def _rng(seed):
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(2,))))


def _check(n, c):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be a non-negative integer, got n={n!r}")
    if not 0 < c < 60:
        raise ValueError(f"occupancy c must be in (0, 60) % for disjoint random discs, got c={c!r}")


def side_2d(n: int, c: float, r: float = 1.0) -> float:
    """Side of the square where n discs of radius r cover c % [scene unit]."""
    return math.sqrt(max(n, 1) * math.pi * r * r / (c / 100.0))


def random_discs(n: int, c: float = 10.0, r: float = 1.0, seed: int = 0) -> FlatScene:
    """n disjoint discs of radius r at occupancy c [%] (see the module docstring)."""
    _check(n, c)
    side = side_2d(n, c, r)
    rng = _rng(seed)
    pts = np.zeros((0, 2))
    while pts.shape[0] < n:  # vectorised rounds of dart throwing
        cand = rng.random((max(16, 2 * (n - pts.shape[0])), 2)) * side
        for x in cand:
            if pts.shape[0] == n:
                break
            if pts.shape[0] == 0 or np.min(np.sum((pts - x) ** 2, axis=1)) > (2 * r) ** 2:
                pts = np.vstack([pts, x])
    return flat_scene(pts, r, model=dict(kind="random_discs", n=n, c=float(c), r=float(r), seed=int(seed), side=side))


def random_segments(n: int, length: float = 2.0, c: float = 10.0, seed: int = 0) -> FlatScene:
    """n disjoint segments of ``length``, density as for discs of radius length/2 at occupancy c."""
    _check(n, c)
    side = side_2d(n, c, length / 2)
    rng = _rng(seed)
    segs = []
    for _ in range(1000 * max(n, 1)):
        if len(segs) == n:
            break
        m = rng.random(2) * side
        phi = rng.random() * math.pi
        h = 0.5 * length * np.array([math.cos(phi), math.sin(phi)])
        s = np.array([m - h, m + h])
        try:
            flat_scene(segments=np.array(segs + [s]))
        except ValueError:
            continue
        segs.append(s)
    return flat_scene(segments=np.array(segs).reshape(-1, 2, 2),
                      model=dict(kind="random_segments", n=n, length=float(length), c=float(c), seed=int(seed)))


def row_scene(n: int, r: float = 1.0) -> FlatScene:
    """n discs of radius r touching in a row: centres (2 r i, 0)."""
    _check(n, 10.0)
    c = np.stack([2.0 * r * np.arange(n), np.zeros(n)], axis=1)
    return flat_scene(c, r, model=dict(kind="row", n=n, r=float(r)))


def ring_scene(n: int, r: float = 1.0, gap: float = 0.5) -> FlatScene:
    """n discs of radius r equally spaced on a circle around the origin (neighbours ``gap`` * r apart)."""
    _check(n, 10.0)
    R = max(n * (2.0 + gap) * r / (2 * math.pi), 2.0 * r)
    a = 2 * math.pi * np.arange(n) / max(n, 1)
    return flat_scene(np.stack([R * np.cos(a), R * np.sin(a)], axis=1), r, model=dict(kind="ring", n=n, r=float(r)))


def cluster_scene(n: int, c: float = 10.0, fraction: float = 0.5, seed: int = 0) -> FlatScene:
    """Random discs (r = 1) of which a ``fraction`` is replaced by tiny discs (r = 0.01) packed on a
    small lattice at the square's centre (disjoint, gaps of 0.005)."""
    base = random_discs(n, c, 1.0, seed)
    k = int(round(fraction * n))
    side = base.model["side"]
    g = int(math.ceil(math.sqrt(max(k, 1))))
    ij = np.stack(np.meshgrid(np.arange(g), np.arange(g), indexing="ij"), -1).reshape(-1, 2)[:k]
    tiny = 0.5 * side + 0.025 * (ij - 0.5 * g)
    keep = base.centres[k:]
    far = np.min(np.abs(keep - 0.5 * side), axis=1) > 0.025 * g + 1.5
    keep = keep[far]
    centres = np.concatenate([tiny, keep])
    radii = np.concatenate([np.full(k, 0.01), np.ones(keep.shape[0])])
    return flat_scene(centres, radii, model=dict(kind="cluster", n=int(centres.shape[0]), c=float(c), seed=int(seed)))


def random_flat_rays(scene: FlatScene, m: int, seed: int = 0, margin: float = 1.0):
    """m rays with origins uniform in the scene's bounds (grown by ``margin``) and uniform directions:
    (origins (m, 2), directions (m, 2))."""
    lo, hi = scene.bounds() if scene.n else (np.zeros(2), np.ones(2))
    rng = _rng(seed + 7919)
    o = lo - margin + (hi - lo + 2 * margin) * rng.random((m, 2))
    phi = 2 * math.pi * rng.random(m)
    return o, np.stack([np.cos(phi), np.sin(phi)], axis=1)
