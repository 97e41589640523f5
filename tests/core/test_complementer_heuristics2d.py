"""The 2D heuristics the complementer plane is compared with agree with the brute force."""
import numpy as np
import pytest

from raycomplex_addon.core.worstcase.flatscene import brute_force, flat_rays
from raycomplex_addon.core.worstcase.heuristics2d import FlatGrid, FlatProvocative
from raycomplex_addon.core.worstcase.scenes2d import cluster_scene, random_discs, random_flat_rays, random_segments, row_scene


@pytest.mark.parametrize("make", [lambda: random_discs(150, 20, seed=1), lambda: row_scene(20),
                                  lambda: random_segments(40, seed=2), lambda: cluster_scene(100, seed=3)])
def test_grid_and_provocative_agree_with_brute_force(make):
    scene = make()
    o, d = random_flat_rays(scene, 5000, seed=4)
    rays = flat_rays(o, d)
    t, i, tests = FlatGrid(scene).query(rays)
    bt, bi = brute_force(scene, rays)
    assert np.array_equal(i, bi) and np.array_equal(t[bi >= 0], bt[bi >= 0])
    assert np.all(tests >= 0) and tests.mean() < scene.n
    lo, hi = scene.bounds()
    eye_rays = flat_rays(np.tile(0.5 * (lo + hi) + 0.0123, (5000, 1)), d)
    t, i, tests = FlatProvocative(scene, eye_rays.origins[0]).query(eye_rays)
    bt, bi = brute_force(scene, eye_rays)
    assert np.array_equal(i, bi) and np.array_equal(t[bi >= 0], bt[bi >= 0])
    with pytest.raises(ValueError, match="from its eye"):
        FlatProvocative(scene, eye_rays.origins[0]).query(rays)


def test_grid_storage_is_linear_in_n():
    small, big = FlatGrid(random_discs(100, 10, seed=5)), FlatGrid(random_discs(400, 10, seed=5))
    assert 2.0 < big.memory_bytes / small.memory_bytes < 8.0
