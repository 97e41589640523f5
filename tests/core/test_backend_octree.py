"""The octree's numba backend beyond tests/core/test_backends.py: the two step counters apart
(``intersect_stats``), origins beyond the margin's cover mixed with near ones in one batch (the
kernel flags them, the brute force answers them), a root that is a leaf, a mailbox shared by the
rays of one parallel chunk, and rays that start deep inside the dense top."""
from __future__ import annotations

import numpy as np
import pytest

from raycomplex_addon.core import Rays, build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.jit import runtime

pytestmark = pytest.mark.skipif(not runtime.available(), reason=f"numba cannot be imported: {runtime.import_error()}")


def same(a, b, what):
    for key in ("index", "tests", "steps"):
        bad = np.flatnonzero(getattr(a, key) != getattr(b, key))
        assert bad.size == 0, f"{what}: {key} differs on {bad.size} rays (first {bad[:1]})"
    assert np.array_equal(a.t.view(np.int64), b.t.view(np.int64)), f"{what}: t bits differ"


def pair(scene, **options):
    return build("octree", scene, backend="numpy", **options), build("octree", scene, backend="numba", **options)


@pytest.mark.parametrize("options", [{}, {"mailbox": True, "cell_test": "weak"}, {"leaf_size": 1, "max_depth": 9}])
def test_leaf_and_internal_steps_apart(options):
    scene = poisson_scene(n=4000, c=5.0, seed=21)
    rays = random_rays(scene, 6000, "surface", seed=22)
    a, b = pair(scene, **options)
    assert b.backend == "numba" and b.top_depth > 0  # the dense-top start is exercised
    ha, sa = a.intersect_stats(rays)
    hb, sb = b.intersect_stats(rays)
    same(ha, hb, f"intersect_stats {options}")
    for key in ("leaf_steps", "internal_steps"):
        assert np.array_equal(sa[key], sb[key]), key
    assert np.array_equal(hb.steps, sb["leaf_steps"] + sb["internal_steps"])
    same(hb, b.intersect(rays), "intersect_stats against intersect")


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_far_origins_mixed_with_near_ones(dtype):
    scene = poisson_scene(n=600, c=5.0, seed=23)
    near = random_rays(scene, 300, "volume", seed=24)
    rng = np.random.default_rng(25)
    target = scene.centres[rng.integers(0, scene.n, 100)]
    o = target + rng.normal(size=(100, 3)) * 1e6  # far beyond FAR_OCTREE local scales
    d = target - o
    rays = make_rays(np.concatenate([near.origins, o]), np.concatenate([near.directions, d]),
                     np.concatenate([near.origin_sphere, np.full(100, -1)]))
    a, b = pair(scene, dtype=dtype)
    ha, hb = a.intersect(rays), b.intersect(rays)
    same(ha, hb, f"far origins {dtype}")
    assert np.all(hb.tests[300:] == scene.n) and np.all(hb.steps[300:] == 0)  # the brute force answered them
    assert np.mean(hb.tests[:300]) < scene.n / 4


def test_root_leaf_and_empty_leaves():
    scene = user_scene(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 3.0, 1.0]]), np.array([1.0, 0.5, 0.7]))
    rng = np.random.default_rng(26)
    rays = make_rays(rng.uniform(-4, 4, (500, 3)), rng.normal(size=(500, 3)))
    for options in ({}, {"leaf_size": 0, "max_depth": 5}):
        a, b = pair(scene, **options)
        same(a.intersect(rays), b.intersect(rays), f"tiny scene {options}")


def test_mailbox_shared_within_a_chunk():
    """With the mailbox, a chunk's rays share one stamp array (stamp = the ray's index): a sphere
    tested by the previous ray must still be tested by the next one."""
    scene = poisson_scene(n=300, c=30.0, seed=27)
    o = np.repeat(scene.centre[None], 3000, axis=0)  # many rays through the same spheres, one after another
    d = np.random.default_rng(28).normal(size=(3000, 3))
    rays = Rays(o, d / np.linalg.norm(d, axis=1)[:, None], np.full(3000, -1, np.int64), "given")
    a, b = pair(scene, mailbox=True, cell_test="weak", leaf_size=2)
    same(a.intersect(rays), b.intersect(rays), "mailbox, one eye")
