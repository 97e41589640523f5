"""The provocative algorithm's numba kernel against its NumPy reference, on what is particular to it.

The kernel walks the order one sphere at a time and stops at the first position the stop rule
allows; the NumPy code tests doubling chunks and stops only at chunk ends.  Both give the same bits
because the rule keeps the float32 margin (a later sphere cannot beat the best hit once it starts
beyond it by more than the margin): checked here against every chunk size, in both precisions, on
near ties, mixed radii, an eye inside spheres or on a surface, and a scene far from the origin.
(The general parity checks are tests/core/test_backends.py.)"""
from __future__ import annotations

import numpy as np
import pytest

from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.jit import runtime

pytestmark = pytest.mark.skipif(not runtime.available(), reason=f"numba cannot be imported: {runtime.import_error()}")


def same(ref, got, what):
    assert np.array_equal(ref.index, got.index), what
    assert np.array_equal(ref.t.view(np.int64), got.t.view(np.int64)), what
    assert np.array_equal(ref.tests, got.tests), what
    assert np.array_equal(ref.steps, got.steps), what


def with_near_twins(scene, eye, k, seed):
    """``scene`` plus, for k of its spheres, a twin 1e-7 relative farther from the eye along the same
    line, put first in index order: exact starts differ, float32 rounds them to ties or reverses
    them (the case the stop margin exists for)."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(scene.n, k, replace=False)
    twins = eye + (scene.centres[pick] - eye) * (1 + 1e-7)
    return user_scene(np.concatenate([twins, scene.centres]), np.concatenate([scene.radii[pick], scene.radii]))


def near_tie_rays(scene, eye, m, seed):
    """Rays from the eye aimed at sphere centres (their t is the start |c - eye| - r itself, where
    rounding decides) mixed with random directions."""
    rng = np.random.default_rng(seed)
    aim = scene.centres[rng.integers(0, scene.n, m // 2)] - eye
    d = np.concatenate([aim, rng.normal(size=(m - m // 2, 3))])
    return make_rays(np.broadcast_to(eye, d.shape), d)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("shift", [0.0, 1e5])
def test_every_chunk_size_gives_the_kernel_answer(dtype, shift):
    scene = poisson_scene(n=1500, c=40.0, radii=[0.3, 1.0, 2.5], seed=7, origin=(shift, -shift, shift))
    eye = scene.centre
    scene = with_near_twins(scene, eye, 300, seed=2)
    rays = near_tie_rays(scene, eye, 4000, seed=1)
    got = build("provocative", scene, eye=tuple(eye), dtype=dtype, backend="numba").intersect(rays)
    for first_chunk in (1, 3, 16, 5000):
        ref = build("provocative", scene, eye=tuple(eye), dtype=dtype, backend="numpy", first_chunk=first_chunk).intersect(rays)
        same(ref, got, f"{dtype} shift {shift} first_chunk {first_chunk}")
    brute = build("naive", scene, dtype=dtype, backend="numpy").intersect(rays)
    assert np.array_equal(brute.index, got.index) and np.array_equal(brute.t, got.t)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_eye_inside_spheres_and_on_a_surface(dtype):
    # the eye inside two nested spheres (their exits are the hits), then on sphere 3's surface
    # leaving it (origin_sphere = 3: that sphere is skipped, and still counted in N_I)
    scene = user_scene([[0, 0, 0], [0.5, 0, 0], [4, 0, 0], [0, 0, 1.0], [0, 3, 0], [-3, 0, 0]], [2.0, 3.0, 1.0, 1.0, 0.5, 1.0])
    rng = np.random.default_rng(2)
    d = np.concatenate([[[1, 0, 0], [0, 0, 1], [0, 0, -1], [0, 1, 0], [-1, 0, 0]], rng.normal(size=(300, 3))])
    for own in (-1, 3):
        rays = make_rays(np.zeros_like(d), d, np.full(d.shape[0], own))
        ref = build("provocative", scene, eye=(0, 0, 0), dtype=dtype, backend="numpy", first_chunk=2).intersect(rays)
        got = build("provocative", scene, eye=(0, 0, 0), dtype=dtype, backend="numba").intersect(rays)
        same(ref, got, f"{dtype} origin_sphere {own}")
        assert own < 0 or not np.any(got.index == own)


def test_trace_counts_what_the_kernel_answers():
    """trace() walks the NumPy path; its N_I, sphere and t equal the compiled batch answer."""
    scene = poisson_scene(n=800, c=50.0, seed=5).without_spheres_containing(poisson_scene(n=800, c=50.0, seed=5).centre)
    rays = random_rays(scene, 40, "eye", seed=3)
    acc = build("provocative", scene, backend="numba")
    for q in range(len(rays)):
        tr = acc.trace(rays.origins[q], rays.directions[q])
        h = acc.intersect(acc._trace_ray(rays.origins[q], rays.directions[q]))  # the bits the trace sees
        assert (tr.tests, tr.index, tr.t) == (h.tests[0], h.index[0], h.t[0])
