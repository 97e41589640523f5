"""Ray classification (Arvo and Kirk 1987): agreement with the brute force on random and hard
cases, lazy growth, and the beam test's conservativeness."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from agreement import assert_same_hits, axis_rays, lattice_scene
from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.direction_cube import face_uv
from raycomplex_addon.core.kernel import pair_hits
from raycomplex_addon.core.worst_cases import packed_scene

EDGE_DIRS = np.array([[1, 1, 1], [-1, 1, 1], [1, 1, 0], [0, -1, 1], [-0.0, 1, -0.0], [0, 0, -1], [1, -1, 0]], float)


@settings(max_examples=20, deadline=None)
@given(n=st.integers(0, 150), c=st.floats(1.0, 45.0), seed=st.integers(0, 10**6), cap=st.sampled_from([1, 8, 64]),
       depth=st.sampled_from([0, 6, 30]))
def test_agrees_with_naive_on_random_scenes(n, c, seed, cap, depth):
    scene = poisson_scene(n=n, c=c, seed=seed)
    for model in ("volume", "boundary", "eye") + (("surface",) if n else ()):
        rays = random_rays(scene, 300, model, seed=seed)
        assert_same_hits(scene, rays, "ray_classification", max_candidates=cap, max_depth=depth, block=100)


def test_hard_cases():
    lat = lattice_scene(4, 3.0)
    dirs = np.concatenate([EDGE_DIRS, -EDGE_DIRS])
    for rays in (axis_rays(lat), make_rays(np.repeat(lat.centres[:8] + 1.5, len(dirs), 0), np.tile(dirs, (8, 1))),
                 random_rays(lat, 3000, "surface", seed=1)):
        assert_same_hits(lat, rays, "ray_classification", max_candidates=4)
    dup = user_scene([[0, 0, 0], [0, 0, 0], [3, 0, 0], [1, 0.5, 0]], [1.0, 2.0, 1.0, 0.7])
    assert_same_hits(dup, random_rays(dup, 2000, "surface", seed=1), "ray_classification", max_candidates=1)
    one = user_scene([[1.0, 2.0, 3.0]], 1.5)
    far = make_rays(np.array([[100.0, 2, 3], [1, -50, 3], [1, 2, 3]]), np.array([[-1.0, 0, 0], [0, 1, 0], [1, 1, 1]]))
    assert_same_hits(one, far, "ray_classification")  # origins outside the root box, and inside
    empty = user_scene(np.zeros((0, 3)), np.zeros(0))
    assert np.all(build("ray_classification", empty).intersect(far).index == -1)


def test_lazy_growth_and_memory():
    scene = poisson_scene(n=400, c=10.0, seed=1)
    acc = build("ray_classification", scene, max_candidates=16)
    assert acc.leaf_count() == 6
    before = acc.memory_bytes
    assert_same_hits(scene, random_rays(scene, 500, "volume", seed=1), "ray_classification", max_candidates=16)
    acc.intersect(random_rays(scene, 500, "volume", seed=1))
    assert acc.leaf_count() > 6 and acc.memory_bytes != before
    leaves = acc.leaf_count()
    acc.intersect(random_rays(scene, 500, "volume", seed=1))  # the same rays: nothing new to build
    assert acc.leaf_count() == leaves


def test_beam_test_never_drops_a_hittable_sphere():
    """Rays drawn inside random leaves: every sphere the kernel says they hit is on the leaf's list."""
    scene = poisson_scene(n=300, c=20.0, seed=4)
    acc = build("ray_classification", scene, max_candidates=4, max_depth=25)
    rays = random_rays(scene, 4000, "volume", seed=4)
    acc.intersect(rays)
    rng = np.random.default_rng(0)
    leaves = np.flatnonzero(acc.child < 0)
    leaves = leaves[acc.depth[leaves] > 3]
    for node in rng.choice(leaves, 60):
        lo, hi = acc.lo5[node], acc.hi5[node]
        u = rng.uniform(lo, hi, (500, 5))
        axis, sign = acc.face[node] % 3, (-1.0 if acc.face[node] >= 3 else 1.0)
        oth = [k for k in range(3) if k != axis]
        d = np.empty((500, 3))
        d[:, axis], d[:, oth[0]], d[:, oth[1]] = sign, u[:, 3], u[:, 4]
        d /= np.linalg.norm(d, axis=1)[:, None]
        o = u[:, :3]
        listed = set(acc.pool[acc.start[node]:acc.start[node] + acc.length[node]].tolist())
        t = pair_hits(np.repeat(o, scene.n, 0), np.repeat(d, scene.n, 0), np.tile(scene.centres, (500, 1)),
                      np.tile(scene.radii, 500)).reshape(500, scene.n)
        hit = set(np.flatnonzero(np.isfinite(t).any(0)).tolist())
        assert hit <= listed


def test_worst_case_drives_n_i_up():
    means = []
    for n in (20, 80, 320):
        scene = packed_scene(n, spread=0.5)
        _, got, _ = assert_same_hits(scene, random_rays(scene, 1000, "volume", seed=n), "ray_classification", max_depth=8)
        means.append(got.tests.mean())
    assert means[1] > 2.5 * means[0] and means[2] > 2.5 * means[1]


def test_bad_options():
    scene = poisson_scene(n=10, c=5.0, seed=1)
    for bad in ({"max_candidates": 0}, {"max_depth": -1}):
        with pytest.raises(ValueError, match=list(bad)[0]):
            build("ray_classification", scene, **bad)
