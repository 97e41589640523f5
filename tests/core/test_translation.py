"""Translation invariance (issue 11, "scenes far from the origin degrade to brute force").

Every structure is built and traversed in local coordinates (geometry/frame.py), the exact test runs
on the raw ones.  Two kinds of scene:

* a *dyadic* Poisson scene: coordinates rounded to multiples of 2^-10, so x + T is exact for every
  translation T used here (T <= 1e12 < 2^40, where float64 spacing is 2^-12) and T is a multiple
  of the frame's power-of-two unit.  The translated scene is then exactly the same scene, and the
  math allows identity: per ray the same sphere, the same t bits, the same N_I and steps as at T = 0
  (ray coherence: N_I within 1 %, see below);
* the raw Poisson scene translated in float64: centres move by up to half an ulp of T (6e-5 at
  1e12), so it is a slightly different scene; answers must still equal the naive ones on the
  translated scene bit for bit, and mean N_I / steps stay within 1 % of T = 0 (a perturbation of
  1e-4 of a cell changes a list only for spheres that close to a cell face: expected change ~1e-4
  relative; before the fix the grid's N_I was 38 % higher at 1e9 and n at 1e11).

Rounding bites in the grazing-ray test: rays tangent to spheres (within 1e-4, the rounding of a
coordinate at 1e12), where the raw-coordinate kernel's hit/miss decision hinges on the last bits,
and in the far-ray test (origins 1e8 box sizes away: the brute force path).
"""
from __future__ import annotations

import numpy as np
import pytest

from raycomplex_addon.core import build
from raycomplex_addon.core.model.rays import Rays, random_rays
from raycomplex_addon.core.model.scene import Scene, poisson_scene

SHIFTS = (0.0, 1e6, 1e9, 1e12)
Q = 2.0**10  # dyadic grid of the exact scenes: 2^-10

CONFIGS = [
    ("grid", {}), ("grid", {"cell_test": "weak"}), ("grid", {"mailbox": False}),
    ("grid", {"resolution": "proportional", "k": 2.0}),
    ("octree", {}), ("octree", {"cell_test": "weak", "mailbox": True}),
    ("voronoi", {}), ("voronoi", {"cell_test": "weak", "mailbox": False}),
    ("ray_classification", {}), ("ray_classification", {"M": 2, "horizon": 1.0}),
]
EYE_CONFIGS = [("provocative", {}), ("ray_coherence", {}), ("ray_coherence", {"lazy": False, "N": 20})]


def _q(x):
    return np.round(np.asarray(x) * Q) / Q


def dyadic_scene(n=1500, seed=3):
    sc = poisson_scene(n=n, c=5.0, seed=seed)
    return Scene(_q(sc.centres), sc.radii.copy(), _q(sc.box_lo), _q(sc.box_hi), sc.rho, dict(sc.model))


def shifted(scene, T):
    return Scene(scene.centres + T, scene.radii, scene.box_lo + T, scene.box_hi + T, scene.rho, dict(scene.model))


def dyadic_rays(scene, m=2500):
    """Volume, boundary and surface rays with dyadic origins (surface ones pulled 2^-9 inside their
    sphere, so rounding to the grid keeps them in its ball)."""
    parts = []
    for model in ("volume", "boundary"):
        r = random_rays(scene, m, model, seed=5)
        parts.append((_q(r.origins), r.directions, r.origin_sphere))
    r = random_rays(scene, m, "surface", seed=6)
    c = scene.centres[r.origin_sphere]
    nrm = (r.origins - c) / scene.radii[r.origin_sphere, None]
    parts.append((_q(c + (scene.radii[r.origin_sphere, None] - 2.0**-9) * nrm), r.directions, r.origin_sphere))
    o, d, own = (np.concatenate(v) for v in zip(*parts))
    return Rays(o, d, own, "given")


def moved(rays, T):
    return Rays(rays.origins + T, rays.directions, rays.origin_sphere, rays.model)


def bits(t):
    return np.asarray(t, np.float64).view(np.int64)


def answer(name, scene, rays, **opt):
    return build(name, scene, workers=1, **opt).intersect(rays)


def assert_like_naive(name, opt, scene, rays, got):
    ref = answer("naive", scene, rays)
    bad = np.flatnonzero((got.index != ref.index) | (bits(got.t) != bits(ref.t)))
    assert bad.size == 0, (f"{name} {opt}: {bad.size} rays differ from naive; ray {bad[0]}: got {got.index[bad[0]]} "
                           f"t={got.t[bad[0]]!r}, naive {ref.index[bad[0]]} t={ref.t[bad[0]]!r}")


@pytest.fixture(scope="module")
def dyadic():
    sc = dyadic_scene()
    return sc, dyadic_rays(sc)


@pytest.mark.parametrize("name,opt", CONFIGS, ids=[f"{a}-{'-'.join(f'{k}={v}' for k, v in o.items()) or 'default'}" for a, o in CONFIGS])
def test_exact_translation_changes_nothing(dyadic, name, opt):
    scene0, rays0 = dyadic
    base = answer(name, scene0, rays0, **opt)
    assert_like_naive(name, opt, scene0, rays0, base)
    for T in SHIFTS[1:]:
        sc, rays = shifted(scene0, T), moved(rays0, T)
        assert np.array_equal(sc.centres - T, scene0.centres) and np.array_equal(rays.origins - T, rays0.origins)
        got = answer(name, sc, rays, **opt)
        assert_like_naive(name, opt, sc, rays, got)
        assert np.array_equal(got.index, base.index) and np.array_equal(bits(got.t), bits(base.t)), (name, T)
        assert np.array_equal(got.tests, base.tests), (name, opt, T, got.tests.mean(), base.tests.mean())
        assert np.array_equal(got.steps, base.steps), (name, opt, T, got.steps.mean(), base.steps.mean())


@pytest.mark.parametrize("name,opt", EYE_CONFIGS, ids=[f"{a}-{'-'.join(f'{k}={v}' for k, v in o.items()) or 'default'}" for a, o in EYE_CONFIGS])
def test_exact_translation_eye_rays(dyadic, name, opt):
    """Eye rays (provocative, ray coherence) and, for ray coherence, surface rays.  The eye is the
    box centre, exact at every T (dyadic box).  Ray coherence's origin tolerance includes the world
    rounding of a surface point (4 eps |c|, ~1e-3 at 1e12), which enters its lower bounds: N_I may
    move by the few list entries whose bound lies within that of the best hit, so 1 % there;
    provocative depends on differences c - eye only: identical."""
    scene0, rays0 = dyadic
    eye0 = scene0.centre
    models = [random_rays(scene0, 3000, "eye", seed=7, eye=eye0)]
    if name == "ray_coherence":
        models.append(Rays(rays0.origins[-2500:], rays0.directions[-2500:], rays0.origin_sphere[-2500:], "given"))
    for r0 in models:
        base = answer(name, scene0, r0, **opt)
        assert_like_naive(name, opt, scene0, r0, base)
        for T in SHIFTS[1:]:
            sc, rays = shifted(scene0, T), moved(r0, T)
            assert np.array_equal(sc.centre, eye0 + T)
            got = answer(name, sc, rays, **opt)
            assert_like_naive(name, opt, sc, rays, got)
            assert np.array_equal(got.index, base.index) and np.array_equal(bits(got.t), bits(base.t))
            if name == "provocative":
                assert np.array_equal(got.tests, base.tests), (T, got.tests.mean(), base.tests.mean())
            else:
                assert abs(got.tests.mean() - base.tests.mean()) <= 0.01 * base.tests.mean(), (T, got.tests.mean(), base.tests.mean())
                assert abs(got.steps.mean() - base.steps.mean()) <= 0.01 * base.steps.mean()


@pytest.mark.parametrize("name,opt", CONFIGS[::2] + EYE_CONFIGS[:2], ids=lambda v: v if isinstance(v, str) else None)
def test_float_translation(name, opt):
    """The raw Poisson scene and rays translated in float64 (coordinates rounded at each T)."""
    scene0 = poisson_scene(n=1500, c=5.0, seed=11)
    eye_algo = name in ("provocative", "ray_coherence")
    base = None
    for T in SHIFTS:
        sc = shifted(scene0, T)
        if eye_algo:
            rays = random_rays(sc, 3000, "eye", seed=12, eye=sc.centre)
        else:
            r0 = random_rays(scene0, 4000, "volume", seed=12)
            rays = moved(r0, T)
        got = answer(name, sc, rays, **opt)
        assert_like_naive(name, opt, sc, rays, got)
        if base is None:
            base = got
            continue
        assert abs(got.tests.mean() - base.tests.mean()) <= 0.01 * base.tests.mean(), (name, T, got.tests.mean(), base.tests.mean())
        assert abs(got.steps.mean() - base.steps.mean()) <= 0.01 * max(base.steps.mean(), 1.0), (name, T)


@pytest.mark.parametrize("name", ["grid", "octree", "voronoi", "ray_classification"])
def test_grazing_rays_at_large_translations(name):
    """Rays tangent to spheres, 1e-5 inside or outside (below the 1.2e-4 coordinate spacing at 1e12),
    at cell faces of every size: the raw kernel's decision hinges on rounding; the structure must
    still offer it every sphere it could call a hit."""
    rng = np.random.default_rng(13)
    scene0 = poisson_scene(n=800, c=10.0, seed=14)
    for T in (1e9, 1e12):
        sc = shifted(scene0, T)
        k = 3000
        j = rng.integers(0, sc.n, k)
        d = rng.normal(size=(k, 3))
        d /= np.linalg.norm(d, axis=1)[:, None]
        p = rng.normal(size=(k, 3))
        p -= np.einsum("ij,ij->i", p, d)[:, None] * d
        p /= np.linalg.norm(p, axis=1)[:, None]
        off = sc.radii[j] + rng.choice([-1e-5, 0.0, 1e-5], k)
        o = sc.centres[j] + off[:, None] * p - rng.uniform(0.5, 5.0, k)[:, None] * d
        rays = Rays(o, d, np.full(k, -1, np.int64), "given")
        got = answer(name, sc, rays)
        assert_like_naive(name, {}, sc, rays, got)
        assert np.mean(got.tests) < 0.2 * sc.n  # not the brute force


@pytest.mark.parametrize("name", ["grid", "octree", "voronoi", "ray_classification"])
def test_far_rays_get_the_brute_force(name):
    """Origins 1e8 box sizes from the scene (beyond the pad's cover, geometry.frame.FAR): answered
    like the naive algorithm, with N_I = n."""
    sc = shifted(poisson_scene(n=500, c=5.0, seed=15), 1e9)
    rng = np.random.default_rng(16)
    target = sc.centres[rng.integers(0, sc.n, 200)]
    o = target + rng.normal(size=(200, 3)) * 1e9
    d = target - o
    d /= np.linalg.norm(d, axis=1)[:, None]
    rays = Rays(o, d, np.full(200, -1, np.int64), "given")
    got = answer(name, sc, rays)
    assert_like_naive(name, {}, sc, rays, got)
    assert np.all(got.tests == sc.n)
