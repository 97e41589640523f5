"""The lists of ray coherence and ray classification under both backends (issue 13): N_I counts the
cell's list only, ray classification's lists are bounded by their budget (freed and rebuilt by
demand with the same answers), and ``memory_bytes`` does not depend on how a batch is split."""
from __future__ import annotations

import numpy as np
import pytest

from raycomplex_addon.core import build, random_rays
from raycomplex_addon.core.geometry import frame
from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.model.rays import Rays
from raycomplex_addon.core.model.scene import poisson_scene

BACKENDS = ["numpy"] + (["numba"] if runtime.available() else [])


def _same(a, b):
    assert np.array_equal(a.index, b.index) and np.array_equal(a.t.view(np.int64), b.t.view(np.int64))
    assert np.array_equal(a.tests, b.tests) and np.array_equal(a.steps, b.steps)


@pytest.mark.parametrize("backend", BACKENDS)
def test_ray_coherence_surface_miss_counts_its_cell_list_only(backend):
    """A surface ray that misses tests the members of its cell's list, not the origin's whole row
    (the NumPy count was the row's length, list_size, for every miss)."""
    scene = poisson_scene(n=60, c=1.0, seed=2)
    rays = random_rays(scene, 3000, "surface", seed=3)
    acc = build("ray_coherence", scene, N=8, list_size=100, backend=backend, eye=tuple(scene.centre))
    assert np.all(np.isinf(acc.horizon))  # complete rows: a miss is answered by the row alone
    h = acc.intersect(rays)
    miss = np.flatnonzero(h.index < 0)
    assert miss.size > 50
    sub = Rays(rays.origins[miss], rays.directions[miss], rays.origin_sphere[miss], rays.model)
    _, _, _, member, _ = acc._sphere_rows(sub, np.arange(miss.size))
    assert np.array_equal(h.tests[miss], member.sum(axis=1))
    assert np.any(member.sum(axis=1) < acc.sphere_lists.shape[1])


def _scene_and_rays():
    scene = poisson_scene(n=3000, c=5.0, seed=4)
    return scene, random_rays(scene, 6000, "volume", seed=6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_ray_classification_memory_does_not_depend_on_the_split(backend):
    scene, rays = _scene_and_rays()
    whole = build("ray_classification", scene, backend=backend, block=65536)
    ref = whole.intersect(rays)
    parts = build("ray_classification", scene, backend=backend, block=333)
    got = [parts.intersect(rays[s:s + 1000]) for s in range(0, len(rays), 1000)]
    assert whole.memory_bytes == parts.memory_bytes
    h = got[0].concat(got)
    _same(ref, h)
    other = build("ray_classification", scene, backend="numpy" if backend == "numba" else backend)
    other.intersect(rays[::-1])  # another order: the same cells, the same figure
    assert other.memory_bytes == whole.memory_bytes


@pytest.mark.parametrize("backend", BACKENDS)
def test_ray_classification_budget_bounds_the_lists_and_keeps_the_answers(backend):
    """A budget far below the lists the rays need: least recently used cells are freed and built again
    on demand; answers and counters are those of the unbounded structure, the resident lists stay
    within the budget (plus the cells one round needs), memory_bytes reports the budget."""
    scene, rays = _scene_and_rays()
    free = build("ray_classification", scene, backend=backend)
    ref = free.intersect(rays)
    full = free.pool.nbytes + free.keys.nbytes + free.offsets.nbytes
    budget = full // 8
    tight = build("ray_classification", scene, backend=backend, list_budget=budget, block=64)  # NumPy: <= 64 cells a round
    peak = 0
    for s in range(0, len(rays), 1500):
        _same(_slice(ref, s, s + 1500), tight.intersect(rays[s:s + 1500]))
        peak = max(peak, tight.pool.nbytes + tight.keys.nbytes + tight.offsets.nbytes)
    assert tight.evictions > 0
    assert peak <= 2 * budget  # the budget, plus one round's cells at most
    fixed = free.memory_bytes - full
    assert tight.memory_bytes == fixed + budget < free.memory_bytes


def _slice(h, a, b):
    return type(h)(h.t[a:b], h.index[a:b], h.tests[a:b], h.steps[a:b])


def test_ray_classification_budget_option_is_checked():
    scene, _ = _scene_and_rays()
    with pytest.raises(ValueError, match="list_budget"):
        build("ray_classification", scene, list_budget="lots")


@pytest.mark.skipif("numba" not in BACKENDS, reason="numba cannot be imported")
@pytest.mark.parametrize("case", ["poisson", "float32", "tiny", "packed", "coarse"])
def test_ray_classification_compiled_build_makes_the_numpy_lists(case):
    """The compiled list build (core/jit/ray_classification.py) gives NumPy's lists bit for bit: the
    same offsets, entries and keys for every origin cell, whatever the options and the dtype (the
    criterion uses + - * / sqrt and comparisons only, on cone tables made once by NumPy)."""
    from raycomplex_addon.core.model.scene import user_scene
    from raycomplex_addon.core.model.worst_case_scenes import packed_scene

    rng = np.random.default_rng(3)
    scene, opts = {
        "poisson": (poisson_scene(n=2000, c=5.0, seed=1), {}),
        "float32": (poisson_scene(n=800, c=30.0, seed=2), {"dtype": "float32", "M": 5, "horizon": 0.3}),
        "tiny": (user_scene(rng.uniform(0, 10, (400, 3)), 1e-12), {"M": 2}),
        "packed": (packed_scene(200, spread=0.5), {"M": 4, "horizon": 5.0}),
        "coarse": (poisson_scene(n=300, c=20.0, seed=5), {"M": 1, "horizon": 1.0}),
    }[case]
    acc = build("ray_classification", scene, backend="numba", **opts)
    cells = np.arange(acc.row.size)
    ref = acc._build_cells(cells)
    with runtime.launch(0):
        got = acc._build_cells_numba(cells)
    assert ref[1].size > 0
    for a, b in zip(ref, got):
        assert np.array_equal(a, b)  # the values (the NumPy build hands int64 entries to _store, which narrows them)


@pytest.mark.skipif("numba" not in BACKENDS, reason="numba cannot be imported")
def test_ray_classification_compiled_first_legs_match_numpy():
    """Far rays (left to the brute force), leg starts, box exits and direction cells of the compiled
    ``first_legs`` equal ``_first_legs``'s on rays along the direction cube's axes, edges and corners (ties, -0.0), from
    inside, outside and on the box's faces."""
    scene = poisson_scene(n=500, c=10.0, seed=7)
    acc = build("ray_classification", scene, backend="numba", M=4)
    dirs = np.array([[1, 1, 1], [-1, 1, 1], [1, 1, 0], [0, -1, 1], [-0.0, 1, -0.0], [0, 0, -1], [1, -1, 0],
                     [1, 0, 0], [-1, -0.0, 0], [0.5, 0.5, -0.5]], float)
    dirs = np.concatenate([dirs, -dirs, np.random.default_rng(1).normal(size=(200, 3))])
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    lo, hi = acc.lo + acc.ref, acc.hi + acc.ref
    origins = np.concatenate([np.random.default_rng(2).uniform(lo - 5, hi + 5, (20, 3)), [lo, hi, (lo + hi) / 2],
                              [hi + 2 * frame.FAR * acc.scale]])  # the last: beyond the pad's cover (brute force)
    o = np.repeat(origins, len(dirs), 0)
    rays = Rays(o, np.tile(dirs, (len(origins), 1)), np.full(len(o), -1, np.int64), "volume")
    m = len(rays)
    z = (np.full(m, np.inf), np.full(m, -1, np.int64), np.zeros(m, np.int64))
    _, _, idx, s, t1, dc = acc._first_legs(rays, *z)
    _, _, far = acc._far_rays(rays, *z)
    got = np.zeros(m), np.zeros(m), np.zeros(m, np.int64), np.zeros(m, bool)
    got_far = np.zeros(m, bool)
    with runtime.launch(0):
        runtime.parallel_for(acc._kernels().first_legs, m, np.ascontiguousarray(rays.origins), acc.ref,
                             np.ascontiguousarray(rays.directions), acc.lo, acc.hi, acc.pad, acc.M,
                             frame.FAR * acc.scale, 0.0, got_far, *got, grain=100)  # several chunks
    assert idx.size > 100 and idx.size < m
    assert far.any() and np.array_equal(got_far, far)
    assert np.array_equal(np.flatnonzero(got[3]), idx)
    for a, b in zip((s, t1, dc), got[:3]):
        assert np.array_equal(a.view(np.int64) if a.dtype.kind == "f" else a, b[idx].view(np.int64) if b.dtype.kind == "f" else b[idx])


@pytest.mark.skipif("numba" not in BACKENDS, reason="numba cannot be imported")
def test_ray_classification_eviction_compacts_in_place():
    """With no reader holding the lists, an eviction moves the kept cells down inside the lists' own
    buffers (no index over the entries, no fresh buffers: issue 13's Table 5 run spent 282 s making
    them); the answers are the unbounded structure's.  (The NumPy query holds a round's lists while
    it builds the next, so its evictions compact into fresh buffers: the reader's case below.)"""
    import weakref

    backend = "numba"
    scene, rays = _scene_and_rays()
    ref = build("ray_classification", scene, backend=backend).intersect(rays)
    acc = build("ray_classification", scene, backend=backend, list_budget=150_000, block=64)
    h = [acc.intersect(rays[:3000])]  # the buffers grow to a round's cells beyond the budget
    bufs = [weakref.ref(b) for b in (acc._pool_buf, acc._keys_buf, acc._off_buf)]
    before = acc.evictions
    h += [acc.intersect(rays[s:s + 1000]) for s in range(3000, len(rays), 1000)]
    assert acc.evictions > before
    assert acc.fresh_compactions == 0
    assert bufs[0]() is acc._pool_buf and bufs[1]() is acc._keys_buf and bufs[2]() is acc._off_buf
    _same(ref, h[0].concat(h))


@pytest.mark.parametrize("backend", BACKENDS)
def test_ray_classification_eviction_leaves_a_readers_lists_intact(backend):
    """A reader holding the lists (another thread between taking them and walking them) keeps them
    whole through an eviction: the kept cells are compacted into fresh buffers then; once it lets go,
    evictions are in place again (the compiled query; the NumPy one holds its lists through a round).
    The answers stay the unbounded structure's."""
    scene, rays = _scene_and_rays()
    ref = build("ray_classification", scene, backend=backend).intersect(rays)
    acc = build("ray_classification", scene, backend=backend, list_budget=150_000, block=64)
    first = acc.intersect(rays[:1000])
    held = acc._lists
    snap = [a.copy() for a in held]
    second = acc.intersect(rays[1000:3000])
    for a, b in zip(held, snap):
        assert np.array_equal(a, b)
    assert acc.evictions > 0 and acc.fresh_compactions > 0
    del held
    fresh = acc.fresh_compactions
    evictions = acc.evictions
    third = acc.intersect(rays[3000:])
    assert acc.evictions > evictions
    if backend == "numba":
        assert acc.fresh_compactions == fresh
    _same(ref, first.concat([first, second, third]))


@pytest.mark.skipif("numba" not in BACKENDS, reason="numba cannot be imported")
def test_ray_classification_volume_batches_rebuild_few_cells_under_a_budget():
    """Batches of volume rays meet every origin cell, so lists a little larger than the budget
    (Table 5's M = 5 at the default budget: 99 MiB for 78 at n = 20,000) are freed and rebuilt each
    batch; an eviction that frees only a little (EVICT_TO) keeps most of them: here at most 45 % of
    the cells are built again per batch (60 % when an eviction freed down to 3/4 of the budget), with
    the unbounded structure's answers."""
    scene = poisson_scene(n=3000, c=5.0, seed=4)
    rays = random_rays(scene, 24000, "volume", seed=6)
    free = build("ray_classification", scene, backend="numba", M=5)
    ref = free.intersect(rays)
    full = free.pool.nbytes + free.keys.nbytes + free.offsets.nbytes
    acc = build("ray_classification", scene, backend="numba", M=5, list_budget=int(0.78 * full), block=4000)
    got = [acc.intersect(rays[s:s + 4000]) for s in range(0, len(rays), 4000)]
    cells = int(acc._demanded.sum())
    assert cells == acc.row.size and acc.evictions > 0
    assert acc.rebuilt <= 0.45 * cells * len(got), (acc.rebuilt, cells)
    _same(ref, got[0].concat(got))


@pytest.mark.skipif("numba" not in BACKENDS, reason="numba cannot be imported")
def test_ray_classification_one_compiled_classify_for_both_pool_dtypes():
    """Lists of 65,536 spheres or more hold int32 ids (uint16 below); the build's candidates are int32
    scratch whatever the pool's dtype, so ``classify`` compiles once for every scene (a second
    signature cost 1.1-1.7 CPU-s of compile in a process meeting both sizes), with the NumPy lists and
    answers on both sides of the line."""
    jit = runtime.kernels("ray_classification")
    for n in (3000, 66000):
        scene = poisson_scene(n=n, c=1.0, seed=3)
        rays = random_rays(scene, 200, "volume", seed=4)
        got = build("ray_classification", scene, backend="numba")
        ref = build("ray_classification", scene, backend="numpy")
        _same(ref.intersect(rays), got.intersect(rays))
        assert got.pool.dtype == (np.int32 if n >= 2**16 else np.uint16)
        cells = np.flatnonzero(got.row >= 0)
        assert cells.size > 0 and np.array_equal(cells, np.flatnonzero(ref.row >= 0))
        for c in cells[:: max(1, cells.size // 20)]:  # the same lists, entry for entry, and their keys
            a, b = got.offsets[got.row[c]], ref.offsets[ref.row[c]]
            assert np.array_equal(np.diff(a), np.diff(b))
            assert np.array_equal(got.pool[a[0]:a[-1]], ref.pool[b[0]:b[-1]])
            assert np.array_equal(got.keys[a[0]:a[-1]], ref.keys[b[0]:b[-1]])
    assert len(jit.classify.signatures) == 1, jit.classify.signatures
