"""Marton's OOPOV protocol as options of the Voronoi method (issue 16; docs/algorithms/voronoi.md):
``stop="walk"`` (test every visited cell's list until the ray leaves the diagram), ``eye_site`` (the eye
as a site) and ``boundary="simplex"`` (OOPOV's bounding tetrahedron), checked against independent
geometry and the brute force; both backends give the same answers and counters."""
from __future__ import annotations

import numpy as np
import pytest

from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.accelerator import OptionError
from raycomplex_addon.core.algorithms import voronoi as vmod
from raycomplex_addon.core.jit import runtime

from agreement import assert_same_hits

spatial = pytest.importorskip("scipy.spatial")

OOPOV = dict(cell_test="weak", mailbox=False, stop="walk", boundary="simplex")


def oopov_scene(n=300, c=5.0, seed=3):
    """OOPOV's layout (randomobjects in main.cxx): centres in [-h, h]^2 x [0, 2h], the eye at the origin."""
    h = poisson_scene(n=n, c=c, seed=seed).side / 2
    return poisson_scene(n=n, c=c, seed=seed, origin=(-h, -h, 0.0))


def frustum_rays(k=20):
    """OOPOV's primary rays (camera at 0, direction +z, right (1, 0, 0), up (0, 1, 0)): a k x k grid."""
    x = (2 * np.arange(k) - k + 0.5) / k
    y = (k - 2 * np.arange(k) - 0.5) / k
    X, Y = np.meshgrid(x, y)
    d = np.stack([X.ravel(), Y.ravel(), np.ones(k * k)], axis=1)
    return make_rays(np.zeros_like(d), d)


def test_simplex_encloses_the_sites():
    rng = np.random.default_rng(0)
    sites = rng.uniform(-5, 5, size=(200, 3)) * [1, 2, 3]
    b = vmod.oopov_simplex(sites)
    nrm = np.array([[1, 1, 1], [-1, 1, 1], [0, -1, 1], [0, 0, -1]], float)
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    proj = sites @ nrm.T
    top = proj.max(axis=0) + 0.5 * (proj.max(axis=0) - proj.min(axis=0))
    for i in range(4):  # vertex i on faces i, i + 1, i + 2, strictly inside face i + 3
        on = [(i + j) % 4 for j in range(3)]
        np.testing.assert_allclose(b[i] @ nrm[on].T, top[on], rtol=1e-12, atol=1e-12)
        assert b[i] @ nrm[(i + 3) % 4] < top[(i + 3) % 4]
    bary = np.linalg.solve(np.vstack([b.T, np.ones(4)]), np.vstack([sites.T, np.ones(len(sites))]))
    assert np.all(bary > 0)  # every site strictly inside


@pytest.mark.parametrize("boundary", ["cube", "simplex"])
def test_eye_site_is_a_cell(boundary):
    scene = oopov_scene()
    plain = build("voronoi", scene, backend="numpy", boundary=boundary)
    eye = build("voronoi", scene, backend="numpy", boundary=boundary, eye_site=(0.0, 0.0, 0.0))
    assert eye.S == plain.S + 1
    np.testing.assert_array_equal(eye.points[eye.S - 1] + eye.ref, [0.0, 0.0, 0.0])
    assert eye.tree.query(-eye.ref)[1] == eye.S - 1  # rays from the eye start in its cell
    own = eye.lists[eye.list_off[eye.S - 1]:eye.list_off[eye.S]]
    for j in own:  # the eye's list: spheres no bisector plane of the eye cell separates (weak test)
        unit, w = eye.cell_planes(eye.S - 1)
        assert np.max(unit @ (scene.centres[j] - eye.ref) - w) <= scene.radii[j] + eye.pad
    # at a centre it merges with that site (OOPOV merges coinciding sites)
    same = build("voronoi", scene, backend="numpy", eye_site=tuple(scene.centres[5]))
    assert same.S == plain.S


@pytest.mark.parametrize("bad", [{"cell_test": "loose"}, {"stop": "never"}, {"boundary": "sphere"}, {"eye_site": "1,2"}, {"eye_site": (0, 0, np.nan)}])
def test_bad_protocol_options(bad):
    key = next(iter(bad))
    with pytest.raises(OptionError, match=key):
        build("voronoi", oopov_scene(n=20), **bad)


@pytest.mark.parametrize("options", [OOPOV, {**OOPOV, "mailbox": True, "cell_test": "exact"}, {**OOPOV, "boundary": "cube"},
                                     {**OOPOV, "eye_site": (0.0, 0.0, 0.0)}])
def test_walk_is_exact(options):
    scene = oopov_scene()
    rays = make_rays(np.concatenate([frustum_rays().origins, random_rays(scene, 800, "volume", seed=1).origins]),
                     np.concatenate([frustum_rays().directions, random_rays(scene, 800, "volume", seed=1).directions]))
    assert_same_hits(scene, rays, "voronoi", backend="numpy", **options)


def test_walk_visits_every_cell_the_ray_crosses():
    """stop=walk goes on to the diagram's end: the cells of the sites nearest to dense samples along
    the ray (an independent KD-tree over sites and closing sites) appear in the walk, in order, and the
    walk ends where the samples enter a closing site's cell; its N_I without mailbox is the sum of the
    visited lists."""
    scene = oopov_scene(n=200, c=10.0)
    acc = build("voronoi", scene, backend="numpy", eye_site=(0.0, 0.0, 0.0), **OOPOV)
    tree = spatial.cKDTree(acc.points)
    rng = np.random.default_rng(5)
    for _ in range(25):
        d = rng.normal(size=3) * [0.3, 0.3, 1.0]
        d = np.abs(d) * [np.sign(rng.normal()), np.sign(rng.normal()), 1.0]
        tr = acc.trace(np.zeros(3), d)
        regions = list(tr.regions)
        u = d / np.linalg.norm(d)
        ts = np.linspace(0.0, 40 * scene.side, 200_000)
        near = tree.query(-acc.ref + ts[:, None] * u)[1]
        runs = near[np.concatenate([[True], near[1:] != near[:-1]])]
        real = list(runs[: np.argmax(runs >= acc.S)]) if np.any(runs >= acc.S) else list(runs)
        assert real[-1] == regions[-1], "the walk ends at the last real cell before a closing site's"
        it = iter(regions)
        assert all(any(c == r for r in it) for c in real), "a crossed cell is missing from the walk"
        sizes = np.diff(acc.list_off)[regions]
        assert sum(len(x) for x in tr.tested) == sizes.sum()


def test_stops_nest():
    """early <= box <= walk, ray by ray, in tests and steps, with the same answers; box walks every
    cell up to the box exit (the cells of a miss are those of early) and no further."""
    scene = oopov_scene()
    rays = random_rays(scene, 1500, "volume", seed=2)
    got = {stop: build("voronoi", scene, backend="numpy", cell_test="weak", mailbox=False, stop=stop).intersect(rays)
           for stop in ("early", "box", "walk")}
    early, box, walk = got["early"], got["box"], got["walk"]
    assert np.array_equal(early.index, walk.index) and np.array_equal(early.index, box.index)
    for lo, hi in ((early, box), (box, walk)):
        assert np.all(hi.tests >= lo.tests) and np.all(hi.steps >= lo.steps)
    miss = early.index < 0
    assert np.array_equal(box.steps[miss], early.steps[miss]) and np.any(box.steps[~miss] > early.steps[~miss])
    assert walk.tests.mean() > 1.2 * box.tests.mean() > 1.2 * early.tests.mean()
    acc = build("voronoi", scene, backend="numpy", cell_test="weak", mailbox=False, stop="box")
    k = int(np.flatnonzero(~miss)[0])
    tr = acc.trace(rays.origins[k], rays.directions[k])
    t0, t1, _ = vmod.clip(rays.origins[k:k + 1] - acc.ref, rays.directions[k:k + 1], acc._lo, acc._hi)
    t_in = t0
    for cell in tr.regions[:-1]:  # every cell but the last is left before the box exit
        t_in, _ = acc._exit(np.array([cell]), rays.origins[k:k + 1] - acc.ref, rays.directions[k:k + 1], t_in)
        assert t_in[0] < t1[0]
    t_last, _ = acc._exit(np.array([tr.regions[-1]]), rays.origins[k:k + 1] - acc.ref, rays.directions[k:k + 1], t_in)
    assert t_last[0] >= t1[0]


def test_default_options_unchanged():
    """The protocol options' defaults build the structure of before (eight cube sentinels, no extra site)."""
    scene = oopov_scene(n=100)
    acc = build("voronoi", scene, backend="numpy")
    assert len(acc.points) == acc.S + 8 and acc.S == len(np.unique(scene.centres, axis=0))
    explicit = build("voronoi", scene, backend="numpy", stop="early", boundary="cube", eye_site=None)
    assert np.array_equal(acc.lists, explicit.lists) and np.array_equal(acc.planes, explicit.planes)


def pairs(acc):
    return set(zip(np.repeat(np.arange(acc.S), np.diff(acc.list_off)).tolist(), acc.lists.tolist()))


def test_oopov_cell_test_is_the_published_predicate():
    """cell_test="oopov" lists (cell, sphere) pairs passing, for every plane of the cell, the weak
    test or OOPOV's as published: (n . c - w - r - pad) n_y^2 <= 1e-4 (componentwise product read as
    its y component); a superset of weak, strictly larger at high occupancy, and still exact."""
    scene = oopov_scene(n=400, c=50.0)
    weak = build("voronoi", scene, backend="numpy", **OOPOV)
    pub = build("voronoi", scene, backend="numpy", **{**OOPOV, "cell_test": "oopov"})
    pw, pp = pairs(weak), pairs(pub)
    assert pw < pp
    rp = scene.radii + pub.pad
    for cell, j in pp - pw:
        unit, w = pub.cell_planes(cell)
        sd = unit @ (scene.centres[j] - pub.ref) - w
        assert np.any(sd > rp[j])  # the weak test fails ...
        assert np.all((sd <= rp[j]) | ((sd - rp[j]) * unit[:, 1] ** 2 <= vmod.OOPOV_EPS))  # ... the published one passes
    rays = make_rays(np.concatenate([frustum_rays().origins, random_rays(scene, 500, "volume", seed=1).origins]),
                     np.concatenate([frustum_rays().directions, random_rays(scene, 500, "volume", seed=1).directions]))
    assert_same_hits(scene, rays, "voronoi", backend="numpy", **{**OOPOV, "cell_test": "oopov"})


@pytest.mark.skipif(not runtime.available(), reason="numba cannot be imported")
@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("options", [OOPOV, {**OOPOV, "cell_test": "oopov"}, {**OOPOV, "eye_site": (0.0, 0.0, 0.0)}, {**OOPOV, "mailbox": True},
                                     {"stop": "walk"}, {"stop": "box", "mailbox": False},
                                     {"boundary": "simplex", "eye_site": (1.0, -2.0, 0.5)}])
def test_backends_identical(options, dtype):
    scene = oopov_scene()
    parts = [frustum_rays(), random_rays(scene, 1000, "volume", seed=4), random_rays(scene, 500, "outside", seed=4)]
    rays = make_rays(np.concatenate([p.origins for p in parts]), np.concatenate([p.directions for p in parts]))
    a = build("voronoi", scene, backend="numpy", dtype=dtype, **options)
    b = build("voronoi", scene, backend="numba", dtype=dtype, **options)
    assert np.array_equal(a.lists, b.lists) and np.array_equal(a.list_off, b.list_off)
    ra, rb = a.intersect(rays), b.intersect(rays)
    for key in ("index", "tests", "steps"):
        assert np.array_equal(getattr(ra, key), getattr(rb, key)), key
    assert np.array_equal(ra.t.view(np.int64), rb.t.view(np.int64))
