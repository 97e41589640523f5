"""Voronoi-diagram space partitioning (core/algorithms/voronoi.py): agreement with the brute force on random and
adversarial scenes and rays, the cell lists against independent geometry, the cell polytopes, the
scipy-missing error and the fallbacks."""
from __future__ import annotations

import builtins

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.algorithms import voronoi as vmod
from raycomplex_addon.core.model.worst_case_scenes import line_scene, packed_scene

from agreement import assert_same_hits, axis_rays, lattice_scene

spatial = pytest.importorskip("scipy.spatial")

CRITERIA = ("exact", "weak")


def all_models(scene, m, seed):
    """Rays of every origin model ('outside' where free space is not rare) and from far outside."""
    probe = random_rays(scene, 2000, "volume", seed=seed).origins
    free = not np.all(np.any(np.sum((probe[:, None] - scene.centres[None]) ** 2, axis=2) <= scene.radii**2, axis=1))
    models = ("volume", "outside", "surface", "boundary") if free else ("volume", "surface", "boundary")
    parts = [random_rays(scene, m, model, seed=seed) for model in models]
    lo, hi = scene.bounds
    rng = np.random.default_rng(seed)
    far = (lo + hi) / 2 + (rng.normal(size=(m, 3)) * 3 * np.max(hi - lo + 1))  # origins outside the box
    toward = (lo + hi) / 2 + rng.normal(size=(m, 3)) * np.max(hi - lo + 1) / 4 - far
    parts.append(make_rays(far, toward))
    return concat(parts)


def concat(parts):
    return make_rays(np.concatenate([p.origins for p in parts]), np.concatenate([p.directions for p in parts]),
                     np.concatenate([p.origin_sphere for p in parts]))


# -- random scenes ---------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 60), c=st.sampled_from([1.0, 10.0, 40.0]), seed=st.integers(0, 10**6),
       cell_test=st.sampled_from(CRITERIA), mailbox=st.booleans(), mixed=st.booleans())
def test_random_scenes_agree(n, c, seed, cell_test, mailbox, mixed):
    kw = dict(radii=[0.5, 1.0, 2.0]) if mixed else {}
    scene = poisson_scene(n=n, c=c, seed=seed, **kw)
    assert_same_hits(scene, all_models(scene, 150, seed), "voronoi", cell_test=cell_test, mailbox=mailbox)


@pytest.mark.parametrize("cell_test", CRITERIA)
@pytest.mark.parametrize("c", [5.0, 50.0])
def test_poisson_scene_agrees(cell_test, c):
    scene = poisson_scene(n=1500, c=c, seed=3)
    rays = concat([random_rays(scene, 3000, model, seed=4) for model in ("volume", "surface", "boundary")])
    acc, got, _ = assert_same_hits(scene, rays, "voronoi", cell_test=cell_test)
    assert got.steps.min() >= 1 and got.tests.max() > 0


def test_float32_agrees():
    scene = poisson_scene(n=400, c=20.0, seed=5)
    assert_same_hits(scene, random_rays(scene, 2000, "volume", seed=6), "voronoi", dtype="float32")


# -- degenerate sites ------------------------------------------------------------------------------
def lattice_rays(scene, spacing, seed=0, m=400):
    """Rays through the lattice's Voronoi vertices (cube centres), along its Voronoi edges, from its
    bisector planes and from sites, in axis, face-diagonal and body-diagonal directions."""
    rng = np.random.default_rng(seed)
    c = scene.centres
    lo = c.min(axis=0)
    k = int(round((c.max(axis=0) - lo)[0] / spacing))
    vert = lo + spacing * (rng.integers(0, max(k, 1), (m, 3)) + 0.5)  # Voronoi vertices
    dirs = rng.integers(-1, 2, (m, 3)).astype(float)
    dirs[np.all(dirs == 0, axis=1)] = (1.0, 1.0, 1.0)
    mid = (c[rng.integers(0, len(c), m)] + c[rng.integers(0, len(c), m)]) / 2  # on bisector planes
    face = lo + spacing * rng.integers(0, max(k, 1) + 1, (m, 3)) + spacing * 0.5 * np.eye(3)[rng.integers(0, 3, m)]
    o = np.concatenate([vert, vert - 5 * dirs, mid, face, c[rng.integers(0, len(c), m)]])
    d = np.concatenate([dirs, dirs, rng.normal(size=(m, 3)), np.tile(dirs, (1, 1))[:m], dirs])
    return concat([make_rays(o, d), axis_rays(scene, 16, seed)])


@pytest.mark.parametrize("cell_test", CRITERIA)
@pytest.mark.parametrize("spacing,r", [(3.0, 1.0), (2.0, 1.2), (2.0, 1.5), (1.0, 1.9)])
def test_cubic_lattice(cell_test, spacing, r):
    scene = lattice_scene(5, spacing=spacing, r=r)
    rays = concat([lattice_rays(scene, spacing), all_models(scene, 300, 1)])
    acc, got, _ = assert_same_hits(scene, rays, "voronoi", cell_test=cell_test)
    assert acc.info()["fallback"] is False


def test_lattice_exact_lists_are_the_cells_met():
    # spacing 2, r = 1.5: a sphere meets the 6 face and 12 edge neighbours' cubes (distances 1, sqrt 2
    # <= 1.5) but not the 8 corner ones (sqrt 3 > 1.5); the weak test cannot tell a corner apart
    scene = lattice_scene(5, spacing=2.0, r=1.5)
    exact = build("voronoi", scene, cell_test="exact")
    centre = int(np.flatnonzero(np.all(scene.centres == 4.0, axis=1))[0])
    cell = exact.site_of[centre]
    lists = exact.lists[exact.list_off[cell]:exact.list_off[cell + 1]]
    off = np.abs(scene.centres[lists] - 4.0) / 2.0
    assert len(lists) == 1 + 6 + 12 and np.all(off.sum(axis=1) <= 2)


@pytest.mark.parametrize("cell_test", CRITERIA)
def test_duplicate_centres(cell_test):
    base = poisson_scene(n=80, c=20.0, seed=7)
    c = np.concatenate([base.centres, base.centres[:30], base.centres[:10]])
    r = np.concatenate([base.radii, np.full(30, 0.5), np.full(10, 1.7)])
    scene = user_scene(c, r, box=(base.box_lo, base.box_hi))
    acc, _, _ = assert_same_hits(scene, all_models(scene, 400, 8), "voronoi", cell_test=cell_test)
    assert acc.S == 80
    for j in range(10):  # every duplicate is on its site's list
        cell = acc.site_of[j]
        lst = acc.lists[acc.list_off[cell]:acc.list_off[cell + 1]]
        assert {j, 80 + j, 110 + j} <= set(lst.tolist())


@pytest.mark.parametrize("cell_test", CRITERIA)
@pytest.mark.parametrize("centres", [
    [[0.0, 0.0, 0.0]],
    [[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]],
    [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 3.0, 0.0]],
    [[x, y, 0.0] for x in range(4) for y in range(4)],  # coplanar lattice (cocircular sites)
    [[x, 0.0, 0.0] for x in range(6)],  # collinear
    [[0.0, 0.0, 0.0]] * 3,  # one site, three spheres
])
def test_few_and_flat_sites(cell_test, centres):
    scene = user_scene(np.array(centres, float) * 1.3, 1.0)
    rays = concat([all_models(scene, 200, 2), axis_rays(scene, 8)])
    acc, _, _ = assert_same_hits(scene, rays, "voronoi", cell_test=cell_test)
    assert acc.info()["fallback"] is False


def test_empty_scene():
    scene = user_scene(np.zeros((0, 3)), np.zeros(0))
    rays = make_rays(np.zeros((5, 3)), np.eye(3)[[0, 1, 2, 0, 1]])
    acc = build("voronoi", scene)
    hits = acc.intersect(rays)
    assert np.all(hits.index == -1) and np.all(np.isinf(hits.t)) and acc.memory_bytes >= 0


# -- adversarial rays in random scenes ---------------------------------------------------------------
def delaunay_of(acc):
    return spatial.Delaunay(acc.points)


@pytest.mark.parametrize("cell_test", CRITERIA)
def test_origins_on_bisectors_and_rays_through_vertices(cell_test):
    scene = poisson_scene(n=300, c=30.0, seed=9)
    acc = build("voronoi", scene, cell_test=cell_test)
    rng = np.random.default_rng(10)
    S = acc.S
    row = np.repeat(np.arange(S), np.diff(acc.nbr_off))
    pick = rng.integers(0, row.size, 600)
    i, k = row[pick], acc.nbr[pick].astype(np.int64)
    real = k < S
    mid = (acc.points[i[real]] + acc.points[k[real]]) / 2 + acc.ref  # exactly on a bisector plane
    tri = delaunay_of(acc)
    tets = tri.simplices[np.all(tri.simplices < S, axis=1)]
    p = acc.points[tets]
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    vert = p[:, 0] + (np.einsum("ij,ij->i", a, a)[:, None] * np.cross(b, c) + np.einsum("ij,ij->i", b, b)[:, None]
                      * np.cross(c, a) + np.einsum("ij,ij->i", c, c)[:, None] * np.cross(a, b)) / (2 * det)[:, None]
    vert = vert[np.all(np.abs(vert) < scene.side, axis=1)][:600] + acc.ref  # Voronoi vertices
    start = rng.uniform(scene.box_lo, scene.box_hi, (len(vert), 3))
    along = (acc.points[k[real]] - acc.points[i[real]])
    in_plane = np.cross(along, rng.normal(size=along.shape))  # rays lying in the bisector plane
    o = np.concatenate([mid, mid, mid, vert, start])
    d = np.concatenate([rng.normal(size=mid.shape), in_plane, along, rng.normal(size=vert.shape), vert - start])
    assert_same_hits(scene, make_rays(o, d), "voronoi", cell_test=cell_test)


def test_near_parallel_bisectors():
    # sites nearly on a line with tiny offsets: long, thin cells and nearly parallel bisector planes
    t = np.linspace(0, 40, 60)
    c = np.stack([t, 1e-7 * np.sin(t * 7), 1e-7 * np.cos(t * 3)], axis=1)
    scene = user_scene(c, 0.9)
    rng = np.random.default_rng(11)
    o = rng.uniform(-2, 42, (800, 3)) * [1, 0.05, 0.05]
    d = np.concatenate([rng.normal(size=(400, 3)), np.tile([[1.0, 1e-9, 0.0]], (400, 1))])
    for cell_test in CRITERIA:
        assert_same_hits(scene, concat([make_rays(o, d), all_models(scene, 200, 3)]), "voronoi", cell_test=cell_test)


# -- the lists against independent geometry ------------------------------------------------------------
def point_triangle_distance(p, a, b, c):
    """Distance from points p (k, 3) to triangles (a, b, c) (k, 3 each), by the Ericson regions."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc_ = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    out = np.empty_like(p)
    denom = va + vb + vc_
    with np.errstate(invalid="ignore", divide="ignore"):
        v, w = vb / denom, vc_ / denom
        out[:] = a + ab * v[:, None] + ac * w[:, None]
        cases = [
            ((d1 <= 0) & (d2 <= 0), a),
            ((d3 >= 0) & (d4 <= d3), b),
            ((d6 >= 0) & (d5 <= d6), c),
            ((vc_ <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * (d1 / (d1 - d3))[:, None]),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * (d2 / (d2 - d6))[:, None]),
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None]),
        ]
    done = np.zeros(len(p), bool)
    for mask, q in cases:
        sel = mask & ~done
        out[sel] = q[sel]
        done |= sel
    return np.sqrt(np.sum((p - out) ** 2, axis=1))


def polytope_distance(x, verts, tri):
    """Distances from points x (k, 3) to the closed convex polytope (vertices, triangles): 0 inside."""
    a, b, c = verts[tri[:, 0]], verts[tri[:, 1]], verts[tri[:, 2]]
    nrm = np.cross(b - a, c - a)
    flip = np.einsum("ij,ij->i", nrm, verts.mean(axis=0) - a) > 0
    nrm[flip] *= -1
    inside = np.all(np.einsum("fj,kfj->kf", nrm, x[:, None, :] - a[None]) <= 0, axis=1)
    k, f = len(x), len(tri)
    dist = point_triangle_distance(np.repeat(x, f, axis=0), np.tile(a, (k, 1)), np.tile(b, (k, 1)), np.tile(c, (k, 1)))
    return np.where(inside, 0.0, dist.reshape(k, f).min(axis=1))


@pytest.mark.parametrize("scene", [poisson_scene(n=120, c=30.0, seed=12),
                                   poisson_scene(n=80, c=10.0, radii=[0.4, 1.0, 2.5], seed=13),
                                   lattice_scene(4, spacing=2.0, r=1.5)], ids=["poisson", "mixed", "lattice"])
def test_lists_match_geometry(scene):
    exact = build("voronoi", scene, cell_test="exact")
    weak = build("voronoi", scene, cell_test="weak")
    geo = exact.cell_geometry(box=scene.bounds)
    n, S = scene.n, exact.S
    on_exact = np.zeros((S, n), bool)
    on_weak = np.zeros((S, n), bool)
    for i in range(S):
        on_exact[i, exact.lists[exact.list_off[i]:exact.list_off[i + 1]]] = True
        on_weak[i, weak.lists[weak.list_off[i]:weak.list_off[i + 1]]] = True
    assert np.all(on_weak | ~on_exact), "weak lists must hold every sphere of the exact lists"
    r = scene.radii
    for i, (verts, tri) in enumerate(geo):
        dist = polytope_distance(scene.centres, verts, tri)
        clear = np.abs(dist - r) > 1e-7 * (1 + r)
        assert np.array_equal(on_exact[i, clear], dist[clear] < r[clear]), i
        unit, w = exact.cell_planes(i)
        sd = (unit @ (scene.centres - exact.ref).T - w[:, None]).max(axis=0)
        clear = np.abs(sd - r) > 1e-7 * (1 + r)
        assert not np.any(on_weak[i, clear] & (sd[clear] > r[clear])), i  # weak lists pass the paper's test


def test_points_in_spheres_are_listed_in_their_cell():
    scene = poisson_scene(n=500, c=40.0, radii=[0.5, 1.5], seed=14)
    rng = np.random.default_rng(15)
    j = rng.integers(0, scene.n, 20000)
    u = rng.normal(size=(j.size, 3))
    x = scene.centres[j] + u / np.linalg.norm(u, axis=1)[:, None] * scene.radii[j, None] * np.cbrt(rng.random(j.size))[:, None]
    for cell_test in CRITERIA:
        acc = build("voronoi", scene, cell_test=cell_test)
        cell = spatial.cKDTree(acc.points[:acc.S]).query(x - acc.ref)[1]
        start, stop = acc.list_off[cell], acc.list_off[cell + 1]
        ok = [j[q] in acc.lists[start[q]:stop[q]] for q in range(j.size)]
        assert all(ok)


# -- cell geometry ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("scene", [poisson_scene(n=60, c=20.0, seed=16), lattice_scene(3, spacing=2.0),
                                   user_scene([[0, 0, 0], [2, 0, 0]], 1.0),
                                   user_scene([[x, y, 0.0] for x in range(3) for y in range(3)], 0.8)],
                         ids=["poisson", "lattice", "two", "coplanar"])
def test_cell_geometry_is_a_partition_of_closed_convex_cells(scene):
    acc = build("voronoi", scene)
    lo, hi = scene.bounds
    cells = acc.cell_geometry()
    assert len(cells) == acc.S
    total = 0.0
    for i, (verts, tri) in enumerate(cells):
        edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
        _, count = np.unique(edges, axis=0, return_counts=True)
        assert np.all(count == 2), "closed: every edge on two triangles"
        hull = spatial.ConvexHull(verts)
        site = acc.points[i] + acc.ref
        assert np.all(hull.equations[:, :3] @ site + hull.equations[:, 3] < 0), "the site is inside"
        assert np.all(hull.equations[:, :3] @ verts.T + hull.equations[:, 3:4] <= 1e-9 * scene.side), "convex"
        assert np.all(verts >= lo - 1e-9 * (1 + scene.side)) and np.all(verts <= hi + 1e-9 * (1 + scene.side))
        total += hull.volume
    assert total == pytest.approx(float(np.prod(hi - lo)), rel=1e-9), "the cells partition the box"
    one = acc.cell_geometry(0)
    assert len(one) == 1 and np.array_equal(one[0][0], cells[0][0])
    with pytest.raises(ValueError, match="cell index"):
        acc.cell_geometry(acc.S)


# -- worst cases (Table 2) ---------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [lambda n: packed_scene(n, spread=0.5, seed=1),
                                  lambda n: line_scene(n, length=4.0)], ids=["packed", "line"])
def test_worst_case_tests_grow_linearly(make):
    means = []
    for n in (40, 160, 640):
        scene = make(n)
        rays = random_rays(scene, 400, "volume", seed=2)
        acc, got, _ = assert_same_hits(scene, rays, "voronoi", cell_test="weak")
        means.append(got.tests.mean())
    # Q(n) = O(n) in the worst case (Table 2): N_I grows with n, at least half as fast as n
    assert means[1] > 2 * means[0] and means[2] > 2 * means[1], means


# -- errors and fallbacks --------------------------------------------------------------------------------
def test_missing_scipy_gives_a_clear_error(monkeypatch):
    real_import = builtins.__import__

    def no_scipy(name, *args, **kwargs):
        if name == "scipy" or name.startswith("scipy."):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_scipy)
    scene = poisson_scene(n=10, c=5.0, seed=1)
    with pytest.raises(ImportError, match="the Voronoi method needs scipy"):
        build("voronoi", scene)


def test_core_imports_without_scipy():
    code = ("import sys; sys.modules['scipy'] = None; sys.modules['scipy.spatial'] = None\n"
            "import raycomplex_addon.core as core\n"
            "scene = core.poisson_scene(n=10, c=5.0, seed=1)\n"
            "try:\n    core.build('voronoi', scene)\nexcept ImportError as e:\n    print('ERR', e)\n")
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[2])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root,
                         env={"PYTHONPATH": root, "PATH": ""}, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "ERR the Voronoi method needs scipy" in out.stdout


def test_qhull_failure_falls_back_to_one_cell(monkeypatch):
    def fail(*args, **kwargs):
        raise spatial.QhullError("QH6154 simulated failure")

    monkeypatch.setattr(spatial, "Delaunay", fail)
    scene = poisson_scene(n=50, c=20.0, seed=2)
    acc, got, _ = assert_same_hits(scene, all_models(scene, 200, 3), "voronoi")
    assert acc.info()["fallback"] is True and got.steps.max() == 1
    assert len(acc.cell_geometry()) == 1


def test_step_cap_hands_rays_to_the_brute_force(monkeypatch):
    monkeypatch.setattr(vmod.Voronoi, "MAX_STEPS", (0, 2))
    scene = poisson_scene(n=400, c=5.0, seed=4)
    rays = random_rays(scene, 1000, "volume", seed=5)
    acc, got, _ = assert_same_hits(scene, rays, "voronoi")
    assert got.steps.max() == 2 and np.any(got.tests >= scene.n - 1)


def test_bad_option():
    scene = poisson_scene(n=10, c=5.0, seed=1)
    with pytest.raises(ValueError, match="cell_test"):
        build("voronoi", scene, cell_test="strong")


def test_memory_counts_the_structure():
    scene = poisson_scene(n=2000, c=5.0, seed=6)
    acc = build("voronoi", scene)
    assert acc.memory_bytes == sum(a.nbytes for a in acc._structure_arrays())
    assert acc.memory_bytes >= acc.planes.nbytes + acc.lists.nbytes > 0
    assert acc.info()["neighbours_mean"] == pytest.approx(15.54, rel=0.1)  # Poisson-Voronoi: 2 + 48 pi^2 / 35


def test_builds_of_one_scene_share_its_delaunay_triangulation(monkeypatch):
    """Qhull runs once per site set of a scene: builds with other cell tests or query options reuse the
    triangulation (and the planes, CSR and KD-tree made from it) and give the structure and answers of a
    fresh build; other closing sites (``boundary``) are other sites, triangulated anew."""
    import dataclasses

    calls = []
    real = spatial.Delaunay

    def counting(points, *args, **kwargs):
        calls.append(len(points))
        return real(points, *args, **kwargs)

    monkeypatch.setattr(spatial, "Delaunay", counting)
    scene = poisson_scene(n=1500, c=10.0, seed=7)
    rays = random_rays(scene, 3000, "volume", seed=8)
    options = [{"cell_test": "weak"}, {"cell_test": "exact"}, {"cell_test": "oopov", "mailbox": False, "stop": "walk"},
               {"cell_test": "exact", "backend": "numpy"}]
    other = poisson_scene(n=1200, c=10.0, seed=9)
    shared = []
    for o in options:  # between them a throwaway scene's build (the sweep's kernel warm-up) and another live
        build("voronoi", poisson_scene(n=30, c=5.0, seed=len(shared)), boundary="simplex", **o)  # scene's (a
        shared.append(build("voronoi", scene, boundary="simplex", **o))  # table's effect rows follow all its rows)
        build("voronoi", other, boundary="simplex", **o), build("voronoi", other, **o)
    assert calls.count(1504) == 1 and calls.count(1204) == 1 and calls.count(1208) == 1, calls
    calls.clear()
    for o, acc in zip(options, shared):
        twin = dataclasses.replace(scene, centres=scene.centres.copy())  # an equal scene: nothing shared
        fresh = build("voronoi", twin, boundary="simplex", **o)
        info, again = acc.info(), fresh.info()
        info.pop("build_s"), again.pop("build_s")
        assert acc.memory_bytes == fresh.memory_bytes and info == again, o
        for a, b in zip(acc._structure_arrays() + [acc.site_of], fresh._structure_arrays() + [fresh.site_of]):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), o
        h, g = acc.intersect(rays), fresh.intersect(rays)
        assert h.t.tobytes() == g.t.tobytes() and np.array_equal(h.index, g.index), o
        assert np.array_equal(h.tests, g.tests) and np.array_equal(h.steps, g.steps), o
    assert len(calls) == len(options)
    build("voronoi", scene, cell_test="weak")  # boundary=cube: 8 closing sites, not OOPOV's 4
    assert len(calls) == 1 + len(options) and calls[-1] == calls[0] + 4
