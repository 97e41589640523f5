"""Ray coherence's compiled build (backend numba) against the NumPy build: the same sphere rows and
horizons bit for bit (the keys (d2, j) decide every tie), on scenes with ties in distance, coincident
centres, centres on the build grid's cell boundaries, thin and far-translated scenes."""
import numpy as np
import pytest

from agreement import lattice_scene
from raycomplex_addon.core import build, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.algorithms import ray_coherence as rc
from raycomplex_addon.core.jit import runtime

pytestmark = pytest.mark.skipif(not runtime.available(), reason="numba not importable")


def _lattice(m, spacing=1.0, r=0.3):
    g = np.arange(m) * spacing
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3), r


def _scenes():
    rng = np.random.default_rng(5)
    yield "poisson", poisson_scene(n=3000, c=5.0, seed=2), {}
    yield "mixed radii", poisson_scene(n=2000, c=20.0, seed=3, radii=[0.5, 1.0, 2.0]), {}
    yield "lattice", lattice_scene(9, spacing=2.0), {}
    yield "lattice K=6", lattice_scene(7, spacing=3.0), {"list_size": 6}
    base = rng.uniform(0, 30, (40, 3))
    yield "coincident", user_scene(np.repeat(base, 60, axis=0), 0.5), {}  # 60 > K + 2 at each centre
    flat = rng.uniform(0, 50, (1500, 3))
    flat[:, 2] = 0.0
    yield "flat", user_scene(flat, 0.4), {}
    c, r = _lattice(8)
    yield "translated lattice", user_scene(c + 1e6, r), {}
    yield "one point", user_scene(np.zeros((60, 3)), 1.0), {}  # no extent at all
    yield "two", user_scene([[0, 0, 0], [3, 0, 0]], 1.0), {}
    yield "K = n - 1", poisson_scene(n=49, c=5.0, seed=1), {}
    yield "K = n - 2", poisson_scene(n=50, c=5.0, seed=1), {}
    yield "K = 1", poisson_scene(n=500, c=5.0, seed=1), {"list_size": 1}


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_compiled_sphere_rows_equal_the_numpy_build(dtype):
    for name, scene, opts in _scenes():
        a = build("ray_coherence", scene, backend="numpy", dtype=dtype, **opts)
        b = build("ray_coherence", scene, backend="numba", dtype=dtype, **opts)
        assert a.sphere_lists.dtype == b.sphere_lists.dtype == np.int32, name
        assert np.array_equal(a.sphere_lists, b.sphere_lists), name
        assert np.array_equal(a.horizon.view(np.int64), b.horizon.view(np.int64)), name
        assert a.memory_bytes == b.memory_bytes, name


def test_centres_on_the_grid_cell_boundaries(monkeypatch):
    """A lattice of spacing 1 whose build grid has cells of width 1 (the occupancy chosen so): every
    centre on a cell boundary, every distance tied many times."""
    m = 9
    c, r = _lattice(m)
    monkeypatch.setattr(rc, "LIST_GRID_OCCUPANCY", m ** 3 / (m - 1) ** 3)
    scene = user_scene(c, r)
    for K in (6, 26, 48):
        a = build("ray_coherence", scene, backend="numpy", list_size=K)
        b = build("ray_coherence", scene, backend="numba", list_size=K)
        assert np.array_equal(a.sphere_lists, b.sphere_lists) and np.array_equal(a.horizon, b.horizon), K


def test_rows_are_the_nearest_by_key_and_sorted_by_lb():
    """The definition both builds follow, checked by brute force on a lattice (ties everywhere)."""
    scene = lattice_scene(5, spacing=2.0)
    for backend in ("numpy", "numba"):
        acc = build("ray_coherence", scene, backend=backend, list_size=10)
        c = scene.centres
        for i in range(scene.n):
            w = c - c[i]
            d2 = w[:, 0] * w[:, 0] + w[:, 1] * w[:, 1] + w[:, 2] * w[:, 2]
            d2[i] = np.inf
            near = np.lexsort((np.arange(scene.n), d2))[:10]
            row = acc.sphere_lists[i]
            assert sorted(row) == sorted(near)
            lb = np.maximum(np.sqrt(d2[row]) - acc._R[i] - scene.radii[row], 0.0) - acc.tol
            assert np.all(np.lexsort((row, lb)) == np.arange(10))


def test_compiled_build_answers_as_the_numpy_build():
    scene = poisson_scene(n=2000, c=10.0, seed=6)
    rays = random_rays(scene, 3000, "surface", seed=1)
    a = build("ray_coherence", scene, backend="numpy", N=20).intersect(rays)
    b = build("ray_coherence", scene, backend="numba", N=20).intersect(rays)
    assert np.array_equal(a.index, b.index) and np.array_equal(a.t.view(np.int64), b.t.view(np.int64))
    assert np.array_equal(a.tests, b.tests) and np.array_equal(a.steps, b.steps)


@pytest.mark.parametrize("truncate", [True, False])
def test_compiled_eye_cube_candidates_give_the_numpy_lists(truncate):
    """The eye cube with the compiled candidate cells (backend numba) against the KD-tree's (numpy):
    the same offsets and lists entry for entry, for eyes at the centre, inside a sphere, on a face
    and far outside, N from 1 to 60, and the worst cases (every sphere wide)."""
    from raycomplex_addon.core.model.worst_case_scenes import worst_case_scene
    cases = []
    sc = poisson_scene(n=4000, c=5.0, seed=8)
    lo, hi = sc.bounds
    cases += [(sc, None, N) for N in (1, 2, 7, 60)]
    cases += [(sc, tuple(sc.centres[3] + 0.3 * sc.radii[3]), 20), (sc, (lo[0], (lo[1] + hi[1]) / 2, hi[2] / 3), 25),
              (sc, tuple(np.asarray(hi) + 500.0), 40)]
    cases += [(poisson_scene(n=1500, c=40.0, seed=2, radii=[0.3, 1.0, 3.0]), None, 30)]
    cases += [(worst_case_scene(case, 50), None, 9) for case in ("packed", "common_point", "line")]
    rc.RayCoherence._truncate_eye = truncate
    try:
        for k, (scene, eye, N) in enumerate(cases):
            a = build("ray_coherence", scene, backend="numpy", N=N, eye=eye, lazy=False)
            b = build("ray_coherence", scene, backend="numba", N=N, eye=eye, lazy=False)
            assert np.array_equal(a.eye_offsets, b.eye_offsets) and a.eye_offsets.dtype == b.eye_offsets.dtype, k
            assert np.array_equal(a.eye_lists, b.eye_lists) and a.eye_lists.size > 1, k
            assert np.array_equal(a.eye_lb, b.eye_lb) and a.memory_bytes == b.memory_bytes, k
    finally:
        rc.RayCoherence._truncate_eye = True
