"""The grid's numba backend on the paths tests/core/test_backends.py does not reach: rays entering
only the box grown by the pad, origins beyond the pad's cover (the brute force), and the compiled
build's lists (the same arrays as the NumPy build's)."""
from __future__ import annotations

import numpy as np
import pytest

from agreement import lattice_scene
from raycomplex_addon.core import build, make_rays, user_scene
from raycomplex_addon.core.geometry import frame
from raycomplex_addon.core.geometry.slab import clip
from raycomplex_addon.core.jit import grid as grid_jit
from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.model.rays import random_rays
from raycomplex_addon.core.model.scene import poisson_scene

pytestmark = pytest.mark.skipif(not runtime.available(), reason=f"numba cannot be imported: {runtime.import_error()}")
OPTIONS = [dict(cell_test=ct, mailbox=mb) for ct in ("exact", "weak") for mb in (True, False)]


def answers(scene, rays, backend, **options):
    h = build("grid", scene, backend=backend, workers=2, **options).intersect(rays)
    return h.index, h.t.view(np.int64), h.tests, h.steps


def assert_same(scene, rays, **options):
    ref, got = answers(scene, rays, "numpy", **options), answers(scene, rays, "numba", **options)
    for key, a, b in zip(("index", "t bits", "tests", "steps"), ref, got):
        bad = np.flatnonzero(a != b)
        assert bad.size == 0, f"{options}: {key} differs on {bad.size} rays, first {bad[:1]}: numpy {a[bad[:1]]}, numba {b[bad[:1]]}"
    return ref


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_rays_entering_only_the_padded_box(dtype):
    """Origins just outside the grid's box (within the pad) going along a face: the NumPy grid enters
    them in the box grown by the pad; the kernel must too (the same tests and steps)."""
    rng = np.random.default_rng(7)
    scene = user_scene(rng.uniform(-4, 4, (60, 3)), rng.uniform(0.3, 1.0, 60))
    acc = build("grid", scene, backend="numpy", dtype=dtype)
    lo, hi, pad = acc._lo, acc._hi, acc.pad
    k = 400
    o = rng.uniform(lo, hi, (k, 3))
    axis = rng.integers(0, 3, k)
    side = rng.integers(0, 2, k)
    o[np.arange(k), axis] = np.where(side == 1, hi[axis] + pad / 2, lo[axis] - pad / 2)
    d = rng.normal(size=(k, 3))
    d[np.arange(k), axis] = 0.0  # parallel to the face it lies beyond
    rays = make_rays(o + acc.ref, d)
    _, _, inside = clip(rays.origins - acc.ref, rays.directions + 0.0, lo, hi)
    _, _, inside_pad = clip(rays.origins - acc.ref, rays.directions + 0.0, lo - pad, hi + pad)
    only_pad = inside_pad & ~inside
    assert only_pad.sum() > k // 2  # the case is reached
    for options in OPTIONS:
        ref = assert_same(scene, rays, dtype=dtype, **options)
        assert np.all(ref[3][only_pad] > 0)  # they were walked, not dropped


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_far_origins_get_the_brute_force(dtype):
    """Origins beyond frame.FAR local scales, and in float32 beyond twice the scale from 0 (the float32
    cover; 2.5 scales from the scene's centre), get the brute force in both backends (N_I = n, no step); nearer ones the walk."""
    scene = poisson_scene(n=500, c=10.0, seed=2)
    acc = build("grid", scene, backend="numpy", dtype=dtype)
    rng = np.random.default_rng(3)
    near = random_rays(scene, 200, "volume", seed=3)
    dist = np.repeat([2.5, 4.0 * frame.FAR], 200) * acc.scale  # far in float32 only, far in both
    u = rng.normal(size=(400, 3))
    far_o = scene.centre + u / np.abs(u).max(axis=1)[:, None] * dist[:, None]
    towards = scene.centres[rng.integers(0, scene.n, 400)] - far_o
    rays = make_rays(np.concatenate([near.origins, far_o]), np.concatenate([near.directions, towards]))
    far = frame.far_rays(rays.origins - acc.ref, acc.scale, ref=acc.ref, dtype=acc.dtype)
    expect = np.concatenate([np.zeros(200, bool), np.full(200, dtype == "float32"), np.ones(200, bool)])
    assert np.array_equal(far, expect)
    for options in OPTIONS:
        ref = assert_same(scene, rays, dtype=dtype, **options)
        assert np.all(ref[2][far] == scene.n) and np.all(ref[3][far] == 0)
        assert np.any(ref[0][far] >= 0) and np.all(ref[3][~far] > 0)


STRUCTURE = ("offsets", "lists", "entry", "skips", "ambiguous", "boxes")


def build_scenes():
    rng = np.random.default_rng(21)
    big = user_scene(rng.uniform(0, 10, (40, 3)), rng.uniform(1.0, 5.0, 40))  # spheres over many cells
    mixed = user_scene(rng.uniform(-3, 3, (300, 3)), rng.uniform(0.01, 1.5, 300), box=([-1, -1, -1], [1, 1, 1]))
    shifted = user_scene(rng.uniform(1e4, 1e4 + 20, (500, 3)), 0.4)  # local coordinates far from 0
    return {"poisson": poisson_scene(n=3000, c=10.0, seed=5), "lattice": lattice_scene(5, 2.0, 1.0), "big": big,
            "mixed": mixed, "shifted": shifted}


GRIDS = [dict(), dict(resolution="proportional", k=4.0), dict(resolution="explicit", cells=1),
         dict(resolution="explicit", cells="9,2,5"), dict(resolution="explicit", cells=16)]


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("name", ["poisson", "lattice", "big", "mixed", "shifted"])
def test_compiled_build_makes_the_numpy_builds_structure(monkeypatch, name, dtype):
    """The numba backend builds its lists in compiled code (core/jit/grid.list_entries: a counting
    sort); the NumPy build is the reference: the same arrays (dtype and bytes), margin and
    memory_bytes for every grid rule and option, and the same kernel layout (the ambiguity bits made
    by the build equal those entry_masks derives from the NumPy build's lists)."""
    scene = build_scenes()[name]
    calls = []
    compiled = grid_jit.list_entries
    monkeypatch.setattr(grid_jit, "list_entries", lambda *a: calls.append(a[0]) or compiled(*a))
    ambiguous = 0
    for grid in GRIDS:
        for options in OPTIONS:
            opts = dict(dtype=dtype, **grid, **options)
            calls.clear()
            ref, got = build("grid", scene, backend="numpy", **opts), build("grid", scene, backend="numba", **opts)
            assert calls == [False, True], f"{opts}: the numba backend did not use the compiled build ({calls})"
            for key in STRUCTURE:
                a, b = getattr(ref, key), getattr(got, key)
                if a is None:
                    assert b is None, f"{opts}: {key}"
                    continue
                assert b is not None and a.dtype == b.dtype and a.shape == b.shape, f"{opts}: {key} {a.dtype}{a.shape} vs {b}"
                assert np.array_equal(a.view(np.uint8), b.view(np.uint8)), f"{opts}: {key} differs"
            assert ref.margin == got.margin and ref.memory_bytes == got.memory_bytes, opts
            k_ref, k_got = ref._kernel_structure, got._kernel_structure
            assert k_ref.keys() == k_got.keys()
            for key, a in k_ref.items():
                b = k_got[key]
                if isinstance(a, np.ndarray):
                    assert a.dtype == b.dtype and np.array_equal(a, b), f"{opts}: kernel layout {key} differs"
                else:
                    assert a == b, f"{opts}: kernel layout {key}"
            assert ref.kernel_bytes == got.kernel_bytes
            if options["cell_test"] == "exact" and options["mailbox"]:
                ambiguous += int(np.count_nonzero(k_got["amb_mask"]))
    assert ambiguous > 0  # the ambiguity bits are exercised


def test_compiled_build_of_an_empty_scene():
    """No sphere: the compiled backend takes the reference build (one cell, empty lists)."""
    scene = user_scene(np.zeros((0, 3)), np.zeros(0), box=([0, 0, 0], [1, 1, 1]))
    for options in OPTIONS:
        ref, got = build("grid", scene, backend="numpy", **options), build("grid", scene, backend="numba", **options)
        for key in STRUCTURE:
            a, b = getattr(ref, key), getattr(got, key)
            assert (a is None and b is None) or (a.dtype == b.dtype and np.array_equal(a, b)), key
        assert got.lists.size == 0 and ref.memory_bytes == got.memory_bytes


def test_kernel_layout_on_huge_pages_where_offered():
    """The compiled walk's cell records and sphere rows (read at random over MBs) start on a 64-byte
    line and, from ``HUGE_FROM`` bytes on a system with ``madvise(MADV_HUGEPAGE)``, on a 2 MB huge
    page (fewer TLB misses); the answers are the reference's either way (test_backends)."""
    import mmap

    from raycomplex_addon.core.algorithms import grid as grid_alg
    scene = poisson_scene(n=40000, c=5.0, seed=4)  # 32^3 cells: a 1 MB record array, 2.8 MB of sphere rows
    k = build("grid", scene, backend="numba")._kernel_structure
    offered = hasattr(mmap, "MADV_HUGEPAGE") and hasattr(mmap, "MAP_ANONYMOUS")
    for key in ("rec", "sph"):
        a = k[key]
        assert a.flags.c_contiguous and a.flags.writeable and a.ctypes.data % 64 == 0, key
        if offered and a.nbytes >= grid_alg.HUGE_FROM:
            assert a.ctypes.data % grid_alg.HUGE_PAGE == 0, f"{key} ({a.nbytes} bytes) is not on a huge page"
    small = grid_alg._aligned_empty((100, 8), np.int32)
    assert small.ctypes.data % 64 == 0 and small.shape == (100, 8) and small.dtype == np.int32


def test_chunk_size_changes_no_answer(monkeypatch):
    """Rays go to the threads in chunks of ``grid_jit.chunk(m, threads)`` rays (CHUNK to CHUNK_MAX,
    at least CHUNKS_PER_THREAD a thread); a ray is walked alone, so any chunking gives the same bits."""
    assert grid_jit.chunk(10**6, 2) == grid_jit.CHUNK_MAX and grid_jit.chunk(100, 2) == grid_jit.CHUNK
    assert grid_jit.chunk(10**5, 2) == 10**5 // (2 * grid_jit.CHUNKS_PER_THREAD)
    scene = poisson_scene(n=2000, c=10.0, seed=6)
    rays = random_rays(scene, 5000, "volume", seed=6)
    got = []
    for lo, hi in ((1024, 1024), (7, 7), (4096, 8192)):
        monkeypatch.setattr(grid_jit, "CHUNK", lo)
        monkeypatch.setattr(grid_jit, "CHUNK_MAX", hi)
        got.append(answers(scene, rays, "numba"))
    for other in got[1:]:
        assert all(np.array_equal(a, b) for a, b in zip(got[0], other))
