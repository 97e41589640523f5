"""The shared ray-sphere kernel on the hard cases, against exact high-precision references."""
from decimal import Decimal, getcontext

import numpy as np
import pytest

from raycomplex_addon.core import build, make_rays, user_scene
from raycomplex_addon.core.geometry.kernel import candidate_pairs, pair_hits

getcontext().prec = 80


def exact_t(o, d, c, r):
    """Smallest t >= 0 with |o + t d - c| = r, in 80-digit decimal arithmetic (no |d| = 1 assumed)."""
    o, d, c = ([Decimal(float(x)) for x in v] for v in (o, d, c))
    r = Decimal(float(r))
    f = [oi - ci for oi, ci in zip(o, c)]
    a = sum(x * x for x in d)
    b = sum(x * y for x, y in zip(d, f))
    cc = sum(x * x for x in f) - r * r
    disc = b * b - a * cc
    if disc < 0:
        return float("inf")
    sq = disc.sqrt()
    for t in sorted(((-b - sq) / a, (-b + sq) / a)):
        if t >= 0:
            return float(t)
    return float("inf")


def one(o, d, c, r):
    rays = make_rays([o], [d])
    return float(pair_hits(rays.origins, rays.directions, np.array([c], float), np.array([r], float))[0])


def test_tangent_ray_with_zero_discriminant_hits():
    # l = (0, -1, 0) exactly, disc = 1 - 1 = 0
    assert one([-5, 0, 0], [1, 0, 0], [0, 1, 0], 1.0) == 5.0


@pytest.mark.parametrize("dist", [1.0, 10.0, 1000.0])
def test_grazing_rays_one_part_in_1e12(dist):
    r = 1.0
    assert np.isfinite(one([-dist, r * (1 - 1e-12), 0], [1, 0, 0], [0, 0, 0], r))
    assert np.isinf(one([-dist, r * (1 + 1e-12), 0], [1, 0, 0], [0, 0, 0], r))


@pytest.mark.parametrize("seed", range(5))
def test_far_sphere_at_1e7_is_exact_to_1e_9(seed):
    rng = np.random.default_rng(seed)
    c = rng.normal(size=3)
    c = 1e7 * c / np.linalg.norm(c)
    target = c + rng.uniform(-0.9, 0.9, 3) / np.sqrt(3)  # a point inside the sphere
    o = rng.normal(size=3)
    d = target - o
    t = one(o, d, c, 1.0)
    ref = exact_t(o, make_rays([o], [d]).directions[0], c, 1.0)
    assert np.isfinite(ref) and abs(t - ref) <= 1e-9 * ref


def test_tiny_sphere_at_distance_one():
    r = 1e-6
    d = np.array([1.0, 0.3e-6, 0.0])
    t = one([0, 0, 0], d, [1, 0, 0], r)
    ref = exact_t([0, 0, 0], make_rays([[0, 0, 0]], [d]).directions[0], [1, 0, 0], r)
    assert abs(t - ref) <= 1e-12 * ref
    assert np.isinf(one([0, 0, 0], [1, 1.01e-6, 0], [1, 0, 0], r))


def test_origin_inside_hits_the_exit_point():
    assert one([0.25, 0, 0], [1, 0, 0], [0, 0, 0], 1.0) == 0.75
    assert one([0, 0, 0], [0, 0, -1], [0, 0, 0], 2.0) == 2.0


def test_origin_on_the_surface_going_in_and_out():
    # the t > 0 rule: going in, the roots are 0 and 2 r; the touch at the origin is not a hit, the
    # exit at 2 r is
    assert one([-1, 0, 0], [1, 0, 0], [0, 0, 0], 1.0) == 2.0
    # going out: both roots <= 0: it touches at t = 0 only, which is no hit (the sphere a secondary
    # ray leaves is also excluded by index, see test_naive_provocative)
    assert np.isinf(one([1, 0, 0], [1, 0, 0], [0, 0, 0], 1.0))
    assert np.isinf(one([1 + 1e-15 * 4, 0, 0], [1, 0, 0], [0, 0, 0], 1.0))


def test_behind_the_origin_misses():
    assert np.isinf(one([5, 0, 0], [1, 0, 0], [0, 0, 0], 1.0))


def test_float32_on_request():
    t32 = pair_hits(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), np.array([[10.0, 0.1, 0]]), np.array([1.0]), dtype=np.float32)
    t64 = pair_hits(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), np.array([[10.0, 0.1, 0]]), np.array([1.0]))
    assert t32.dtype == np.float64 and t32[0] != t64[0] and abs(t32[0] - t64[0]) < 1e-5


def test_the_prefilter_never_drops_a_hit():
    rng = np.random.default_rng(0)
    for scale in (1.0, 1e3, 1e6):
        c = rng.uniform(-1, 1, (400, 3)) * scale
        r = rng.uniform(0.01, 0.3, 400) * scale
        o = rng.uniform(-1, 1, (300, 3)) * scale
        d = make_rays(o, rng.normal(size=(300, 3))).directions
        # also aim rays exactly at points of the spheres' surfaces
        top = c[:50] + r[:50, None] * np.array([0.0, 1.0, 0.0])
        d[:50] = make_rays(o[:50], top - o[:50]).directions
        t = pair_hits(np.repeat(o, 400, 0), np.repeat(d, 400, 0), np.tile(c, (300, 1)), np.tile(r, 300)).reshape(300, 400)
        ri, si = candidate_pairs(o, d, c, r)
        kept = np.zeros((300, 400), bool)
        kept[ri, si] = True
        assert np.all(kept[np.isfinite(t)])
        assert kept.mean() < 0.9  # and it does filter


@pytest.mark.parametrize("offset", [0.0, 1e6])  # float32 resolves r >= 0.3 there (eps32 1e6 ~ 0.06)
@pytest.mark.parametrize("algorithm, options", [("naive", {}), ("provocative", {}), ("grid", {}), ("octree", {}),
                                                ("voronoi", {}), ("ray_classification", {})])
def test_float32_prefilter_keeps_every_float32_hit_far_from_zero(offset, algorithm, options):
    """The float32 kernel rounds its raw inputs (by eps32 |x|, ~0.06 at 1e6): the pre-filter must
    work on those rounded inputs, or it drops pairs the float32 kernel hits (issue 11's hard-case
    suite: 5 of 432 rays at 1e6).  Reference: float32 pair_hits on every pair, no filter."""
    rng = np.random.default_rng(7)
    n, m = 60, 3000
    centres = rng.uniform(-6, 6, (n, 3)) + offset
    radii = rng.uniform(0.3, 1.5, n)
    scene = user_scene(centres, radii)
    eye = centres.mean(axis=0)
    # grazing rays: aimed at a point 1 r (+- float32 rounding) off a sphere's centre, perpendicular
    k = rng.integers(0, n, m)
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    side = np.cross(d, rng.normal(size=(m, 3)))
    side /= np.linalg.norm(side, axis=1)[:, None]
    target = centres[k] + side * (radii[k] * (1 + rng.uniform(-3e-7, 3e-7, m)))[:, None]
    origins = np.broadcast_to(eye, (m, 3)) if algorithm == "provocative" else target - 20 * d
    rays = make_rays(origins, target - origins if algorithm == "provocative" else d)
    if algorithm == "provocative":
        options = {"eye": tuple(eye)}
    ri, si = np.repeat(np.arange(m), n), np.tile(np.arange(n), m)
    t = pair_hits(rays.origins[ri], rays.directions[ri], centres[si], radii[si], np.float32).reshape(m, n)
    ref_t = t.min(axis=1)
    ref_i = np.where(np.isfinite(ref_t), np.argmin(t, axis=1), -1)
    hits = build(algorithm, scene, dtype="float32", **options).intersect(rays)
    assert np.array_equal(hits.index, ref_i)
    assert np.array_equal(hits.t, ref_t)
