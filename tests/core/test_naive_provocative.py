"""Naive and provocative: hard cases, agreement, the stop rule and its N_I."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from agreement import assert_same_hits, axis_rays, brute_force, lattice_scene
from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.geometry.kernel import pair_hits
from raycomplex_addon.core.jit import runtime

ROOT = Path(__file__).resolve().parents[2]


def dense_reference(scene, rays):
    """Every pair through the exact kernel, smallest (t, index) per ray: no filter, no chunks."""
    m, n = len(rays), scene.n
    t = pair_hits(np.repeat(rays.origins, n, 0), np.repeat(rays.directions, n, 0),
                  np.tile(scene.centres, (m, 1)), np.tile(scene.radii, m)).reshape(m, n)
    t[np.arange(m)[rays.origin_sphere >= 0], rays.origin_sphere[rays.origin_sphere >= 0]] = np.inf
    idx = np.where(np.isfinite(t.min(1)), np.argmin(t, 1), -1)  # argmin takes the lowest index on ties
    return t.min(1), idx


def sequential_provocative(scene, eye, d):
    """The provocative algorithm one ray and one sphere at a time, as section 5.1 describes it with
    the corrected stop rule: returns (t, index, tests)."""
    dist = np.linalg.norm(scene.centres - eye, axis=1)
    order = np.argsort(dist, kind="stable")
    best_t, best_i, tests = np.inf, -1, 0
    for k, j in enumerate(order):
        if min(dist[order[k:]] - scene.radii[order[k:]]) > best_t:
            break
        tests += 1
        t = pair_hits(eye[None], d[None], scene.centres[j][None], scene.radii[j:j + 1])[0]
        if t < best_t or (t == best_t and j < best_i):
            best_t, best_i = t, j
    return best_t, best_i, tests


@pytest.mark.parametrize("model", ["volume", "outside", "surface", "boundary", "eye"])
def test_naive_matches_the_dense_reference(model):
    scene = poisson_scene(n=3000, c=30.0, seed=4)
    rays = random_rays(scene, 3000, model, seed=1)
    got = build("naive", scene, chunk=700, block=500).intersect(rays)
    t, idx = dense_reference(scene, rays)
    assert np.array_equal(got.index, idx) and np.array_equal(got.t, t)
    assert np.all(got.tests == scene.n - (rays.origin_sphere >= 0))


@pytest.mark.skipif(not runtime.available(), reason="numba cannot be imported")
def test_compiled_naive_chunks_of_every_length_give_the_reference_bits():
    """The compiled kernel takes rays four at a time, a chunk's last one to three repeating its last
    ray: every chunk, at every offset and length, gives the dense reference's bits and writes only
    its own rays."""
    from raycomplex_addon.core.jit import naive as kernels
    scene = poisson_scene(n=60, c=10.0, seed=3)
    rays = random_rays(scene, 23, "surface", seed=4)
    ref_t, ref_i = dense_reference(scene, rays)
    own = rays.origin_sphere.astype(np.int64)
    for lo, hi in [(0, 1), (0, 2), (0, 3), (0, 4), (0, 5), (3, 10), (5, 12), (0, 23), (21, 23)]:
        t, i = np.full(23, -7.0), np.full(23, -9, np.int64)
        kernels.intersect(lo, hi, rays.origins, rays.directions, scene.centres, scene.radii, own, t, i)
        assert t[lo:hi].tobytes() == ref_t[lo:hi].tobytes() and (i[lo:hi] == ref_i[lo:hi]).all(), (lo, hi)
        assert (t[:lo] == -7.0).all() and (t[hi:] == -7.0).all() and (i[:lo] == -9).all() and (i[hi:] == -9).all()


def test_surface_rays_exclude_their_own_sphere_by_index():
    scene = user_scene([[0, 0, 0], [3, 0, 0]], 1.0)
    # leaving sphere 0 outward at (1, 0, 0) towards sphere 1: hits it at x = 2; excluding nothing,
    # the touch of sphere 0 at t = 0 is no hit either (the t > 0 rule)
    rays = make_rays([[1, 0, 0], [1, 0, 0]], [[1, 0, 0], [1, 0, 0]], [0, -1])
    h = build("naive", scene).intersect(rays)
    assert h.index.tolist() == [1, 1] and h.t.tolist() == [1.0, 1.0]
    # going back into sphere 0, excluding nothing: its exit point at t = 2 r
    h = build("naive", scene).intersect(make_rays([[1, 0, 0]], [[-1, 0, 0]]))
    assert h.index.tolist() == [0] and h.t.tolist() == [2.0]
    # a secondary ray into a touching neighbour: its own sphere excluded, the neighbour's touch at
    # t = 0 is not a hit, its exit at t = 2 is
    touching = user_scene([[0, 0, 0], [2, 0, 0]], 1.0)
    h = build("naive", touching).intersect(make_rays([[1, 0, 0]], [[1, 0, 0]], [0]))
    assert h.index.tolist() == [1] and h.t.tolist() == [2.0]


def test_duplicate_concentric_and_coincident_spheres():
    scene = user_scene([[5, 0, 0], [5, 0, 0], [5, 0, 0], [5, 0, 0]], [1.0, 1.0, 2.0, 0.5])
    h = build("naive", scene).intersect(make_rays([[0, 0, 0], [5, 0, 0]], [[1, 0, 0], [0, 1, 0]]))
    # from outside: the big one first (t = 3); from the common centre: the smallest exit (r = 0.5)
    assert h.index.tolist() == [2, 3] and h.t.tolist() == [3.0, 0.5]
    dup = user_scene([[5, 0, 0], [5, 0, 0]], 1.0)
    assert build("naive", dup).intersect(make_rays([[0, 0, 0]], [[1, 0, 0]])).index.tolist() == [0]
    assert build("provocative", dup, eye=(0, 0, 0)).intersect(make_rays([[0, 0, 0]], [[1, 0, 0]])).index.tolist() == [0]


def test_empty_scene_and_one_sphere():
    empty = user_scene(np.zeros((0, 3)), np.zeros(0))
    rays = make_rays([[0, 0, 0]] * 2, [[1, 0, 0], [0, 1, 0]])
    for alg in ("naive", "provocative"):
        h = build(alg, empty, **({"eye": (0, 0, 0)} if alg == "provocative" else {})).intersect(rays)
        assert h.index.tolist() == [-1, -1] and np.all(np.isinf(h.t)) and h.tests.tolist() == [0, 0]
    one = user_scene([[4, 0, 0]], 1.0)
    h = build("provocative", one, eye=(0, 0, 0)).intersect(rays)
    assert h.index.tolist() == [0, -1] and h.t[0] == 3.0 and h.tests.tolist() == [1, 1]


def test_axis_parallel_and_minus_zero_directions_on_a_lattice():
    scene = lattice_scene(5, 3.0)
    rays = axis_rays(scene, 10)
    acc, got, _ = assert_same_hits(scene, rays, "naive", chunk=7)
    assert np.all(got.index >= 0)  # each ray runs along a lattice line and hits its first sphere
    eye = scene.centre + [0.0, 0.0, 1.5]  # between two lattice spheres, in free space
    d = np.array([[1, -0.0, 0], [-0.0, -1, 0], [0, 0, -1.0], [-1, 0, -0.0], [0, 1, 0], [0, 0, 1]])
    eye_rays = make_rays(np.broadcast_to(eye, d.shape), d)
    assert_same_hits(scene, eye_rays, "provocative", eye=tuple(eye))


def test_all_centres_at_one_point_and_a_translated_scene():
    same = user_scene(np.zeros((50, 3)), np.linspace(0.5, 2.0, 50))
    rays = random_rays(poisson_scene(n=10, c=5, seed=0, origin=(-20, -20, -20)), 500, "volume", seed=3)
    h = assert_same_hits(same, rays, "naive")[1]
    assert set(h.index[h.index >= 0].tolist()) <= {0, 49}  # the smallest exit or the largest entry
    base = poisson_scene(n=2000, c=20, seed=1)
    moved = poisson_scene(n=2000, c=20, seed=1, origin=(1e6, 1e6, -1e6))
    r0 = random_rays(base, 2000, "volume", seed=2)
    r1 = make_rays(r0.origins + [1e6, 1e6, -1e6], r0.directions)
    h0, h1 = build("naive", base).intersect(r0), build("naive", moved).intersect(r1)
    assert np.array_equal(h0.index, h1.index)
    hit = h0.index >= 0
    np.testing.assert_allclose(h1.t[hit], h0.t[hit], rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("c", [1.0, 10.0, 50.0])
def test_provocative_agrees_with_naive_on_large_seeded_batches(c):
    scene = poisson_scene(n=10000, c=c, seed=11)
    rays = random_rays(scene, 10000, "eye", seed=5)
    acc, got, ref = assert_same_hits(scene, rays, "provocative")
    assert np.all(got.tests <= scene.n) and got.tests.mean() < scene.n


def test_provocative_counts_what_the_sequential_algorithm_tests():
    for c, radii in ((50.0, None), (20.0, [0.5, 2.0])):
        scene = poisson_scene(n=600, c=c, radii=radii, seed=3)
        rays = random_rays(scene, 60, "eye", seed=1)
        h = build("provocative", scene, first_chunk=4).intersect(rays)
        for i in range(len(rays)):
            t, idx, tests = sequential_provocative(scene, rays.eye, rays.directions[i])
            assert (h.t[i], h.index[i], h.tests[i]) == (t, idx, tests)


def test_the_paper_literal_stop_rule_would_be_wrong():
    """'Stop at the first intersection found' returns a non-nearest sphere for some rays at c = 50 %:
    the reason for the corrected rule (documented in provocative.py)."""
    scene = poisson_scene(n=4000, c=50.0, seed=2).without_spheres_containing(poisson_scene(n=4000, c=50.0, seed=2).centre)
    rays = random_rays(scene, 2000, "eye", seed=1)
    ref = brute_force(scene, rays)
    order = np.argsort(np.linalg.norm(scene.centres - rays.eye, axis=1), kind="stable")
    t = pair_hits(np.repeat(rays.origins, scene.n, 0), np.repeat(rays.directions, scene.n, 0),
                  np.tile(scene.centres[order], (len(rays), 1)), np.tile(scene.radii[order], len(rays))).reshape(len(rays), -1)
    first = order[np.argmax(np.isfinite(t), axis=1)]
    wrong = np.mean(first != ref.index)
    assert 0.005 < wrong < 0.2


def test_provocative_rejects_rays_not_from_its_eye():
    scene = poisson_scene(n=100, c=5, seed=0)
    acc = build("provocative", scene)
    with pytest.raises(ValueError, match=r"answers rays from its eye .* ray 1 starts at \[1.0, 2.0, 3.0\]"):
        acc.intersect(make_rays([scene.centre, [1, 2, 3]], [[1, 0, 0], [0, 1, 0]]))


def test_bad_algorithm_and_options_are_named():
    scene = poisson_scene(n=10, c=5, seed=0)
    with pytest.raises(ValueError, match="unknown algorithm 'magic'"):
        build("magic", scene)
    with pytest.raises(ValueError, match="unknown option.*chunky"):
        build("naive", scene, chunky=3)
    with pytest.raises(ValueError, match="naive option dtype=.float16.: must be one of float64, float32"):
        build("naive", scene, dtype="float16")
    with pytest.raises(ValueError, match=r"naive option block=0: must be an integer >= 1 \(out of range\)"):
        build("naive", scene, block=0)
    with pytest.raises(ValueError, match="leaves sphere 10, but the scene has 10 spheres"):
        build("naive", scene).intersect(make_rays([[0, 0, 0]], [[1, 0, 0]], [10]))


coords = st.floats(-20, 20, allow_nan=False, width=64)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1), st.integers(1, 300), st.floats(0.5, 60), st.sampled_from([None, [0.3, 1.0, 3.0]]),
       st.sampled_from(["volume", "surface", "eye", "boundary"]), st.sampled_from(["float64", "float32"]))
def test_property_provocative_and_naive_agree_with_the_dense_reference(seed, n, c, radii, model, dtype):
    scene = poisson_scene(n=n, c=c, radii=radii, seed=seed)
    rays = random_rays(scene, 200, model, seed=seed)
    got = build("naive", scene, chunk=64, block=64, dtype=dtype).intersect(rays)
    if dtype == "float64":
        t, idx = dense_reference(scene, rays)
        assert np.array_equal(got.index, idx) and np.array_equal(got.t, t)
    if model == "eye":
        assert_same_hits(scene, rays, "provocative", dtype=dtype, first_chunk=2, block=64)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(coords, coords, coords, st.floats(0.01, 5)), min_size=1, max_size=30),
       st.tuples(coords, coords, coords), st.lists(st.tuples(st.integers(-1, 1), st.integers(-1, 1), st.integers(-1, 1)), min_size=1, max_size=20))
def test_property_adversarial_user_scenes(spheres, eye, dirs):
    """Arbitrary user scenes (overlapping, touching, eye inside) and axis/diagonal directions."""
    arr = np.array(spheres)
    scene = user_scene(arr[:, :3], arr[:, 3])
    d = np.array([v for v in dirs if any(v)] or [(1, 0, 0)], float)
    d[d == 0] = -0.0  # make_rays must canonicalise these
    rays = make_rays(np.broadcast_to(eye, d.shape), d)
    assert_same_hits(scene, rays, "provocative", eye=eye, first_chunk=1)
    t, idx = dense_reference(scene, rays)
    assert np.array_equal(build("naive", scene, chunk=3).intersect(rays).index, idx)


@pytest.mark.parametrize("chunk", [-1, 0])
def test_naive_refuses_a_chunk_below_one(chunk):
    """A chunk < 1 made the sphere loop empty: every ray a miss, exit 0 (issue 11)."""
    scene = poisson_scene(n=50, c=5.0, seed=1)
    with pytest.raises(ValueError, match=f"chunk={chunk}: must be an integer >= 1"):
        build("naive", scene, chunk=chunk)
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "sweep.py"), "--", "measure", "--algorithm", "naive",
                        "--chunk", str(chunk), "--n", "50", "--c", "5", "--rays", "20"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "chunk" in lines[0] and str(chunk) in lines[0], p.stderr
