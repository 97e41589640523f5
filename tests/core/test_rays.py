import numpy as np
import pytest

from raycomplex_addon.core import ORIGIN_MODELS, make_rays, poisson_scene, random_rays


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
