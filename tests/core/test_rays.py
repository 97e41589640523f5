import numpy as np
import pytest

from raycomplex_addon.core import ORIGIN_MODELS, make_rays, poisson_scene, random_rays
from raycomplex_addon.core.model.rays import BLOCK


@pytest.fixture(scope="module")
def scene():
    return poisson_scene(n=3000, c=20.0, seed=5)


def test_directions_are_normalised_and_minus_zero_canonicalised():
    r = make_rays([[0, 0, 0]] * 3, [[-0.0, 0.0, 3.0], [1e-300, -0.0, 0.0], [1e300, 1e300, 0]])
    assert np.allclose(np.linalg.norm(r.directions, axis=1), 1.0)
    assert not np.any(np.signbit(r.directions[r.directions == 0]))
    assert np.array_equal(r.directions[1], [1.0, 0.0, 0.0])
    assert np.all(r.origin_sphere == -1) and r.model == "given"


@pytest.mark.parametrize("d, match", [
    ([[0.0, 0.0, 0.0]], r"directions must be non-zero, got \[0.0, 0.0, 0.0\] at index 0"),
    ([[1.0, float("nan"), 0.0]], "directions must be finite, got nan at index"),
    ([[1.0, 0.0, float("-inf")]], "directions must be finite, got -inf"),
])
def test_bad_directions_are_rejected(d, match):
    with pytest.raises(ValueError, match=match):
        make_rays([[0, 0, 0]], d)


def test_bad_origins_and_counts_are_rejected(scene):
    with pytest.raises(ValueError, match="origins must be finite, got inf"):
        make_rays([[float("inf"), 0, 0]], [[1, 0, 0]])
    with pytest.raises(ValueError, match="same number of rays"):
        make_rays([[0, 0, 0], [1, 1, 1]], [[1, 0, 0]] * 3)
    with pytest.raises(ValueError, match="origin model must be one of .*got 'nowhere'"):
        random_rays(scene, 10, "nowhere")
    with pytest.raises(ValueError, match="ray count must be a non-negative integer, got -3"):
        random_rays(scene, -3)


@pytest.mark.parametrize("model", ORIGIN_MODELS)
def test_every_model_is_recorded_seeded_and_prefix_stable(scene, model):
    a = random_rays(scene, 70000, model, seed=2)
    b = random_rays(scene, 100, model, seed=2)
    assert a.model == model and len(a) == 70000
    assert np.array_equal(a.origins[:100], b.origins) and np.array_equal(a.directions[:100], b.directions)
    assert not np.array_equal(random_rays(scene, 100, model, seed=3).directions, b.directions)
    assert np.allclose(np.linalg.norm(a.directions, axis=1), 1.0)


def test_directions_are_uniform_on_the_sphere(scene):
    d = random_rays(scene, 200000, "volume", seed=1).directions
    assert np.abs(d.mean(axis=0)).max() < 0.01
    assert np.allclose((d**2).mean(axis=0), 1 / 3, atol=0.01)


def test_origin_models_put_origins_where_they_say(scene):
    inside = lambda p: np.any(np.sum((p[:, None, :] - scene.centres[None]) ** 2, -1) <= scene.radii**2, axis=1)
    v = random_rays(scene, 2000, "volume", seed=1)
    assert np.all((v.origins >= scene.box_lo) & (v.origins <= scene.box_hi))
    assert 0.05 < inside(v.origins).mean() < 0.4  # c = 20 %: some origins inside spheres
    o = random_rays(scene, 2000, "outside", seed=1)
    assert not inside(o.origins).any()
    s = random_rays(scene, 2000, "surface", seed=1)
    k = s.origin_sphere
    assert np.all(k >= 0)
    normal = s.origins - scene.centres[k]
    assert np.allclose(np.linalg.norm(normal, axis=1), scene.radii[k])
    assert np.all(np.einsum("ij,ij->i", normal, s.directions) >= 0)  # outward hemisphere
    b = random_rays(scene, 2000, "boundary", seed=1)
    on_face = np.isclose(b.origins, scene.box_lo) | np.isclose(b.origins, scene.box_hi)
    assert np.all(on_face.any(axis=1))
    inward = np.where(np.isclose(b.origins, scene.box_lo), b.directions >= 0, True) & \
        np.where(np.isclose(b.origins, scene.box_hi), b.directions <= 0, True)
    assert inward.all()
    e = random_rays(scene, 100, "eye", seed=1, eye=(1.0, 2.0, 3.0))
    assert np.all(e.origins == [1.0, 2.0, 3.0]) and np.array_equal(e.eye, [1.0, 2.0, 3.0])
    assert np.allclose(random_rays(scene, 5, "eye").origins, scene.centre)


def test_outside_model_with_mixed_radii_finds_large_spheres():
    s = poisson_scene(n=2000, c=30.0, radii=[0.2, 3.0], proportions=[0.95, 0.05], seed=4)
    o = random_rays(s, 3000, "outside", seed=2).origins
    assert not np.any(np.sum((o[:, None, :] - s.centres[None]) ** 2, -1) <= s.radii**2)


def test_scene_and_rays_do_not_depend_on_the_algorithm(scene):
    from raycomplex_addon.core import build
    a = random_rays(scene, 1000, "volume", seed=9)
    build("naive", scene).intersect(a)
    b = random_rays(scene, 1000, "volume", seed=9)
    assert np.array_equal(a.origins, b.origins) and np.array_equal(a.directions, b.directions)


def test_the_outside_models_tree_is_cached_per_scene_and_freed_with_it():
    """The KD tree behind 'outside' origins is made once per scene (not per block of rays) and does
    not keep the scene alive: a weakly keyed cache whose value held the scene would never empty."""
    import gc

    from raycomplex_addon.core.model import rays as rays_module

    scene = poisson_scene(n=500, c=10.0, seed=2)
    first = rays_module.point_in_spheres(scene)
    assert rays_module.point_in_spheres(scene) is first
    a = random_rays(scene, 70_000, "outside", seed=1)  # two blocks, one tree
    assert rays_module.point_in_spheres(scene) is first and not first(a.origins).any()
    before = len(rays_module._INSIDE)
    del scene, first
    gc.collect()
    assert len(rays_module._INSIDE) == before - 1


def _bits(r):
    return [np.ascontiguousarray(a).view(np.uint8) for a in (r.origins, r.directions, r.origin_sphere)]


def _same_bits(a, b):
    return all(np.array_equal(x, y) for x, y in zip(_bits(a), _bits(b)))


def _has_numba():
    from raycomplex_addon.core.jit import runtime
    return runtime.available()


needs_numba = pytest.mark.skipif(not _has_numba(), reason="numba cannot be imported")


@needs_numba
@pytest.mark.parametrize("model", ORIGIN_MODELS)
def test_compiled_draws_are_the_numpy_draws_bit_for_bit(scene, model):
    """The compiled draws (core/jit/rays.py: the grid inside test, one-pass directions) give the NumPy
    path's rays exactly: a sweep resumed on the other backend (or without numba) must see the same rays."""
    from raycomplex_addon.core.model import rays as rays_module

    with rays_module.draws_on("numpy"):
        ref = random_rays(scene, 70_000, model, seed=4)
    with rays_module.draws_on("numba"):
        got = random_rays(scene, 70_000, model, seed=4)
    assert _same_bits(ref, got)


@needs_numba
@pytest.mark.parametrize("c, radii", [(0.5, None), (50.0, None), (30.0, [0.2, 3.0])])
def test_compiled_outside_origins_match_the_kd_tree_at_any_occupancy_and_radii(c, radii):
    from raycomplex_addon.core.model import rays as rays_module

    kw = {"radii": radii, "proportions": [0.95, 0.05]} if radii else {}
    s = poisson_scene(n=4000, c=c, seed=6, **kw)
    with rays_module.draws_on("numpy"):
        ref = random_rays(s, 70_000, "outside", seed=3)
    with rays_module.draws_on("numba"):
        got = random_rays(s, 70_000, "outside", seed=3)
    assert _same_bits(ref, got)


@needs_numba
def test_compiled_outside_origins_in_a_flat_box_match_the_kd_tree():
    """A box with no depth (centres on a plane) gets a grid of wide cells, the same answers."""
    from raycomplex_addon.core import user_scene
    from raycomplex_addon.core.model import rays as rays_module

    rng = np.random.default_rng(3)
    c = np.column_stack([rng.random((3000, 2)) * 200.0, np.zeros(3000)])
    s = user_scene(c, np.full(3000, 0.5))
    with rays_module.draws_on("numpy"):
        ref = random_rays(s, 70_000, "outside", seed=2)
    with rays_module.draws_on("numba"):
        got = random_rays(s, 70_000, "outside", seed=2)
    assert _same_bits(ref, got) and np.all(ref.origins[:, 2] == 0.0)


@needs_numba
def test_points_on_a_sphere_within_rounding_are_settled_by_the_kd_tree(monkeypatch):
    """A candidate whose squared distance lies within a relative 1e-12 of r^2 is left to the KD tree
    (the reference), so points exactly on, one ulp inside and one ulp outside a surface get its answer."""
    from raycomplex_addon.core import user_scene
    from raycomplex_addon.core.model import rays as rays_module

    s = user_scene([[2.0, 2.0, 2.0], [1.0, 3.0, 2.5]], [1.0, 0.75], box=([0.0] * 3, [4.0] * 3))
    lo, span = s.box_lo, s.box_hi - s.box_lo  # candidates lo + span u: exactly the points below
    x = [3.0, np.nextafter(3.0, 0.0), np.nextafter(3.0, 4.0), 3.0 + 1e-9, 3.0 - 1e-9, 2.5, 3.5]
    p = np.array([[v, 2.0, 2.0] for v in x] + [[1.0, 3.0 + 0.75, 2.5], [1.0, 3.0 + 0.75 + 4e-16, 2.5]])
    u = np.zeros((len(p), 5))
    u[:, 2:5] = (p - lo) / span
    asked = []
    tree = rays_module.point_in_spheres

    def spy(scene):
        f = tree(scene)
        return lambda q: asked.append(len(q)) or f(q)

    monkeypatch.setattr(rays_module, "point_in_spheres", spy)
    cand_ref, state_ref = rays_module._free_test(s, None)(u)
    asked.clear()
    with rays_module.draws_on("numba"):
        cand, state = rays_module._free_test(s, rays_module._jit())(u)
    assert np.array_equal(cand.view(np.uint8), cand_ref.view(np.uint8))
    assert np.array_equal(state, state_ref)
    free_ref = state_ref == 0
    assert np.array_equal(cand, p)
    assert sum(asked) == 5  # on, one ulp either side, the second sphere's top and 4e-16 above it: the tree's
    # the tree's rule: distance < r_max (its strict upper bound) and <= r: exactly on the largest
    # sphere's surface is free, on a smaller one's inside
    assert free_ref.tolist() == [True, False, True, True, False, False, True, False, True]


@needs_numba
def test_compiled_draws_do_not_depend_on_the_thread_count(scene):
    from raycomplex_addon.core.jit import runtime
    from raycomplex_addon.core.model import rays as rays_module

    with rays_module.draws_on("numba"):
        with runtime.launch(1):
            one = random_rays(scene, 70_000, "outside", seed=8)
        with runtime.launch(4):
            four = random_rays(scene, 70_000, "outside", seed=8)
    assert _same_bits(one, four)


@needs_numba
def test_the_compiled_inside_grid_is_cached_per_scene_and_freed_with_it():
    import gc

    from raycomplex_addon.core.model import rays as rays_module

    s = poisson_scene(n=500, c=10.0, seed=2)
    with rays_module.draws_on("numba"):
        random_rays(s, 100, "outside", seed=1)
        first = rays_module._GRIDS[s]
        random_rays(s, 70_000, "outside", seed=1)
        assert rays_module._GRIDS[s] is first
    gc.collect()
    before = len(rays_module._GRIDS)
    del s, first
    gc.collect()
    assert len(rays_module._GRIDS) == before - 1


@pytest.mark.parametrize("module", ["rays", "unbounded"])
def test_a_draws_backend_that_is_no_backend_is_refused_by_name(module):
    import importlib

    draws_on = importlib.import_module(f"raycomplex_addon.core.model.{module}").draws_on
    with pytest.raises(ValueError, match="'numbra'"):
        with draws_on("numbra"):
            pass
    with draws_on("numpy") as chosen:  # and a refused name left the choice as it was
        assert chosen == "numpy"


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_outside_blocks_size_their_rounds_from_the_occupancy_once_per_scene(monkeypatch, backend):
    """The rounds an 'outside' block draws ahead follow the scene's occupancy, a mean over every radius
    (0.6 ms at n = 10^5): it is taken once per scene, not once per block, on either backend; the rays
    are the same as when it was taken per block, and the cache does not keep the scene alive."""
    import functools
    import gc
    import weakref

    from raycomplex_addon.core.model import rays as rays_module
    from raycomplex_addon.core.model.scene import Scene

    if backend == "numba" and not _has_numba():
        pytest.skip("numba cannot be imported")
    scene = poisson_scene(n=2000, c=20.0, seed=3)
    with rays_module.draws_on(backend):
        ref = random_rays(scene, 3 * BLOCK, "outside", seed=2)
    calls = []
    occupancy = Scene.c
    counted = functools.cached_property(lambda s: calls.append(1) or occupancy.func(s))
    counted.__set_name__(Scene, "c")
    monkeypatch.setattr(Scene, "c", counted)
    fresh = poisson_scene(n=2000, c=20.0, seed=3)
    with rays_module.draws_on(backend):
        got = random_rays(fresh, 3 * BLOCK, "outside", seed=2)
    assert _same_bits(ref, got) and len(calls) == 1
    alive = weakref.ref(fresh)  # the occupancy is kept on the scene itself: nothing outlives it
    del fresh
    gc.collect()
    assert alive() is None
