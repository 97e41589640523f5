"""Worst-case scenes of section 2 / Table 2: their geometry, the grid's exact answers on them, and
N_I growing linearly in n on them while the Poisson scene's stays flat (Table 1 against Table 2)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agreement import assert_same_hits
from raycomplex_addon.core import build, poisson_scene, random_rays
from raycomplex_addon.core.model.worst_case_scenes import (WORST_CASES, common_point_scene, embedded_cluster_scene, line_scene,
                                               packed_scene, worst_case_scene)


def test_common_point_spheres_all_pass_through_the_point():
    p = np.array([1.0, -2.0, 0.5])
    s = common_point_scene(500, r=1.5, point=p, seed=3)
    dist = np.linalg.norm(s.centres - p, axis=1)
    np.testing.assert_allclose(dist, 1.5, rtol=1e-12)
    assert s.n == 500 and np.all(s.radii == 1.5)
    # the centres cover the sphere around p (not a cap): their mean is near p
    assert np.linalg.norm(s.centres.mean(axis=0) - p) < 0.3


def test_packed_spheres_all_contain_the_point():
    s = packed_scene(400, r=2.0, spread=0.25, seed=4)
    dist = np.linalg.norm(s.centres, axis=1)
    assert np.all(dist <= 0.5) and dist.max() > 0.4
    assert np.all(dist < s.radii)


def test_line_spheres_are_collinear_and_equally_spaced():
    s = line_scene(50, r=1.0, length=4.0, direction=(1.0, 2.0, 2.0), point=(3.0, 0.0, 0.0))
    u = np.array([1.0, 2.0, 2.0]) / 3.0
    rel = s.centres - np.array([3.0, 0.0, 0.0])
    along = rel @ u
    np.testing.assert_allclose(rel, along[:, None] * u[None, :], atol=1e-12)
    np.testing.assert_allclose(np.diff(along), 4.0 / 49, rtol=1e-9)
    assert math.isclose(along[0], -2.0) and math.isclose(along[-1], 2.0)


def test_embedded_cluster_keeps_the_poisson_box():
    s = embedded_cluster_scene(1000, c=5.0, fraction=0.25, seed=5)
    base = poisson_scene(n=1000, c=5.0, seed=5)
    assert s.n == 1000 and np.array_equal(s.box_lo, base.box_lo) and s.rho == base.rho
    dist = np.linalg.norm(s.centres[:250] - base.centre, axis=1)
    assert np.all(dist <= 0.5)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="n"):
        common_point_scene(0)
    with pytest.raises(ValueError, match="r"):
        packed_scene(10, r=-1.0)
    with pytest.raises(ValueError, match="direction"):
        line_scene(10, direction=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="fraction"):
        embedded_cluster_scene(10, fraction=1.5)
    with pytest.raises(ValueError, match="worst case"):
        worst_case_scene("spiral", 10)


@pytest.mark.parametrize("case", WORST_CASES)
def test_grid_is_exact_on_worst_cases(case):
    scene = worst_case_scene(case, 300, seed=6)
    rays = random_rays(scene, 300, "eye" if case == "embedded_cluster" else "volume", seed=6)
    for cell_test in ("exact", "weak"):
        for mailbox in (False, True):
            assert_same_hits(scene, rays, "grid", cell_test=cell_test, mailbox=mailbox)


def slope(ns, values):
    return float(np.polyfit(np.log(ns), np.log(values), 1)[0])


@pytest.mark.parametrize("case", WORST_CASES)
@pytest.mark.parametrize("resolution", ["pow2", "proportional"])
def test_grid_tests_grow_linearly_on_worst_cases(case, resolution):
    ns = [100, 200, 400, 800, 1600]
    means = []
    for n in ns:
        scene = worst_case_scene(case, n, seed=7)
        rays = random_rays(scene, 200, "eye" if case == "embedded_cluster" else "volume", seed=7)
        means.append(build("grid", scene, resolution=resolution).intersect(rays).tests.mean())
    assert slope(ns, means) > 0.7, (case, resolution, means)
    assert means[-1] > 0.3 * ns[-1]  # Theta(n): a fixed fraction of all spheres per ray


def test_poisson_tests_stay_flat_with_the_proportional_rule():
    ns = [8000, 32000]
    means = []
    for n in ns:
        scene = poisson_scene(n=n, c=5.0, seed=8)
        rays = random_rays(scene, 3000, "volume", seed=8)
        means.append(build("grid", scene, resolution="proportional").intersect(rays).tests.mean())
    assert means[1] / means[0] < 1.25, means  # against about 4x for a worst case over the same 4x in n
    assert means[1] < 40
