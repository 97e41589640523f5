"""Structures report their path (issue 12): ``trace`` of naive, provocative, ray coherence and ray
classification equals the batch answer for the same ray (N_I, steps, sphere, t bits), and its
regions are the structure's own (the provocative order, the eye cube's cell lists, the sphere
rows, the hypercubes of the legs)."""
import numpy as np
import pytest

from agreement import axis_rays, lattice_scene
from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.geometry.direction_cube import cell_of
from raycomplex_addon.core.geometry.kernel import pair_hits

EDGE_DIRS = np.array([[1, 1, 1], [-1, 1, 1], [1, 1, 0], [0, -1, 1], [-0.0, 1, -0.0], [0, 0, -1], [1, -1, 0],
                      [1, 1e-17, 0], [0.5, 0.5 + 1e-16, -0.5]], float)


def traces(acc, raw):
    """Every ray of ``raw`` traced, against the batch answer for the same inputs: returns the traces
    (and the batch Hits).  The batch is made from the same raw inputs as each trace (make_rays
    normalises, and normalising twice can move a bit)."""
    rays = make_rays(raw.origins, raw.directions, raw.origin_sphere)
    h = acc.intersect(rays)
    out = []
    for k in range(len(rays)):
        tr = acc.trace(raw.origins[k], raw.directions[k], int(raw.origin_sphere[k]))
        where = f"{acc.name} {acc.options} ray {k}: o={raw.origins[k].tolist()} d={raw.directions[k].tolist()}"
        assert (tr.tests, tr.steps, tr.index) == (h.tests[k], h.steps[k], h.index[k]), where
        assert np.float64(tr.t).view(np.int64) == h.t[k].view(np.int64), where  # the same t bits
        assert len(tr.regions) == len(tr.tested), where
        flat = [j for x in tr.tested for j in x]
        assert all(0 <= j < acc.scene.n for j in flat), where
        if tr.index >= 0:
            assert tr.index in flat, where  # the answer is a sphere the trace says was tested
        out.append(tr)
    return out, h


# --------------------------------------------------------------------------- naive
def test_naive_one_region_every_sphere():
    scene = poisson_scene(n=300, c=5.0, seed=1)
    for model in ("volume", "surface"):
        raw = random_rays(scene, 40, model, seed=2)
        for tr, own in zip(traces(build("naive", scene), raw)[0], raw.origin_sphere):
            assert tr.kind == "scene" and len(tr.regions) == 1
            assert list(tr.tested[0]) == [j for j in range(scene.n) if j != own]
    empty = user_scene(np.zeros((0, 3)), np.zeros(0))
    tr = build("naive", empty).trace([0, 0, 0], [1, 0, 0])
    assert (tr.tests, tr.index, tr.t) == (0, -1, np.inf)


# --------------------------------------------------------------------------- provocative
def check_provocative(acc, raw):
    trs, _ = traces(acc, raw)
    sc = acc.scene
    for k, tr in enumerate(trs):
        assert tr.kind == "order" and np.array_equal(tr.regions, acc.order[:tr.tests])
        assert np.array_equal(tr.tested, np.asarray(tr.regions)[:, None])
        dist = np.linalg.norm(sc.centres[tr.regions] - acc.eye, axis=1)
        assert np.all(np.diff(dist) >= 0)  # the test order: by centre distance from the eye
        # the hit distances are the kernel's for each tested sphere (inf where the filter said miss)
        got = np.array([x[0] for x in tr.hit_t])
        d = make_rays(raw.origins[k:k + 1], raw.directions[k:k + 1]).directions
        ref = pair_hits(np.broadcast_to(acc.eye, (tr.tests, 3)), np.repeat(d, tr.tests, 0), sc.centres[tr.regions],
                        sc.radii[tr.regions], acc.dtype) if tr.tests else np.zeros(0)
        np.testing.assert_array_equal(got, ref)
        if tr.index >= 0:
            assert got.min() == tr.t and tr.regions[int(np.argmin(got))] == tr.index
    return trs


@pytest.mark.parametrize("c", [1.0, 10.0, 40.0])
@pytest.mark.parametrize("options", [{}, {"first_chunk": 1}, {"first_chunk": 1000}, {"dtype": "float32"}])
def test_provocative_trace_is_the_test_order(c, options):
    scene = poisson_scene(n=800, c=c, seed=3)
    raw = random_rays(scene, 60, "eye", seed=4)
    trs = check_provocative(build("provocative", scene, eye=tuple(raw.eye), **options), raw)
    assert any(tr.index >= 0 for tr in trs) and max(tr.tests for tr in trs) > 16  # past the first chunk


def test_provocative_hard_cases():
    lat = lattice_scene(4, 3.0)
    dirs = np.concatenate([EDGE_DIRS, -EDGE_DIRS])
    for eye in ((1.5, 1.5, 1.5), (3.0, 3.0, 3.0), (-5.0, 4.5, 4.5)):  # between spheres, at a centre, outside
        raw = make_rays(np.broadcast_to(eye, dirs.shape), dirs)
        check_provocative(build("provocative", lat, eye=eye), raw)
    dup = user_scene([[0, 0, 0], [0, 0, 0], [3, 0, 0], [1, 0.5, 0]], [1.0, 2.0, 1.0, 0.7])
    check_provocative(build("provocative", dup, eye=(0.5, 0.0, 0.0)),
                      make_rays(np.broadcast_to((0.5, 0.0, 0.0), dirs.shape), dirs))
    empty = user_scene(np.zeros((0, 3)), np.zeros(0))
    tr = build("provocative", empty, eye=(0, 0, 0)).trace([0, 0, 0], [1, 0, 0])
    assert (tr.tests, len(tr.regions), tr.index) == (0, 0, -1)
    with pytest.raises(ValueError, match="from its eye"):
        build("provocative", lat, eye=(1.5, 1.5, 1.5)).trace([0, 0, 0], [1, 0, 0])


# --------------------------------------------------------------------------- ray coherence
def check_coherence(acc, raw):
    """Traces of rays that the sphere rows or the eye cube finish (the grid's legs: below)."""
    trs, h = traces(acc, raw)
    for k, tr in enumerate(trs):
        assert tr.kind == "lists"
        region = tr.regions[0] if tr.regions else None
        d = make_rays(raw.origins[k:k + 1], raw.directions[k:k + 1]).directions
        cell = int(cell_of(d, acc.N)[0][0])
        if raw.origin_sphere[k] < 0 and acc.scene.n:
            assert region == ("eye", cell) and len(tr.regions) == 1
            first = int(acc.eye_offsets[cell])  # a prefix of the cell's list, in lb order
            np.testing.assert_array_equal(tr.tested[0], acc.eye_lists[first:first + tr.tests])
        elif raw.origin_sphere[k] >= 0 and acc.sphere_lists.shape[1]:
            i = int(raw.origin_sphere[k])
            assert region == ("sphere", i, cell)
            row = acc.sphere_lists[i].tolist()
            pos = [row.index(j) for j in tr.tested[0]]
            assert pos == sorted(pos)  # the row's spheres, in its (lb) order
            legs = tr.regions[1:]
            assert all(r[0] == "grid" for r in legs)
            if not legs:
                assert tr.steps == 1
    return trs, h


def test_ray_coherence_eye_cube_lists():
    scene = poisson_scene(n=600, c=10.0, seed=5)
    raw = random_rays(scene, 80, "eye", seed=6)
    for options in ({"N": 20}, {"N": 3, "lazy": False}, {"N": 100, "dtype": "float32"}):
        check_coherence(build("ray_coherence", scene, eye=tuple(raw.eye), **options), raw)
    lat = lattice_scene(4, 3.0)
    dirs = np.concatenate([EDGE_DIRS, -EDGE_DIRS])
    for eye in ((1.5, 1.5, 1.5), (3.0, 3.0, 3.0)):
        check_coherence(build("ray_coherence", lat, eye=eye, N=7), make_rays(np.broadcast_to(eye, dirs.shape), dirs))


def test_ray_coherence_sphere_rows():
    scene = poisson_scene(n=600, c=10.0, seed=7)
    raw = random_rays(scene, 150, "surface", seed=8)
    for options in ({}, {"list_size": 4, "N": 3}, {"list_size": 48, "N": 100, "dtype": "float32"}):
        acc = build("ray_coherence", scene, **options)
        check_coherence(acc, raw)
    dup = user_scene([[0, 0, 0], [0, 0, 0], [3, 0, 0], [1, 0.5, 0]], [1.0, 2.0, 1.0, 0.7])
    acc = build("ray_coherence", dup, list_size=2)
    raw = random_rays(dup, 200, "surface", seed=1)
    check_coherence(acc, raw)


def test_ray_coherence_grid_legs_past_the_horizon():
    scene = poisson_scene(n=800, c=2.0, seed=9)  # sparse: rows of 2 spheres end before most hits
    raw = random_rays(scene, 200, "surface", seed=10)
    acc = build("ray_coherence", scene, list_size=2)
    trs, h = check_coherence(acc, raw)
    legs = [tr for tr in trs if len(tr.regions) > 1]
    assert len(legs) > 20
    for k, tr in enumerate(trs):  # the legs are the grid's own trace of the ray
        if len(tr.regions) > 1:
            grid = acc.fallback.trace(raw.origins[k], raw.directions[k], int(raw.origin_sphere[k]))
            assert tr.regions[1:] == [("grid", c) for c in grid.regions] and tr.steps == 1 + grid.steps


# --------------------------------------------------------------------------- ray classification
def check_classification(acc, raw):
    trs, _ = traces(acc, raw)
    for tr in trs:
        assert tr.kind == "lists"
        if tr.regions == ["scene"]:  # beyond the pad's cover: the brute force
            continue
        assert tr.steps == len(tr.regions)
        for (oc, dc), tested in zip(tr.regions, tr.tested):
            r = int(acc.row[oc])
            assert r >= 0
            lst = acc.pool[acc.offsets[r, dc]:acc.offsets[r, dc + 1]].tolist()
            pos = [lst.index(j) for j in tested]
            assert pos == sorted(pos)  # the hypercube's list, in its (lb) order
    return trs


@pytest.mark.parametrize("options", [{}, {"M": 1, "horizon": 0.3}, {"M": 5, "horizon": 4.0}, {"dtype": "float32"}])
def test_ray_classification_one_region_per_leg(options):
    scene = poisson_scene(n=500, c=4.0, seed=11)
    trs = []
    for model in ("volume", "boundary", "surface", "outside"):
        trs += check_classification(build("ray_classification", scene, **options), random_rays(scene, 40, model, seed=12))
    assert max(len(tr.regions) for tr in trs) > 1  # rays that take more than one leg


def test_ray_classification_hard_cases():
    lat = lattice_scene(4, 3.0)
    dirs = np.concatenate([EDGE_DIRS, -EDGE_DIRS])
    acc = build("ray_classification", lat, M=2, horizon=0.5)
    check_classification(acc, axis_rays(lat))
    check_classification(acc, make_rays(np.repeat(lat.centres[:4] + 1.5, len(dirs), 0), np.tile(dirs, (4, 1))))
    one = user_scene([[1.0, 2.0, 3.0]], 1.5)
    far = make_rays(np.array([[100.0, 2, 3], [1, -50, 3], [1, 2, 3], [1, 2, 4.5], [1e12, 0, 0]]),
                    np.array([[-1.0, 0, 0], [0, 1, 0], [1, 1, 1], [0, 0, 1], [-1, 0, 0]]))
    trs = check_classification(build("ray_classification", one), far)
    assert trs[-1].regions == ["scene"] and trs[-1].tested == [[0]]  # a far origin: the brute force
    empty = user_scene(np.zeros((0, 3)), np.zeros(0))
    tr = build("ray_classification", empty).trace([0, 0, 0], [1, 0, 0])
    assert (tr.tests, tr.regions, tr.index) == (0, [], -1)


def test_provocative_counts_a_hit_whose_t_rounds_below_its_bound():
    """Found by the trace: a ray from (1.5, 1.5, 1.5) aimed at the centre of the lattice sphere at
    (3, 3, 3) hits it at a t a hair below |c - eye| - r, so K* = searchsorted(s, t*) counted 0 tests
    (the hit sphere not among them); the sequential algorithm tests the 8 nearest spheres."""
    from test_naive_provocative import sequential_provocative

    lat = lattice_scene(4, 3.0)
    eye = np.array([1.5, 1.5, 1.5])
    dirs = make_rays(np.broadcast_to(eye, (8, 3)), lat.centres[[0, 1, 4, 5, 16, 17, 20, 21]] - eye).directions
    h = build("provocative", lat, eye=tuple(eye)).intersect(make_rays(np.broadcast_to(eye, dirs.shape), dirs))
    for k, d in enumerate(dirs):
        t, i, tests = sequential_provocative(lat, eye, d)
        assert (h.t[k], h.index[k], h.tests[k]) == (t, i, tests)
