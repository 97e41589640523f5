import math

import numpy as np
import pytest

from raycomplex_addon.core import c_from_rho, mean_free_path, poisson_scene, rho_from_c, side_length, user_scene


def test_rho_and_c_are_inverse_and_match_the_paper():
    # the paper's tables: c = 5 % with r = 1 is rho = 0.0119, c = 50 % is 0.119
    assert rho_from_c(5.0) == pytest.approx(0.01190, abs=5e-5)
    assert rho_from_c(50.0) == pytest.approx(0.1190, abs=5e-4)
    for c in (0.5, 1, 2, 5, 10, 20, 50):
        assert c_from_rho(rho_from_c(c, 1.5), 1.5) == pytest.approx(c, rel=1e-12)


def test_derived_quantities():
    rho = rho_from_c(5.0)
    assert side_length(10000, rho) ** 3 * rho == pytest.approx(10000, rel=1e-12)
    assert mean_free_path(rho) == pytest.approx(1 / (rho * math.pi))
    # mixed radii: E[r^2] and E[r^3] with proportions
    assert mean_free_path(0.01, [1, 2], [0.5, 0.5]) == pytest.approx(1 / (0.01 * math.pi * 2.5))
    assert c_from_rho(0.01, [1, 2], [3, 1]) == pytest.approx(100 * 4 / 3 * math.pi * 0.01 * (0.75 + 0.25 * 8))


def test_fixed_count_scene_fills_the_cube_with_the_requested_density():
    s = poisson_scene(n=20000, c=5.0, seed=3)
    assert s.n == 20000 and s.centres.shape == (20000, 3)
    assert np.all(s.centres >= s.box_lo) and np.all(s.centres <= s.box_hi)
    assert s.side == pytest.approx(side_length(20000, rho_from_c(5.0)))
    assert s.c == pytest.approx(5.0)
    # uniform: each octant of the cube holds an eighth, within 5 sigma
    octant = ((s.centres - s.box_lo) > s.side / 2) @ np.array([1, 2, 4])
    counts = np.bincount(octant, minlength=8)
    assert np.all(np.abs(counts - 2500) < 5 * math.sqrt(2500))


def test_poisson_count_varies_around_n():
    counts = [poisson_scene(n=1000, c=5.0, count="poisson", seed=s).n for s in range(40)]
    assert len(set(counts)) > 10
    assert abs(np.mean(counts) - 1000) < 5 * math.sqrt(1000 / 40)


def test_radius_mix_follows_the_proportions():
    s = poisson_scene(n=40000, c=10.0, radii=[1.0, 2.0, 4.0], proportions=[0.5, 0.3, 0.2], seed=1)
    share = [np.mean(s.radii == r) for r in (1.0, 2.0, 4.0)]
    assert share == pytest.approx([0.5, 0.3, 0.2], abs=0.01)
    assert s.c == pytest.approx(10.0, rel=0.05)


def test_same_seed_same_scene_other_seed_other_scene():
    a, b = poisson_scene(n=500, c=5, seed=7), poisson_scene(n=500, c=5, seed=7)
    assert np.array_equal(a.centres, b.centres) and np.array_equal(a.radii, b.radii)
    assert not np.array_equal(a.centres, poisson_scene(n=500, c=5, seed=8).centres)


def test_scene_origin_translates():
    a = poisson_scene(n=100, c=5, seed=1)
    b = poisson_scene(n=100, c=5, seed=1, origin=(1e6, 0, -3))
    assert np.allclose(b.centres - a.centres, [1e6, 0, -3])


def test_free_point_conditioning_removes_exactly_the_spheres_containing_it():
    s = poisson_scene(n=5000, c=50.0, seed=2)
    p = s.centres[0]  # certainly inside sphere 0
    f = s.without_spheres_containing(p)
    assert f.n == s.n - int(np.sum(np.sum((s.centres - p) ** 2, 1) <= s.radii**2))
    assert np.all(np.sum((f.centres - p) ** 2, 1) > f.radii**2)


@pytest.mark.parametrize("kwargs, match", [
    (dict(n=10, c=float("nan")), "c must be a finite number, got c=nan"),
    (dict(n=10, c=float("inf")), "c=inf"),
    (dict(n=10, c=0.0), r"c must be in \(0, 100\) per cent, got c=0.0"),
    (dict(n=10, c=100.0), "got c=100.0"),
    (dict(n=10, c=-5), "got c=-5"),
    (dict(n=-1, c=5), "n must be a non-negative integer, got n=-1"),
    (dict(n=2.5, c=5), "got n=2.5"),
    (dict(n=10, c=5, r=0.0), r"r must be a finite number > 0, got r=0.0"),
    (dict(n=10, c=5, r=-1.0), "got r=-1.0"),
    (dict(n=10, c=5, r=float("nan")), "got r=nan"),
    (dict(n=10, c=5, radii=[]), r"radii must not be empty"),
    (dict(n=10, c=5, radii=[1, -2]), r"radii must be > 0, got radii=\[1.0, -2.0\]"),
    (dict(n=10, c=5, radii=[1, 2], proportions=[]), "proportions must have one entry per radius"),
    (dict(n=10, c=5, radii=[1, 2], proportions=[0, 0]), "positive sum"),
    (dict(n=10, c=5, radii=[1, 2], proportions=[1, float("nan")]), "proportions must be finite, got nan"),
    (dict(n=10, c=5, proportions=[1.0]), "proportions need radii"),
    (dict(n=10), "give exactly one of c and rho"),
    (dict(n=10, c=5, rho=0.1), "give exactly one of c and rho"),
    (dict(n=10, rho=-0.1), "rho must be a finite number > 0, got rho=-0.1"),
    (dict(n=10, c=5, count="sometimes"), "count must be 'fixed' or 'poisson', got count='sometimes'"),
    (dict(n=10, c=5, origin=(0, float("inf"), 0)), "origin must be finite, got inf at index 1"),
])
def test_bad_scene_arguments_name_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        poisson_scene(**kwargs)


def test_user_scene_validation_and_defaults():
    s = user_scene([[0, 0, 0], [2, 0, 0]], 0.5)
    assert s.n == 2 and np.all(s.radii == 0.5)
    lo, hi = s.bounds
    assert np.allclose(lo, [-0.5, -0.5, -0.5]) and np.allclose(hi, [2.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="radii must be > 0, got radius -1.0 at index 1"):
        user_scene([[0, 0, 0], [1, 1, 1]], [1.0, -1.0])
    with pytest.raises(ValueError, match="centres must be finite, got nan"):
        user_scene([[0, float("nan"), 0]], 1.0)
    with pytest.raises(ValueError, match="one entry per centre"):
        user_scene([[0, 0, 0]], [1.0, 2.0])
    assert user_scene(np.zeros((0, 3)), np.zeros(0)).n == 0
