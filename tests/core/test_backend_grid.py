"""The grid's numba backend on the paths tests/core/test_backends.py does not reach: rays entering
only the box grown by the pad, origins beyond the pad's cover (the brute force), and the compiled
build's lists (the same arrays as the NumPy build's)."""
from __future__ import annotations

import numpy as np
import pytest

from raycomplex_addon.core import build, make_rays, user_scene
from raycomplex_addon.core.geometry import frame
from raycomplex_addon.core.geometry.slab import clip
from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.model.rays import random_rays
from raycomplex_addon.core.model.scene import poisson_scene

pytestmark = pytest.mark.skipif(not runtime.available(), reason=f"numba cannot be imported: {runtime.import_error()}")
OPTIONS = [dict(cell_test=ct, mailbox=mb) for ct in ("exact", "weak") for mb in (True, False)]


def answers(scene, rays, backend, **options):
    h = build("grid", scene, backend=backend, workers=2, **options).intersect(rays)
    return h.index, h.t.view(np.int64), h.tests, h.steps


def assert_same(scene, rays, **options):
    ref, got = answers(scene, rays, "numpy", **options), answers(scene, rays, "numba", **options)
    for key, a, b in zip(("index", "t bits", "tests", "steps"), ref, got):
        bad = np.flatnonzero(a != b)
        assert bad.size == 0, f"{options}: {key} differs on {bad.size} rays, first {bad[:1]}: numpy {a[bad[:1]]}, numba {b[bad[:1]]}"
    return ref


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_rays_entering_only_the_padded_box(dtype):
    """Origins just outside the grid's box (within the pad) going along a face: the NumPy grid enters
    them in the box grown by the pad; the kernel must too (the same tests and steps)."""
    rng = np.random.default_rng(7)
    scene = user_scene(rng.uniform(-4, 4, (60, 3)), rng.uniform(0.3, 1.0, 60))
    acc = build("grid", scene, backend="numpy", dtype=dtype)
    lo, hi, pad = acc._lo, acc._hi, acc.pad
    k = 400
    o = rng.uniform(lo, hi, (k, 3))
    axis = rng.integers(0, 3, k)
    side = rng.integers(0, 2, k)
    o[np.arange(k), axis] = np.where(side == 1, hi[axis] + pad / 2, lo[axis] - pad / 2)
    d = rng.normal(size=(k, 3))
    d[np.arange(k), axis] = 0.0  # parallel to the face it lies beyond
    rays = make_rays(o + acc.ref, d)
    _, _, inside = clip(rays.origins - acc.ref, rays.directions + 0.0, lo, hi)
    _, _, inside_pad = clip(rays.origins - acc.ref, rays.directions + 0.0, lo - pad, hi + pad)
    only_pad = inside_pad & ~inside
    assert only_pad.sum() > k // 2  # the case is reached
    for options in OPTIONS:
        ref = assert_same(scene, rays, dtype=dtype, **options)
        assert np.all(ref[3][only_pad] > 0)  # they were walked, not dropped


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_far_origins_get_the_brute_force(dtype):
    """Origins beyond frame.FAR local scales, and in float32 beyond twice the scale from 0 (the float32
    cover; 2.5 scales from the scene's centre), get the brute force in both backends (N_I = n, no step); nearer ones the walk."""
    scene = poisson_scene(n=500, c=10.0, seed=2)
    acc = build("grid", scene, backend="numpy", dtype=dtype)
    rng = np.random.default_rng(3)
    near = random_rays(scene, 200, "volume", seed=3)
    dist = np.repeat([2.5, 4.0 * frame.FAR], 200) * acc.scale  # far in float32 only, far in both
    u = rng.normal(size=(400, 3))
    far_o = scene.centre + u / np.abs(u).max(axis=1)[:, None] * dist[:, None]
    towards = scene.centres[rng.integers(0, scene.n, 400)] - far_o
    rays = make_rays(np.concatenate([near.origins, far_o]), np.concatenate([near.directions, towards]))
    far = frame.far_rays(rays.origins - acc.ref, acc.scale, ref=acc.ref, dtype=acc.dtype)
    expect = np.concatenate([np.zeros(200, bool), np.full(200, dtype == "float32"), np.ones(200, bool)])
    assert np.array_equal(far, expect)
    for options in OPTIONS:
        ref = assert_same(scene, rays, dtype=dtype, **options)
        assert np.all(ref[2][far] == scene.n) and np.all(ref[3][far] == 0)
        assert np.any(ref[0][far] >= 0) and np.all(ref[3][~far] > 0)
