"""Ray coherence (Ohta and Maekawa 1987): agreement with the brute force on random and hard cases,
the cone test's conservativeness, the sound truncations, N_I, origin checks, worst cases."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from agreement import assert_same_hits, brute_force, lattice_scene
from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.geometry.direction_cube import cell_cones, cell_of, cone_covers, cone_meets
from raycomplex_addon.core.geometry.kernel import pair_hits
from raycomplex_addon.core.algorithms.ray_coherence import RayCoherence
from raycomplex_addon.core.model.worst_case_scenes import line_scene, packed_scene

EDGE_DIRS = np.array([[1, 1, 1], [-1, 1, 1], [1, -1, -1], [1, 1, 0], [0, -1, 1], [-1, 0, -1], [1, 0, 0], [-0.0, 1, -0.0],
                      [0, 0, -1], [-0.0, -0.0, 1], [1, 1e-17, 0], [0.5, 0.5 + 1e-16, -0.5], [1, -1, 0]], float)


def surface_rays_with(scene, dirs, seed=0):
    """Rays from sphere surfaces, each direction in ``dirs`` from several spheres, leaving from the
    point of the surface facing it (origin = centre + r d) and from a random surface point."""
    rng = np.random.default_rng(seed)
    d = np.repeat(dirs / np.linalg.norm(dirs, axis=1)[:, None], 4, axis=0)
    i = rng.integers(0, scene.n, d.shape[0])
    nrm = rng.normal(size=d.shape)
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    nrm[::2] = d[::2]
    return make_rays(scene.centres[i] + scene.radii[i, None] * nrm, d, i)


def eye_rays_with(scene, eye, dirs):
    return make_rays(np.broadcast_to(np.asarray(eye, float), dirs.shape), dirs)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 120), c=st.floats(1.0, 45.0), seed=st.integers(0, 10**6), mixed=st.booleans(),
       K=st.sampled_from([1, 4, 48]), N=st.sampled_from([1, 3, 20]))
def test_agrees_with_naive_on_random_scenes(n, c, seed, mixed, K, N):
    scene = poisson_scene(n=n, c=c, seed=seed, **({"radii": [0.5, 1.0, 2.0]} if mixed else {}))
    for model in ("surface", "eye"):
        rays = random_rays(scene, 300, model, seed=seed)
        opts = {"eye": tuple(rays.eye)} if model == "eye" else {}
        assert_same_hits(scene, rays, "ray_coherence", list_size=K, N=N, block=128, **opts)


@pytest.mark.parametrize("K", [2, 30, 63])
def test_lattice_edge_directions_and_axis_rays(K):
    scene = lattice_scene(4, 3.0)
    dirs = np.concatenate([EDGE_DIRS, -EDGE_DIRS])
    rays = surface_rays_with(scene, dirs)
    assert_same_hits(scene, rays, "ray_coherence", list_size=K, N=10)
    # the eye at a lattice point between spheres and at a sphere centre (inside it)
    for eye in ((1.5, 1.5, 1.5), (3.0, 3.0, 3.0), (4.5, 3.0, 3.0)):
        assert_same_hits(scene, eye_rays_with(scene, eye, dirs), "ray_coherence", eye=eye, N=7)
    assert_same_hits(scene, random_rays(scene, 2000, "surface", seed=2), "ray_coherence", list_size=K, N=10)


def test_duplicate_centres_overlapping_spheres_and_one_sphere():
    dup = user_scene([[0, 0, 0], [0, 0, 0], [0, 0, 0], [3, 0, 0], [3, 0, 0], [1, 0.5, 0]], [1.0, 1.0, 2.0, 1.0, 1.0, 0.7])
    for K in (1, 2, 5):
        assert_same_hits(dup, random_rays(dup, 3000, "surface", seed=1), "ray_coherence", list_size=K)
        assert_same_hits(dup, surface_rays_with(dup, np.concatenate([EDGE_DIRS, -EDGE_DIRS])), "ray_coherence", list_size=K)
    assert_same_hits(dup, random_rays(dup, 2000, "eye", seed=1), "ray_coherence")
    one = user_scene([[1.0, 2.0, 3.0]], 1.5)
    acc, got, _ = assert_same_hits(one, random_rays(one, 500, "surface", seed=1), "ray_coherence")
    assert np.all(got.index == -1)  # the only sphere is the origin itself
    for eye in ((1.0, 2.0, 3.0), (5.0, 2.0, 3.0)):
        assert_same_hits(one, eye_rays_with(one, eye, np.concatenate([EDGE_DIRS, -EDGE_DIRS])), "ray_coherence", eye=eye)
    dense = poisson_scene(n=400, c=60.0, seed=3)  # many overlapping spheres
    assert_same_hits(dense, random_rays(dense, 3000, "surface", seed=3), "ray_coherence", list_size=8)


def test_empty_scene_eye_rays_miss():
    empty = user_scene(np.zeros((0, 3)), np.zeros(0))
    rays = eye_rays_with(empty, (0, 0, 0), EDGE_DIRS)
    got = build("ray_coherence", empty, eye=(0, 0, 0)).intersect(rays)
    assert np.all(got.index == -1) and np.all(np.isinf(got.t)) and np.all(got.tests == 0)


def test_rays_grazing_the_cone_of_the_theorem():
    """Internal common tangents of two spheres: the rays at exactly the theorem's angle
    arcsin((r_i + r_j) / D), and rotated by +-1e-9 and +-1e-13 rad about the tangent point."""
    rng = np.random.default_rng(5)
    cen = rng.uniform(-20, 20, (30, 3))
    rad = rng.uniform(0.5, 2.0, 30)
    scene = user_scene(cen, rad)
    o, d, idx = [], [], []
    for _ in range(400):
        i, j = rng.choice(30, 2, replace=False)
        w = cen[j] - cen[i]
        D = np.linalg.norm(w)
        s = (rad[i] + rad[j]) / D
        if s >= 1:
            continue
        wh = w / D
        e = np.cross(wh, rng.normal(size=3))
        e /= np.linalg.norm(e)
        for eps in (0.0, 1e-9, -1e-9, 1e-13, -1e-13):
            th = np.arcsin(s) + eps
            dd = np.cos(th) * wh + np.sin(th) * e
            nu = -np.sin(th) * wh + np.cos(th) * e
            o.append(cen[i] - rad[i] * nu), d.append(dd), idx.append(i)
    rays = make_rays(np.array(o), np.array(d), np.array(idx))
    for N in (1, 4, 100):
        for K in (1, 29):
            assert_same_hits(scene, rays, "ray_coherence", N=N, list_size=K)


def test_cone_test_never_excludes_a_hittable_sphere():
    """Random balls, random starts in the origin ball, random directions: every hit the exact kernel
    finds passes the cone test for the direction's cell (any N) and for the direction itself."""
    rng = np.random.default_rng(11)
    m = 200000
    R = rng.choice([0.0, 0.5, 1.0, 2.0], m)
    r = rng.uniform(0.1, 3.0, m)
    w = rng.normal(size=(m, 3)) * rng.choice([1.0, 3.0, 10.0], m)[:, None]
    # directions concentrated around the cone boundary, where the test is tight
    wh = w / np.linalg.norm(w, axis=1)[:, None]
    d = wh + rng.normal(size=(m, 3)) * rng.uniform(0, 1.5, m)[:, None]
    d /= np.linalg.norm(d, axis=1)[:, None]
    p = rng.normal(size=(m, 3))
    p *= (R * np.cbrt(rng.random(m)) / np.linalg.norm(p, axis=1))[:, None]
    p[::3] *= R[::3, None] / np.maximum(np.linalg.norm(p[::3], axis=1), 1e-300)[:, None]  # on the surface
    t = pair_hits(p, d, w, r)
    hit = np.isfinite(t)
    assert hit.sum() > 20000
    dist = np.linalg.norm(w, axis=1)
    assert np.all(cone_meets(d[hit], np.zeros(hit.sum()), w[hit], dist[hit], R[hit] + r[hit]))
    for N in (1, 2, 7, 100):
        _, face, iu, iv = cell_of(d[hit], N)
        a, delta = cell_cones(face, iu, iv, N)
        assert np.all(cone_meets(a, delta, w[hit], dist[hit], R[hit] + r[hit]))
    # and the theorem is tight: some hits come within 1e-3 rad of the bound
    apart = hit & (dist > R + r)
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", d[apart], wh[apart]), -1, 1))
    bound = np.arcsin((R[apart] + r[apart]) / dist[apart])
    assert np.min(bound - ang) < 1e-3 and np.all(ang <= bound + 1e-12)


def test_cell_cones_hold_their_cells():
    rng = np.random.default_rng(3)
    d = rng.normal(size=(100000, 3))
    d[:50] = EDGE_DIRS[rng.integers(0, len(EDGE_DIRS), 50)]
    d /= np.linalg.norm(d, axis=1)[:, None]
    for N in (1, 3, 100):
        _, face, iu, iv = cell_of(d, N)
        a, delta = cell_cones(face, iu, iv, N)
        ang = np.arctan2(np.linalg.norm(np.cross(a, d), axis=1), np.einsum("ij,ij->i", a, d))
        assert np.all(ang <= delta)
        assert delta.max() < 3.0 / N + 1e-6  # and they are small


def test_cover_test_is_sound():
    """Where cone_covers says every ray of the cell hits the ball, every sampled ray does, within
    dist + R + r."""
    rng = np.random.default_rng(8)
    N, m = 6, 20000
    R = rng.choice([0.0, 0.3], m)
    r = rng.uniform(0.5, 4.0, m)
    w = rng.normal(size=(m, 3)) * 4
    dist = np.linalg.norm(w, axis=1)
    _, face, iu, iv = cell_of(w / dist[:, None], N)
    a, delta = cell_cones(face, iu, iv, N)
    cov = cone_covers(a, delta, w, dist, R, r)
    ks = np.flatnonzero(cov)
    assert ks.size > 200
    for k in ks[:300]:
        # random directions in the cell and starts in the origin ball
        dd = rng.normal(size=(400, 3)) * delta[k] + a[k]
        dd /= np.linalg.norm(dd, axis=1)[:, None]
        _, f2, u2, v2 = cell_of(dd, N)
        dd = dd[(f2 == face[k]) & (u2 == iu[k]) & (v2 == iv[k])]
        p = rng.normal(size=(dd.shape[0], 3))
        p *= R[k] / np.maximum(np.linalg.norm(p, axis=1), 1e-300)[:, None]
        t = pair_hits(p, dd, np.broadcast_to(w[k], dd.shape), np.full(dd.shape[0], r[k]))
        assert np.all(t <= dist[k] + R[k] + r[k])


def test_truncations_are_sound_and_lists_short():
    scene = poisson_scene(n=1500, c=20.0, seed=7)
    eye = tuple(scene.centre)
    rays = random_rays(scene, 20000, "eye", seed=7)
    full = build("ray_coherence", scene, eye=eye, N=30, lazy=False)
    RayCoherence._truncate_eye = False
    try:
        untruncated = build("ray_coherence", scene, eye=eye, N=30, lazy=False)
    finally:
        RayCoherence._truncate_eye = True
    a, b = full.intersect(rays), untruncated.intersect(rays)
    assert np.array_equal(a.index, b.index) and np.array_equal(a.t, b.t)
    assert full.eye_lists.size < 0.75 * untruncated.eye_lists.size  # the coverage rule does cut
    assert np.diff(full.eye_offsets).mean() < 20
    # sphere cubes: a short horizon (with the exact continuation) against complete lists
    scene = poisson_scene(n=700, c=20.0, seed=8)
    srays = random_rays(scene, 10000, "surface", seed=8)
    short = build("ray_coherence", scene, list_size=6).intersect(srays)
    complete_acc = build("ray_coherence", scene, list_size=scene.n)
    complete = complete_acc.intersect(srays)
    assert np.all(np.isinf(complete_acc.horizon)) and np.all(complete.steps == 1)  # never continued
    assert np.array_equal(short.index, complete.index) and np.array_equal(short.t, complete.t)
    assert np.array_equal(complete.index, brute_force(scene, srays).index)


def sequential_eye(acc, d):
    """One eye ray, one list entry at a time: (t, index, tests)."""
    sc = acc.scene
    cell = cell_of(d[None], acc.N)[0][0]
    best_t, best_i, tests = np.inf, -1, 0
    for j in acc.eye_lists[acc.eye_offsets[cell]:acc.eye_offsets[cell + 1]]:
        lb = max(np.linalg.norm(sc.centres[j] - acc.eye) - sc.radii[j], 0.0) - acc.tol
        if lb > best_t:
            break
        tests += 1
        t = pair_hits(acc.eye[None], d[None], sc.centres[j][None], sc.radii[j:j + 1])[0]
        if t < best_t or (t == best_t and j < best_i):
            best_t, best_i = t, int(j)
    return best_t, best_i, tests


def test_eye_n_i_is_the_sequential_count():
    scene = poisson_scene(n=2000, c=10.0, seed=2)
    rays = random_rays(scene, 300, "eye", seed=2)
    acc = build("ray_coherence", scene, eye=tuple(rays.eye), N=20)
    got = acc.intersect(rays)
    for k in range(len(rays)):
        t, i, tests = sequential_eye(acc, rays.directions[k])
        assert (got.t[k], got.index[k], got.tests[k]) == (t, i, tests)


def test_rejects_rays_not_from_an_origin_object():
    scene = poisson_scene(n=50, c=10.0, seed=1)
    acc = build("ray_coherence", scene)
    with pytest.raises(ValueError, match=r"ray 1 .*'surface' or the 'eye'"):
        acc.intersect(make_rays([acc.eye, acc.eye + 0.5], [[1, 0, 0], [0, 1, 0]]))
    off = scene.centres[3] + np.array([scene.radii[3] + 0.01, 0, 0])
    with pytest.raises(ValueError, match=r"ray 0 .*leaves sphere 3"):
        acc.intersect(make_rays([off], [[1, 0, 0]], [3]))
    for bad in ({"N": 0}, {"list_size": -1}, {"N": 2.5}):
        with pytest.raises(ValueError, match=list(bad)[0]):
            build("ray_coherence", scene, **bad)


def test_memory_grows_with_the_lazy_eye_cube():
    scene = poisson_scene(n=500, c=10.0, seed=1)
    acc = build("ray_coherence", scene, N=10)
    before = acc.memory_bytes
    acc.intersect(random_rays(scene, 100, "surface", seed=1))
    assert acc.memory_bytes == before and acc.eye_lists is None
    acc.intersect(random_rays(scene, 100, "eye", seed=1))
    assert acc.memory_bytes > before + acc.eye_lists.nbytes - 1


@pytest.mark.parametrize("case", ["packed", "line"])
def test_worst_cases_drive_n_i_up(case):
    """Table 2: O(n) in the worst case.  Overlapping spheres are on every cell's list."""
    means = []
    for n in (20, 80, 320):
        scene = packed_scene(n, spread=0.5) if case == "packed" else line_scene(n, length=3.0)
        rays = random_rays(scene, 2000, "surface", seed=n)
        _, got, _ = assert_same_hits(scene, rays, "ray_coherence", list_size=n)
        means.append(got.tests.mean())
    assert means[1] > 2.5 * means[0] and means[2] > 2.5 * means[1]


def _reference_eye_cube(acc):
    """The eye cube as the build made it before its fast path (every entry through cone_meets and
    cone_covers, one lexsort by cell, lb, sphere): (offsets, lists without the sentinel)."""
    import itertools
    from raycomplex_addon.core.geometry.direction_cube import all_cells
    from scipy.spatial import cKDTree
    sc, N = acc.scene, acc.N
    axes, delta = cell_cones(*all_cells(N), N)
    cells = 6 * N * N
    w = sc.centres - acc.eye
    dist = np.sqrt(np.einsum("ij,ij->i", w, w))
    lb = np.maximum(dist - sc.radii, 0.0) - acc.tol
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.arcsin(np.clip(np.where(dist > 0, sc.radii / np.where(dist > 0, dist, 1), 1.0), 0, 1))
    ang = np.minimum(alpha + float(delta.max()) + 1e-6, np.pi)
    chord = 2.0 * np.sin(ang / 2.0) + 1e-9
    wide = (dist <= sc.radii) | (ang > 1.0)
    unit = np.where(dist[:, None] > 0, w / np.where(dist > 0, dist, 1)[:, None], 0.0)
    narrow = np.flatnonzero(~wide)
    found = cKDTree(axes).query_ball_point(unit[narrow], chord[narrow]) if narrow.size else []
    counts = np.fromiter(map(len, found), np.int64, count=len(found))
    sph = [np.repeat(narrow, counts)] + [np.full(cells, j, np.int64) for j in np.flatnonzero(wide)]
    cel = [np.fromiter(itertools.chain.from_iterable(found), np.int64, count=int(counts.sum()))]
    cel += [np.arange(cells, dtype=np.int64) for _ in np.flatnonzero(wide)]
    sph, cel = np.concatenate(sph), np.concatenate(cel)
    meet = cone_meets(axes[cel], delta[cel], w[sph], dist[sph], sc.radii[sph])
    sph, cel = sph[meet], cel[meet]
    covers = cone_covers(axes[cel], delta[cel], w[sph], dist[sph], 0.0, sc.radii[sph] - acc.tol)
    bound = np.full(cells, np.inf)
    np.minimum.at(bound, cel[covers], dist[sph[covers]] + sc.radii[sph[covers]] + acc.tol)
    keep = (lb[sph] <= bound[cel]) | (not acc._truncate_eye)
    sph, cel = sph[keep], cel[keep]
    order = np.lexsort((sph, lb[sph], cel))
    offsets = np.zeros(cells + 1, np.int64)
    offsets[1:] = np.cumsum(np.bincount(cel, minlength=cells))
    return offsets, sph[order], lb


@pytest.mark.parametrize("truncate", [True, False])
@pytest.mark.parametrize("case", ["packed", "common_point", "line", "poisson", "poisson_dense", "poisson_eye_off_centre"])
def test_eye_cube_build_equals_the_reference(case, truncate):
    """The fast eye-cube build (per-sphere shortcuts for spheres holding the eye, one integer-key
    sort) gives the reference build's lists entry for entry, in the same order, and the same memory."""
    from raycomplex_addon.core.model.worst_case_scenes import worst_case_scene
    eye = None
    if case.startswith("poisson"):
        scene = poisson_scene(n=400, c=40.0 if case == "poisson_dense" else 5.0, seed=3)
        if case == "poisson_eye_off_centre":
            eye = tuple(scene.centres[7] + 0.5 * scene.radii[7])  # inside sphere 7, not at its centre
    else:
        scene = worst_case_scene(case, 60)
    RayCoherence._truncate_eye = truncate
    try:
        acc = build("ray_coherence", scene, N=12, eye=eye, lazy=False)
        offsets, lists, lb = _reference_eye_cube(acc)
    finally:
        RayCoherence._truncate_eye = True
    assert acc.eye_offsets.dtype == np.int32 and np.array_equal(acc.eye_offsets, offsets)
    assert acc.eye_lists.dtype == np.int32 and np.array_equal(acc.eye_lists[:-1], lists) and acc.eye_lists[-1] == 0
    assert np.array_equal(acc.eye_lb, lb) and lists.size > 0
    assert acc.info()["eye_cube_entries"] == lists.size  # same arrays, same dtypes: the same memory_bytes


def test_structures_differing_in_n_share_their_rows_and_fallback():
    """What does not depend on N (the sphere rows, horizons, fallback grid) is built once per scene,
    list_size, dtype and backend while a structure holding it lives (Table 4's N = 100 and N = 50
    rows): the same arrays, the same answers and memory as a build of its own."""
    import gc
    from raycomplex_addon.core.algorithms import ray_coherence as rc
    scene = poisson_scene(n=300, c=10.0, seed=4)
    a = build("ray_coherence", scene, N=10, backend="numpy")
    b = build("ray_coherence", scene, N=5, eye_cube="cells", backend="numpy")
    assert b.sphere_lists is a.sphere_lists and b.horizon is a.horizon and b.fallback is a.fallback
    for other in (dict(list_size=20), dict(dtype="float32")):
        c = build("ray_coherence", scene, N=5, backend="numpy", **other)
        assert c.sphere_lists is not a.sphere_lists and c.fallback is not a.fallback
    rays = random_rays(scene, 400, "surface", seed=2)
    got = b.intersect(rays)
    del a, b, c
    gc.collect()
    assert not rc._SHARED.get(scene)  # nothing kept once no structure holds the rows
    alone = build("ray_coherence", scene, N=5, eye_cube="cells", backend="numpy")
    want = alone.intersect(rays)
    assert np.array_equal(got.index, want.index) and np.array_equal(got.t.view(np.int64), want.t.view(np.int64))
    assert np.array_equal(got.tests, want.tests) and np.array_equal(got.steps, want.steps)
