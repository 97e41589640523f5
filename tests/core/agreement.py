"""Shared checks: an algorithm's answers against the naive brute force, and hard-case scenes."""
from __future__ import annotations

import numpy as np

from raycomplex_addon.core import build, make_rays, user_scene


def brute_force(scene, rays, dtype="float64"):
    """The reference answer: the naive algorithm, one block, one thread."""
    return build("naive", scene, dtype=dtype, workers=1).intersect(rays)


def assert_same_hits(scene, rays, algorithm: str, rtol: float = 1e-9, **options):
    """Build ``algorithm`` on ``scene`` and check every ray against the brute force: the same sphere
    index and t within ``rtol`` relative (exact agreement is expected; the kernel is shared)."""
    acc = build(algorithm, scene, **options)
    got = acc.intersect(rays)
    ref = brute_force(scene, rays, options.get("dtype", "float64"))
    bad = np.flatnonzero(got.index != ref.index)
    assert bad.size == 0, (f"{algorithm} {options}: {bad.size} of {len(rays)} rays disagree; first ray {bad[0]}: "
                           f"o={rays.origins[bad[0]].tolist()} d={rays.directions[bad[0]].tolist()} "
                           f"got sphere {got.index[bad[0]]} t={got.t[bad[0]]!r}, naive sphere {ref.index[bad[0]]} t={ref.t[bad[0]]!r}")
    hit = ref.index >= 0
    assert np.all(np.isinf(got.t[~hit])), f"{algorithm}: a miss with finite t"
    np.testing.assert_allclose(got.t[hit], ref.t[hit], rtol=rtol, atol=0)
    assert np.all(got.tests >= 0) and np.all(got.steps >= 0)
    return acc, got, ref


def lattice_scene(k: int = 4, spacing: float = 3.0, r: float = 1.0):
    """k^3 spheres on a cubic lattice: many equal distances (cospherical sites, tied cell planes)."""
    g = np.arange(k) * spacing
    c = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return user_scene(c, r)


def axis_rays(scene, per_axis: int = 8, seed: int = 0):
    """Axis-parallel rays (both signs, with -0.0 components) through lattice and sphere-centre lines."""
    rng = np.random.default_rng(seed)
    lo, hi = scene.bounds
    o, d = [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            dirs = np.full((per_axis, 3), -0.0)
            dirs[:, axis] = sign
            start = scene.centres[rng.integers(0, scene.n, per_axis)].copy()
            start[:, axis] = lo[axis] - 1.0 if sign > 0 else hi[axis] + 1.0
            o.append(start), d.append(dirs)
    return make_rays(np.concatenate(o), np.concatenate(d))
