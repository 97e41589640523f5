"""Ray classification (Arvo and Kirk 1987): agreement with the brute force on random and hard
cases, lazy growth, and the beam test's conservativeness."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from agreement import assert_same_hits, axis_rays, lattice_scene
from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.geometry.direction_cube import cell_of
from raycomplex_addon.core.geometry.kernel import pair_hits
from raycomplex_addon.core.model.worst_case_scenes import packed_scene

EDGE_DIRS = np.array([[1, 1, 1], [-1, 1, 1], [1, 1, 0], [0, -1, 1], [-0.0, 1, -0.0], [0, 0, -1], [1, -1, 0]], float)


@settings(max_examples=20, deadline=None)
@given(n=st.integers(0, 150), c=st.floats(1.0, 45.0), seed=st.integers(0, 10**6), M=st.sampled_from([1, 2, 5]),
       horizon=st.sampled_from([0.2, 1.0, 3.0]))
def test_agrees_with_naive_on_random_scenes(n, c, seed, M, horizon):
    scene = poisson_scene(n=n, c=c, seed=seed)
    for model in ("volume", "boundary", "eye") + (("surface",) if n else ()):
        rays = random_rays(scene, 300, model, seed=seed)
        assert_same_hits(scene, rays, "ray_classification", M=M, horizon=horizon, block=100)


def test_hard_cases():
    lat = lattice_scene(4, 3.0)
    dirs = np.concatenate([EDGE_DIRS, -EDGE_DIRS])
    for rays in (axis_rays(lat), make_rays(np.repeat(lat.centres[:8] + 1.5, len(dirs), 0), np.tile(dirs, (8, 1))),
                 random_rays(lat, 3000, "surface", seed=1)):
        for M, h in ((1, 0.25), (3, 1.0), (4, 5.0)):
            assert_same_hits(lat, rays, "ray_classification", M=M, horizon=h)
    dup = user_scene([[0, 0, 0], [0, 0, 0], [3, 0, 0], [1, 0.5, 0]], [1.0, 2.0, 1.0, 0.7])
    assert_same_hits(dup, random_rays(dup, 2000, "surface", seed=1), "ray_classification", M=2, horizon=0.5)
    one = user_scene([[1.0, 2.0, 3.0]], 1.5)
    far = make_rays(np.array([[100.0, 2, 3], [1, -50, 3], [1, 2, 3], [1, 2, 4.5]]),
                    np.array([[-1.0, 0, 0], [0, 1, 0], [1, 1, 1], [0, 0, 1]]))
    assert_same_hits(one, far, "ray_classification")  # origins outside the box, inside, on the surface
    empty = user_scene(np.zeros((0, 3)), np.zeros(0))
    assert np.all(build("ray_classification", empty).intersect(far).index == -1)


def test_long_rays_continue_exactly_past_the_horizon():
    """A short horizon forces many legs (continuations from the next origin cell along the ray)."""
    scene = poisson_scene(n=600, c=2.0, seed=5)
    rays = random_rays(scene, 3000, "boundary", seed=5)
    acc, got, _ = assert_same_hits(scene, rays, "ray_classification", M=3, horizon=0.3)
    assert got.steps.max() >= 5 and got.steps.mean() > 1.5


def test_lazy_growth_and_memory():
    scene = poisson_scene(n=400, c=10.0, seed=1)
    acc = build("ray_classification", scene, M=3)
    assert acc.hypercube_count() == 0
    before = acc.memory_bytes
    rays = random_rays(scene, 20, "volume", seed=1)
    acc.intersect(rays)
    assert 0 < acc.hypercube_count() < 0.5 * acc.row.size * acc.D  # only the cells the rays met
    assert acc.memory_bytes > before
    built, mem = acc.hypercube_count(), acc.memory_bytes
    acc.intersect(rays)  # the same rays: nothing new to build
    assert acc.hypercube_count() == built and acc.memory_bytes == mem
    acc.intersect(random_rays(scene, 2000, "volume", seed=2))
    assert acc.hypercube_count() > built


def test_beam_test_never_drops_a_hittable_sphere():
    """Rays drawn inside random built hypercubes (origin in the cell, direction in the direction
    cell): every sphere the kernel says they hit within the horizon is on the hypercube's list."""
    scene = poisson_scene(n=300, c=20.0, seed=4)
    rng = np.random.default_rng(0)
    checked = 0
    for M, h in ((1, 1.0), (3, 2.0), (6, 0.5)):
        acc = build("ray_classification", scene, M=M, horizon=h)
        acc.intersect(random_rays(scene, 2000, "volume", seed=4))
        cells = np.flatnonzero(acc.row >= 0)
        for oc in rng.choice(cells, 15):
            lo, hi = acc._cell_boxes(np.array([oc]))
            for dc in rng.choice(acc.D, 4):
                face, iu, iv = dc // (M * M), (dc // M) % M, dc % M
                k = 400
                uv = np.column_stack([rng.uniform(iu, iu + 1, k), rng.uniform(iv, iv + 1, k)]) * (2.0 / M) - 1.0
                uv[:8] = np.array([[iu, iv], [iu + 1, iv], [iu, iv + 1], [iu + 1, iv + 1]] * 2) * (2.0 / M) - 1.0
                axis, sign = face % 3, (-1.0 if face >= 3 else 1.0)
                oth = [a for a in range(3) if a != axis]
                d = np.empty((k, 3))
                d[:, axis], d[:, oth[0]], d[:, oth[1]] = sign, uv[:, 0], uv[:, 1]
                d /= np.linalg.norm(d, axis=1)[:, None]
                keep = cell_of(d, M)[0] == dc  # the ray's own cell (corners belong to one face only)
                o = rng.uniform(lo[0] + acc.pad, hi[0] - acc.pad, (k, 3))
                o[:8] = np.where(rng.random((8, 3)) < 0.5, lo[0] + acc.pad, hi[0] - acc.pad)  # cell corners
                o, d = o[keep], d[keep]
                r = acc.row[oc]
                listed = set(acc.pool[acc.offsets[r, dc]:acc.offsets[r, dc + 1]].tolist())
                t = pair_hits(np.repeat(o, scene.n, 0), np.repeat(d, scene.n, 0), np.tile(scene.centres, (len(o), 1)),
                              np.tile(scene.radii, len(o))).reshape(len(o), scene.n)
                hit = set(np.flatnonzero((t <= acc.H).any(0)).tolist())
                assert hit <= listed, (M, h, oc, dc, sorted(hit - listed))
                checked += len(hit)
    assert checked > 200  # the check is not vacuous


def test_worst_case_drives_n_i_up():
    means = []
    for n in (20, 80, 320):
        scene = packed_scene(n, spread=0.5)
        _, got, _ = assert_same_hits(scene, random_rays(scene, 1000, "volume", seed=n), "ray_classification")
        means.append(got.tests.mean())
    assert means[1] > 2.5 * means[0] and means[2] > 2.5 * means[1]


def test_bad_options():
    scene = poisson_scene(n=10, c=5.0, seed=1)
    for bad in ({"M": 0}, {"M": 1.5}, {"horizon": 0.0}, {"horizon": float("inf")}, {"horizon": "x"}):
        with pytest.raises(ValueError, match=list(bad)[0]):
            build("ray_classification", scene, **bad)


def _list(acc, region):
    oc, dc = region
    r = acc.row[oc]
    return set(acc.pool[acc.offsets[r, dc]:acc.offsets[r, dc + 1]].tolist())


def test_mailbox_counts_no_sphere_of_the_previous_legs_list():
    """With ``mailbox`` (the default) a leg neither tests nor counts the spheres on the list of the
    ray's previous leg; without it they are counted again (short legs, so most rays take several)."""
    scene = poisson_scene(n=600, c=5.0, seed=5)
    rays = random_rays(scene, 60, "boundary", seed=2)
    repeats = {}
    for mailbox in (True, False):
        acc = build("ray_classification", scene, M=3, horizon=0.5, mailbox=mailbox)
        acc.intersect(rays)  # every cell the traces walk is built (a trace builds none it does not need)
        repeats[mailbox] = 0
        for k in range(len(rays)):
            tr = acc.trace(rays.origins[k], rays.directions[k])
            for a, b, counted in zip(tr.regions, tr.regions[1:], tr.tested[1:]):
                repeats[mailbox] += len(_list(acc, a) & set(counted))
    assert repeats[True] == 0 and repeats[False] > 50


@pytest.mark.parametrize("mailbox", [True, False])
def test_mailbox_backends_agree_under_a_tight_budget(mailbox):
    """Both backends, with and without the mailbox, under a budget that frees cells between rounds
    (a waiting ray's previous cell must stay built for its mailbox): the same hits and counters."""
    from raycomplex_addon.core.jit import runtime
    if not runtime.available():
        pytest.skip("numba cannot be imported")
    scene = poisson_scene(n=1500, c=5.0, seed=8)
    rays = random_rays(scene, 4000, "boundary", seed=9)
    opts = dict(M=3, horizon=0.5, mailbox=mailbox, list_budget=200_000)
    got = build("ray_classification", scene, backend="numba", **opts)
    ref = build("ray_classification", scene, backend="numpy", block=500, **opts).intersect(rays)
    h = got.intersect(rays)
    assert got.evictions > 0 and h.steps.max() >= 4
    assert np.array_equal(h.index, ref.index) and np.array_equal(h.t.view(np.int64), ref.t.view(np.int64))
    assert np.array_equal(h.tests, ref.tests) and np.array_equal(h.steps, ref.steps)
    assert_same_hits(scene, rays, "ray_classification", **opts)


@pytest.mark.parametrize("n, budget", [(1, 50_551_900_304), (40, 301_532_716)])
def test_list_buffers_stay_within_the_memory_limit_and_what_the_lists_can_need(n, budget):
    """The list buffers start at the budget's worth (untouched pages cost nothing), but a budget far
    above the memory limit or above what lists of every sphere could hold was allocated whole
    (23.5 GiB for one sphere, found by test_fuzz_options)."""
    import tracemalloc

    scene = poisson_scene(n=n, c=5.0, seed=0)
    rays = random_rays(scene, 64, "volume", seed=0)
    build("ray_classification", scene).intersect(rays)  # kernel loads are not the structure's
    tracemalloc.start()
    acc = build("ray_classification", scene, list_budget=budget, max_memory=192 << 20)
    hits = acc.intersect(rays)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 64 << 20, peak
    want = build("naive", scene).intersect(rays)
    assert np.array_equal(hits.index, want.index) and np.array_equal(hits.t, want.t)


def test_compiled_walk_does_not_depend_on_its_chunks(monkeypatch):
    """The compiled walk's mailbox stamps are per-chunk scratch (runtime.parallel_for): rays cut into
    chunks of about 23 on two threads, one chunk on one thread, and the NumPy reference give the same
    hits and counters, also when rays wait for cells and resume in another call (a tight budget)."""
    from raycomplex_addon.core.algorithms import ray_classification as rc
    from raycomplex_addon.core.jit import runtime
    if not runtime.available():
        pytest.skip("numba cannot be imported")
    scene = poisson_scene(n=1500, c=5.0, seed=3)
    rays = random_rays(scene, 3000, "volume", seed=4)
    opts = dict(M=3, horizon=0.5, list_budget=300_000)
    ref = build("ray_classification", scene, backend="numpy", **opts).intersect(rays)
    got = {}
    for grain, workers in ((1, 2), (1 << 20, 1)):
        monkeypatch.setattr(rc, "LEG_GRAIN", grain)
        acc = build("ray_classification", scene, backend="numba", workers=workers, **opts)
        got[grain] = acc.intersect(rays)
        assert acc.evictions > 0
    for h in got.values():
        assert np.array_equal(h.index, ref.index) and np.array_equal(h.t.view(np.int64), ref.t.view(np.int64))
        assert np.array_equal(h.tests, ref.tests) and np.array_equal(h.steps, ref.steps)
    assert ref.steps.max() >= 4
