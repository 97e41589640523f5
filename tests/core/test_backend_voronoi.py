"""The Voronoi method's numba backend against its NumPy reference, on what test_backends.py does not
reach: the compiled list build (same lists, also when chunked), the mailbox past its scanned buffer,
the step cap, far origins, the one-cell fallback, and start cells at ties of the nearest site."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import spatial

from raycomplex_addon.core import build, make_rays, user_scene
from raycomplex_addon.core.algorithms import voronoi as vmod
from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.model.rays import random_rays
from raycomplex_addon.core.model.scene import poisson_scene
from raycomplex_addon.core.model.worst_case_scenes import worst_case_scene

pytestmark = pytest.mark.skipif(not runtime.available(), reason=f"numba cannot be imported: {runtime.import_error()}")


def pair(scene, **options):
    return build("voronoi", scene, backend="numpy", **options), build("voronoi", scene, backend="numba", **options)


def assert_same(ref, got, what):
    for key in ("index", "tests", "steps"):
        a, b = getattr(ref, key), getattr(got, key)
        bad = np.flatnonzero(a != b)
        assert bad.size == 0, f"{what}: {key} differs on {bad.size} rays, first {bad[0]}: numpy {a[bad[0]]}, numba {b[bad[0]]}"
    assert np.array_equal(ref.t.view(np.int64), got.t.view(np.int64)), f"{what}: t bits differ"


def assert_same_lists(a, b, what):
    assert np.array_equal(a.list_off, b.list_off), f"{what}: list offsets differ"
    assert np.array_equal(a.lists, b.lists), f"{what}: lists differ"
    assert a.lists.dtype == b.lists.dtype and a.memory_bytes == b.memory_bytes


@pytest.mark.parametrize("cell_test", ["exact", "weak"])
@pytest.mark.parametrize("case", ["packed", "common_point", "line", "embedded_cluster"])
def test_worst_case_lists_identical(case, cell_test):
    scene = worst_case_scene(case, 150, seed=2)
    a, b = pair(scene, cell_test=cell_test)
    assert_same_lists(a, b, f"{case} {cell_test}")
    assert a.info()["exact_fallback_cells"] == b.info()["exact_fallback_cells"]
    rays = random_rays(scene, 3000, "volume", seed=3)
    assert_same(a.intersect(rays), b.intersect(rays), f"{case} {cell_test}")


@pytest.mark.parametrize("cell_test", ["exact", "weak"])
def test_chunked_build_gives_the_same_lists(monkeypatch, cell_test):
    """Chunks of a few candidate pairs (many chunks, a sphere per chunk at the least) change nothing."""
    scene = poisson_scene(n=1500, c=20.0, seed=7)
    whole = build("voronoi", scene, backend="numba", cell_test=cell_test)
    monkeypatch.setattr(vmod, "LIST_PAIRS", 7)
    chunked = build("voronoi", scene, backend="numba", cell_test=cell_test)
    ref = build("voronoi", scene, backend="numpy", cell_test=cell_test)
    assert_same_lists(whole, chunked, "chunked")
    assert_same_lists(ref, chunked, "numpy")


def test_mailbox_past_its_buffer():
    """Rays through the packed worst case test far more spheres than the scanned mailbox holds."""
    scene = worst_case_scene("packed", 400, seed=1)
    a, b = pair(scene, mailbox=True)
    rays = random_rays(scene, 2000, "volume", seed=4)
    ref, got = a.intersect(rays), b.intersect(rays)
    assert ref.tests.max() > 4 * 48  # well past jit.voronoi.MAILBOX
    assert_same(ref, got, "packed, mailbox")
    assert got.tests.max() <= scene.n  # each sphere once per ray


def test_step_cap_and_far_origins(monkeypatch):
    monkeypatch.setattr(vmod.Voronoi, "MAX_STEPS", (0, 2))
    scene = poisson_scene(n=400, c=5.0, seed=4)
    rays = random_rays(scene, 1000, "volume", seed=5)
    o = rays.origins.copy()
    o[:50] += 1e9 * scene.centre.max()  # far origins: the brute force, pointed back at the scene
    d = rays.directions.copy()
    d[:50] = scene.centres[:50] - o[:50]
    rays = make_rays(o, d)
    for dtype in ("float64", "float32"):
        a, b = pair(scene, dtype=dtype)
        ref, got = a.intersect(rays), b.intersect(rays)
        assert_same(ref, got, f"step cap {dtype}")
        assert got.steps.max() == 2 and np.any(got.tests[50:] >= scene.n - 1) and np.all(got.tests[:50] == scene.n)


def test_one_cell_fallback(monkeypatch):
    def fail(*args, **kwargs):
        raise spatial.QhullError("QH6154 simulated failure")

    monkeypatch.setattr(spatial, "Delaunay", fail)
    scene = poisson_scene(n=60, c=20.0, seed=2)
    a, b = pair(scene)
    assert b.fallback
    rays = random_rays(scene, 500, "surface", seed=3)
    assert_same(a.intersect(rays), b.intersect(rays), "fallback")


@pytest.mark.parametrize("cell_test", ["exact", "weak"])
def test_start_cells_at_ties(cell_test):
    """Lattice sites: rays entering at cube centres, face and edge midpoints and at sites are
    equidistant from up to 8 sites; the compiled start cell must be the NumPy walk's (KD-tree) one."""
    g = np.arange(5, dtype=float) * 2.0
    centres = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    scene = user_scene(centres, np.full(len(centres), 0.5))
    rng = np.random.default_rng(1)
    pts = np.concatenate([centres + 1.0, centres + [1.0, 1.0, 0.0], centres + [1.0, 0.0, 0.0], centres])
    pts = pts[np.all(pts <= 8.0, axis=1)]
    o = np.repeat(pts, 3, axis=0)
    d = rng.normal(size=o.shape)
    d[::3] = [1.0, 0.0, 0.0]
    a, b = pair(scene, cell_test=cell_test)
    rays = make_rays(o, d)
    assert_same(a.intersect(rays), b.intersect(rays), f"lattice ties {cell_test}")


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_cell_records_hold_the_structure(dtype, monkeypatch):
    """The compiled walk's cell records (one float64 array) hold each cell's walk planes bit for bit,
    its neighbours' record offsets (sentinels as -1 - k) and its list with the scene's float64 spheres
    (for both dtypes: the float32 walk rounds them as it reads, as astype does), in the structure's
    order; they are a kernel copy (kernel_bytes), outside memory_bytes.  Laid out in chunks of cells
    (several here)."""
    from raycomplex_addon.core.jit import voronoi as K

    monkeypatch.setattr(K, "CELL_BLOCK", 37)
    scene = poisson_scene(n=300, c=10.0, seed=5)
    a, b = pair(scene, dtype=dtype)
    assert a.memory_bytes == b.memory_bytes and a.kernel_bytes == 0
    ks = b._kernel_structure
    rec, roff = ks["rec"], ks["roff"]
    assert b.kernel_bytes == rec.nbytes + roff.nbytes > 0
    assert ks["faces_max"] == np.diff(b.nbr_off).max()
    for i in range(b.S):
        lo, hi, la, lb = b.nbr_off[i], b.nbr_off[i + 1], b.list_off[i], b.list_off[i + 1]
        nf, nl = hi - lo, lb - la
        r0 = roff[i]
        assert list(rec[r0:r0 + K.HEAD]) == [nf, nl, i, 0]
        faces = rec[r0 + K.HEAD:r0 + K.HEAD + K.FACE * nf].reshape(K.FACE, nf)
        assert np.array_equal(faces[:4].T.view(np.int64), b.planes[lo:hi].view(np.int64)), f"cell {i}: planes"
        k = b.nbr[lo:hi].astype(np.int64)
        link = np.where(k < b.S, roff[np.minimum(k, b.S - 1)], -1 - k)
        assert np.array_equal(faces[4], link), f"cell {i}: links"
        ent = rec[r0 + K.HEAD + K.FACE * nf:r0 + K.HEAD + K.FACE * nf + K.ENTRY * nl].reshape(nl, K.ENTRY)
        j = b.lists[la:lb]
        assert np.array_equal(ent[:, 4], j)
        assert np.array_equal(ent[:, :3].view(np.int64), scene.centres[j].view(np.int64))
        assert np.array_equal(ent[:, 3].view(np.int64), scene.radii[j].view(np.int64))
    assert roff[-1] + K.HEAD + K.FACE * (b.nbr_off[-1] - b.nbr_off[-2]) + K.ENTRY * (b.list_off[-1] - b.list_off[-2]) == rec.size


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_prepare_forms_what_the_numpy_walk_forms(dtype):
    """The compiled pass before the walk (jit.voronoi.prepare) gives the NumPy walk's clip (t0, t1 bits,
    the widened exit), far-ray rule, entry points and the Morton codes of numpy's formula, also for
    zero direction components (either sign), origins on the box's faces, outside it, and far away."""
    from raycomplex_addon.core.geometry import frame
    from raycomplex_addon.core.geometry.slab import clip
    from raycomplex_addon.core.jit import voronoi as K

    scene = poisson_scene(n=200, c=10.0, seed=3)
    acc = build("voronoi", scene, backend="numba", dtype=dtype)
    rng = np.random.default_rng(8)
    m = 4000
    lo, hi = acc._lo + acc.ref, acc._hi + acc.ref
    o = lo + (hi - lo) * rng.uniform(-0.5, 1.5, size=(m, 3))
    o[:300, 0] = lo[0]  # on a face
    o[300:600, 1] = hi[1]
    o[600:700] *= 1e12  # far (both rules)
    o[700:800] += 3.0 * (float(np.max(np.abs(acc.ref))) + acc.scale)  # beyond float32's world cover only
    d = rng.normal(size=(m, 3))
    d[np.arange(800, 1600), rng.integers(0, 3, 800)] = 0.0
    d[1600:2000, 2] = -0.0
    d[2000:2200, :2] = 0.0
    d /= np.linalg.norm(d, axis=1)[:, None]
    rays = make_rays(o, d)
    origins, dirs = rays.origins, rays.directions
    o_local, d_all = origins - acc.ref, dirs + 0.0
    t0, t1, inside = clip(o_local, d_all, acc._lo, acc._hi)
    far = frame.far_rays(o_local, acc.scale, ref=acc.ref, dtype=acc.dtype)
    mode = np.where(far, 2, np.where(inside, 1, 0))
    world = 2.0 * (float(np.max(np.abs(acc.ref))) + acc.scale) if dtype == "float32" else np.inf
    inv = 1.0 / np.maximum(acc._hi - acc._lo, 1e-300)
    got = [np.empty(m), np.empty(m), np.empty(m, np.int8), np.empty((m, 3)), np.empty(m, np.int64)]
    K.prepare(0, m, origins, dirs, acc.ref, acc._lo, acc._hi, inv, frame.FAR * acc.scale, world, *got)
    assert np.array_equal(got[2], mode) and 0 < np.sum(mode == 1) < m and np.any(mode == 2) and np.any(mode == 0)
    assert (dtype == "float32") == bool(np.any(mode[700:800] == 2))
    assert np.array_equal(got[0], t0) and np.array_equal(got[1].view(np.int64), t1.view(np.int64))
    w = mode == 1
    p0 = o_local[w] + t0[w][:, None] * d_all[w]
    assert np.array_equal(got[3][w].view(np.int64), p0.view(np.int64))
    q = np.clip(((p0 - acc._lo) * inv * 1024.0).astype(np.int64), 0, 1023)
    code = sum(((q[:, a] >> b) & 1) << (3 * b + a) for b in range(10) for a in range(3))
    assert np.array_equal(got[4][w], code) and np.all(got[4][~w] == 1 << 30)


def test_ray_order_is_numpys_stable_argsort():
    """jit.voronoi.ray_order (a two-digit radix sort) orders rays as np.argsort(kind="stable"): ties
    (many rays per code) in index order, the rays that do not walk (code 2^30) last; it counts the rest."""
    from raycomplex_addon.core.jit import voronoi as K

    rng = np.random.default_rng(4)
    for m, top in ((1, 8), (5000, 1 << 30), (20000, 300), (20000, 1 << 17)):
        code = rng.integers(0, top, m)
        code[rng.random(m) < 0.2] = 1 << 30
        order = np.empty(m, np.int64)
        walking = K.ray_order(code, order)
        assert np.array_equal(order, np.argsort(code, kind="stable")), (m, top)
        assert walking == np.sum(code < 1 << 30)


LOCATE_CHILD = r"""
import sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from raycomplex_addon.core import build, make_rays, user_scene
c = np.array([[3.721769094467163, -2.5725760459899902, 1.510612964630127],
              [-0.15907616913318634, 2.8853349685668945, 3.8072257041931152]])
scene = user_scene(c, np.array([1.0424647943235246, 1.928367083136647]))
g = np.random.default_rng(7)
rays = make_rays(g.uniform(-6, 6, (400, 3)), g.normal(size=(400, 3)))
opts = dict(cell_test="oopov", mailbox=False, stop="walk", boundary="simplex")
ref = build("voronoi", scene, backend="numpy", **opts).intersect(rays)
got = build("voronoi", scene, backend="numba", **opts).intersect(rays)
assert np.array_equal(ref.index, got.index) and np.array_equal(ref.t, got.t) and np.array_equal(ref.tests, got.tests)
print("same")
"""


def test_start_cell_descent_stops_at_a_vertex_of_the_bounding_simplex(tmp_path):
    """Two sites and a bounding simplex: from an entry point nearer a simplex vertex than any site the
    compiled descent (jit/voronoi.locate) stepped onto that vertex and read its neighbour rows, which
    do not exist (nbr_off holds the sites'): a read past the array, a segfault in a test lane.  Run
    with numba's bounds checks in a child, so the read fails loudly; the KD-tree answers such points."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path))
    root = str(Path(__file__).resolve().parents[2])
    proc = subprocess.run([sys.executable, "-c", LOCATE_CHILD, root], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "same", proc.stderr[-2000:]
