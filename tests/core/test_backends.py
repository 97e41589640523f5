"""The numba backend against the NumPy reference: the same sphere, the same t bits, the same N_I and
steps per ray, for every algorithm that declares compiled kernels (issue 13).

Checked on every hard-case family with the stability report's option sets, on seeded batches of
every origin model an algorithm accepts, and on hypothesis scenes; plus the backend rules, thread
safety (two threads launching kernels at once) and independence from the thread count."""
from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from raycomplex_addon.core import build, make_rays, user_scene
from raycomplex_addon.core.accelerator import ALGORITHMS, OptionError
from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.measure.stability import OPTION_SETS, answer
from raycomplex_addon.core.model.hard_cases import HardCase, catalogue
from raycomplex_addon.core.model.rays import random_rays
from raycomplex_addon.core.model.scene import poisson_scene

COMPILED = sorted(name for name, cls in ALGORITHMS.items() if "numba" in cls.BACKENDS)
needs_numba = pytest.mark.skipif(not runtime.available(), reason=f"numba cannot be imported: {runtime.import_error()}")


def assert_identical(ref, got, what: str):
    for key in ("index", "tests", "steps"):
        a, b = getattr(ref, key), getattr(got, key)
        bad = np.flatnonzero(a != b)
        assert bad.size == 0, f"{what}: {key} differs on {bad.size} rays, first ray {bad[0]}: numpy {a[bad[0]]}, numba {b[bad[0]]}"
    bad = np.flatnonzero(ref.t.view(np.int64) != got.t.view(np.int64))
    assert bad.size == 0, f"{what}: t bits differ on {bad.size} rays, first ray {bad[0]}: numpy {ref.t[bad[0]]!r}, numba {got.t[bad[0]]!r}"


def both(case: HardCase, algorithm: str, options: dict, dtype: str):
    ids_a, ref = answer(case, algorithm, {**options, "backend": "numpy"}, dtype, max_eyes=4)
    ids_b, got = answer(case, algorithm, {**options, "backend": "numba"}, dtype, max_eyes=4)
    assert np.array_equal(ids_a, ids_b)
    return ref, got


@needs_numba
@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("algorithm", COMPILED)
def test_hard_cases_identical(algorithm, dtype):
    for case in catalogue(reduced=True):
        for options in OPTION_SETS[algorithm]:
            ref, got = both(case, algorithm, options, dtype)
            assert_identical(ref, got, f"{algorithm} {options} {dtype} on {case.name}")


@needs_numba
@pytest.mark.parametrize("algorithm", COMPILED)
def test_seeded_batches_identical(algorithm):
    scene = poisson_scene(n=3000, c=0.1, seed=11)
    for model in ALGORITHMS[algorithm].ORIGINS:
        rays = random_rays(scene, 20_000, model, seed=5)
        case = HardCase(model, "seeded batch", scene, rays)
        for options in OPTION_SETS[algorithm]:
            ref, got = both(case, algorithm, options, "float64")
            assert_identical(ref, got, f"{algorithm} {options} on {model} rays")


@st.composite
def small_scenes(draw):
    n = draw(st.integers(1, 30))
    coords = st.floats(-5, 5, allow_nan=False, width=32)
    c = np.array(draw(st.lists(st.tuples(coords, coords, coords), min_size=n, max_size=n)), float)
    if n > 2 and draw(st.booleans()):
        c[1] = c[0]  # a duplicate centre
    r = np.array(draw(st.lists(st.floats(1e-3, 2.0), min_size=n, max_size=n)))
    return user_scene(c, r)


@needs_numba
@settings(max_examples=40)
@given(scene=small_scenes(), seed=st.integers(0, 2**16), algorithm=st.sampled_from(COMPILED or ["naive"]),
       dtype=st.sampled_from(["float64", "float32"]))
def test_hypothesis_scenes_identical(scene, seed, algorithm, dtype):
    rng = np.random.default_rng(seed)
    o = rng.uniform(-6, 6, (200, 3))
    o[:50] = o[0]  # a shared eye for the eye-built algorithms
    rays = make_rays(o, rng.normal(size=(200, 3)))
    case = HardCase("hypothesis", "random scene", scene, rays)
    for options in OPTION_SETS[algorithm]:
        ref, got = both(case, algorithm, options, dtype)
        assert_identical(ref, got, f"{algorithm} {options} {dtype}")


def test_backend_rules():
    scene = poisson_scene(n=50, c=0.1, seed=1)
    assert build("naive", scene, backend="numpy").backend == "numpy"
    assert build("naive", scene).backend == ("numba" if runtime.available() else "numpy")
    plain = [name for name, cls in ALGORITHMS.items() if "numba" not in cls.BACKENDS]
    for name in plain:  # an algorithm without kernels: auto falls back, numba is refused by name
        cls = ALGORITHMS[name]
        with pytest.raises(OptionError, match=f"{name} option backend='numba'"):
            cls(scene, backend="numba", **({"eye": (0.0, 0.0, 0.0)} if cls.NEEDS_EYE else {}))
    with pytest.raises(OptionError, match="backend='gpu'"):
        build("naive", scene, backend="gpu")


@needs_numba
@pytest.mark.parametrize("algorithm", COMPILED)
def test_two_threads_at_once_and_thread_count(algorithm):
    """Four Python threads answering at once (Blender's UI beside a sweep) get the NumPy bits: the
    kernels run as chunks on runtime.parallel_for's pool, safe from several threads at once (numba's
    parallel layer, which no kernel uses, aborts on concurrent launches); one thread gives the same
    bits (each ray answered by one chunk)."""
    scene = poisson_scene(n=2000, c=0.1, seed=3)
    cls = ALGORITHMS[algorithm]
    eye = tuple(scene.centre.tolist()) if cls.NEEDS_EYE else None
    model = "eye" if cls.NEEDS_EYE else cls.DEFAULT_ORIGINS
    rays = random_rays(scene, 30_000, model, seed=4, eye=eye)
    opts = {"eye": eye} if eye else {}
    ref = build(algorithm, scene, backend="numpy", **opts).intersect(rays)
    acc = build(algorithm, scene, backend="numba", **opts)
    out = [None] * 4

    def work(k):
        out[k] = acc.intersect(rays)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for got in out:
        assert_identical(ref, got, f"{algorithm} from 4 threads")
    one = build(algorithm, scene, backend="numba", workers=1, **opts).intersect(rays)
    assert_identical(ref, one, f"{algorithm} on 1 thread")


def test_the_default_kernel_cache_is_keyed_by_every_kernel_source(tmp_path, monkeypatch):
    """numba keys a cache entry on the kernel's own file: an edit to an inlined helper (sphere.py)
    must still reach a fresh cache folder, which the hash of all core/jit sources gives."""
    from raycomplex_addon.core.jit import runtime

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("RAYCOMPLEX_CACHE_DIR", str(tmp_path))
    path = runtime.cache_dir()
    assert path == str(tmp_path / "numba" / runtime.sources_stamp())
    fake = tmp_path / "jit"
    fake.mkdir()
    (fake / "sphere.py").write_text("x = 1\n")
    (fake / "grid.py").write_text("y = 1\n")
    monkeypatch.setattr(runtime, "__file__", str(fake / "runtime.py"))
    runtime.sources_stamp.cache_clear()
    try:
        first = runtime.sources_stamp()
        (fake / "sphere.py").write_text("x = 2\n")
        runtime.sources_stamp.cache_clear()
        assert runtime.sources_stamp() != first
    finally:
        runtime.sources_stamp.cache_clear()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert runtime.cache_dir() == str(tmp_path / "mine")  # the user's own folder, as it is


def test_old_kernel_folders_are_pruned_to_the_most_recently_used(tmp_path):
    """Each kernel-source edit or upgrade starts a new cache folder: only the current one and the
    KEEP_CACHES most recently used others stay."""
    import os

    from raycomplex_addon.core.jit import runtime

    parent = tmp_path / "numba"
    olds = []
    for k in range(runtime.KEEP_CACHES + 3):
        d = parent / f"old{k}"
        d.mkdir(parents=True)
        (d / "kernel.nbi").write_text("x")
        os.utime(d, (1000 + k, 1000 + k))  # old0 the least recently used
        olds.append(d)
    (parent / "a_file").write_text("not a folder: kept")
    current = parent / "current"
    gone = runtime.prune_cache(str(current))
    assert current.is_dir()
    assert sorted(gone) == sorted(str(d) for d in olds[:3])
    assert [d.exists() for d in olds] == [False] * 3 + [True] * runtime.KEEP_CACHES
    assert (parent / "a_file").exists()
    assert runtime.prune_cache(str(olds[0].parent / "old3")) == []  # using an old one again keeps the rest
