"""Structures report their path (issue 12): ``trace(ray)`` of the grid (cells), the octree (leaves)
and the Voronoi walk (sites) comes from the traversal that answers batches, so its N_I, steps,
sphere and t (bits) equal the batch answer, for random rays and the hard cases of each partition,
with every option set; the path itself is a walk through adjacent regions of the structure."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from agreement import lattice_scene
from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays
from raycomplex_addon.core.geometry import frame
from raycomplex_addon.core.geometry.slab import clip

OPTION_SETS = [dict(cell_test=ct, mailbox=mb) for ct, mb in itertools.product(("exact", "weak"), (False, True))]


def raw_rays(scene, m, seed):
    """Raw (un-normalised) origins, directions and origin spheres: random volume rays, surface rays,
    axis-parallel rays with -0.0 components, rays missing the box and rays from far away."""
    rng = np.random.default_rng(seed)
    lo, hi = scene.bounds
    o = [rng.uniform(lo, hi, (m, 3))]
    d = [rng.normal(size=(m, 3)) * rng.uniform(0.1, 10.0, (m, 1))]
    own = [np.full(m, -1)]
    surf = random_rays(scene, m, "surface", seed=seed + 1)
    o.append(surf.origins), d.append(surf.directions), own.append(surf.origin_sphere)
    axis = np.full((m, 3), -0.0)
    axis[np.arange(m), rng.integers(0, 3, m)] = rng.choice([-1.0, 1.0], m)
    o.append(scene.centres[rng.integers(0, scene.n, m)]), d.append(axis), own.append(np.full(m, -1))
    out = hi + (hi - lo) * rng.uniform(0.1, 1.0, (m // 4, 3))  # outside the box, pointing away
    o.append(out), d.append(rng.uniform(0.1, 1.0, (m // 4, 3))), own.append(np.full(m // 4, -1))
    far = (lo + hi) / 2 + 1e7 * float(np.max(hi - lo)) * rng.normal(size=(3, 3))  # the brute force
    o.append(far), d.append((lo + hi) / 2 - far), own.append(np.full(3, -1))
    return np.concatenate(o), np.concatenate(d), np.concatenate(own)


def check_traces(acc, o, d, own):
    """Every ray's trace against its batch answer (same rays, normalised by the same make_rays);
    the traces' own invariants; the traces."""
    hits = acc.intersect(make_rays(o, d, own))
    traces = []
    for i in range(len(o)):
        tr = acc.trace(o[i], d[i], int(own[i]))
        where = f"{acc.name} {acc.options} ray {i}: o={o[i].tolist()} d={d[i].tolist()} own={own[i]}"
        assert tr.tests == hits.tests[i], where
        assert tr.steps == hits.steps[i], where
        assert tr.index == hits.index[i], where
        assert np.float64(tr.t).tobytes() == hits.t[i].tobytes(), where
        assert len(tr.regions) == len(tr.tested)
        flat = np.concatenate(tr.tested) if tr.tested else np.zeros(0, np.int64)
        assert not np.isin(own[i], flat) or own[i] < 0, where  # never the own sphere
        walked = [t for r, t in zip(tr.regions, tr.tested) if r >= 0]  # (-1: the brute force, which tests all)
        if acc.options["mailbox"] and walked:
            once = np.concatenate(walked)
            assert np.unique(once).size == once.size, where  # each sphere at most once in the walk
        if tr.index >= 0:
            assert tr.index in flat, where  # the hit sphere was tested on the way
        traces.append(tr)
    return hits, traces


def inside_box(o, d, box, tol):
    """The ray (o, d) meets the box [lo, hi] grown by tol."""
    return bool(clip(o[None], d[None], box[0] - tol, box[1] + tol)[2][0])


@pytest.mark.parametrize("options", OPTION_SETS + [dict(resolution="explicit", cells=3), dict(resolution="proportional", k=4.0),
                                     dict(dtype="float32")])
def test_grid_trace_is_the_batch_traversal(options):
    scene = poisson_scene(n=400, c=10.0, seed=3)
    acc = build("grid", scene, **options)
    o, d, own = raw_rays(scene, 40, seed=4)
    # rays lying in cell planes (origins on planes, one direction component zero) and through cell edges
    rng = np.random.default_rng(5)
    p = acc.planes
    off = np.concatenate([[0], np.cumsum(acc.cells + 1)])
    extra_o, extra_d = [], []
    for a in range(3):
        pick = p[off[a] + rng.integers(0, acc.cells[a] + 1, 12)]
        oo = rng.uniform(acc.lo, acc.hi, (12, 3))
        oo[:, a] = pick
        dd = rng.normal(size=(12, 3))
        dd[:, a] = -0.0
        extra_o.append(oo), extra_d.append(dd)
        b = (a + 1) % 3  # along a cell edge: on planes of two axes, moving along the third
        oo = oo.copy()
        oo[:, b] = p[off[b] + rng.integers(0, acc.cells[b] + 1, 12)]
        dd = np.zeros((12, 3))
        dd[:, 3 - a - b] = rng.choice([-1.0, 1.0], 12)
        extra_o.append(oo), extra_d.append(dd)
    o, d = np.concatenate([o] + extra_o), np.concatenate([d] + extra_d)
    own = np.concatenate([own, np.full(sum(len(x) for x in extra_o), -1)])
    hits, traces = check_traces(acc, o, d, own)
    N = acc.cells
    for i, tr in enumerate(traces):
        assert tr.kind == "cells" and tr.boxes.shape == (len(tr.regions), 2, 3)
        if tr.regions == [-1]:  # the brute force: the far rays only
            assert frame.far_rays(o[i:i + 1] - acc.ref, acc.scale)[0]
            continue
        assert len(tr.regions) == tr.steps
        ijk = np.stack(np.unravel_index(np.asarray(tr.regions, np.int64), tuple(N)), axis=1)
        assert np.all(np.abs(np.diff(ijk, axis=0)).sum(axis=1) == 1)  # face neighbours, one axis per step
        tol = 1e-9 * float(np.max(acc.hi - acc.lo))
        for k, cell in enumerate(tr.regions):
            lst = acc.lists[acc.offsets[cell]:acc.offsets[cell + 1]]
            assert np.all(np.isin(tr.tested[k], lst))  # tested spheres are on the cell's list
            assert inside_box(o[i], d[i], tr.boxes[k], tol)  # the ray passes through the cell
            assert np.all(tr.boxes[k, 0] <= tr.boxes[k, 1])


@pytest.mark.parametrize("options", OPTION_SETS + [dict(leaf_size=1, in_flight=2), dict(dtype="float32")])
def test_octree_trace_is_the_batch_traversal(options):
    scene = poisson_scene(n=400, c=10.0, seed=6)
    acc = build("octree", scene, **options)
    o, d, own = raw_rays(scene, 40, seed=7)
    # rays in the root's mid-planes (the planes every level shares), with -0.0 components
    rng = np.random.default_rng(8)
    mid = (acc.root_lo + acc.root_hi) / 2
    extra = rng.uniform(acc.root_lo, acc.root_hi, (30, 3))
    dd = rng.normal(size=(30, 3))
    for a in range(3):
        extra[10 * a:10 * a + 10, a] = mid[a]
        dd[10 * a:10 * a + 10, a] = -0.0
    o, d, own = np.concatenate([o, extra]), np.concatenate([d, dd]), np.concatenate([own, np.full(30, -1)])
    hits, traces = check_traces(acc, o, d, own)
    _, stats = acc.intersect_stats(make_rays(o, d, own))
    tol = 1e-9 * float(np.max(acc.root_hi - acc.root_lo))
    for i, tr in enumerate(traces):
        assert tr.kind == "nodes"
        if tr.regions == [-1]:
            continue
        assert len(tr.regions) == stats["leaf_steps"][i]
        assert tr.steps - len(tr.regions) == stats["internal_steps"][i]  # internal nodes: steps - leaves
        assert np.all(acc.first_child[np.asarray(tr.regions, np.int64)] < 0)  # leaves only
        for k, node in enumerate(tr.regions):
            lst = acc.spheres[acc.offsets[node]:acc.offsets[node + 1]]
            assert np.all(np.isin(tr.tested[k], lst))
            assert inside_box(o[i], d[i], tr.boxes[k], tol)
        if len(tr.regions) > 1:  # consecutive leaves touch
            b = tr.boxes
            assert np.all(b[1:, 0] <= b[:-1, 1] + tol) and np.all(b[:-1, 0] <= b[1:, 1] + tol)


@pytest.mark.parametrize("options", OPTION_SETS + [dict(dtype="float32")])
def test_voronoi_trace_is_the_batch_walk(options):
    pytest.importorskip("scipy")
    scene = poisson_scene(n=300, c=20.0, seed=9)
    acc = build("voronoi", scene, **options)
    o, d, own = raw_rays(scene, 40, seed=10)
    # origins on bisector planes, rays in them, and rays through Voronoi vertices (circumcentres)
    rng = np.random.default_rng(11)
    S = acc.S
    row = np.repeat(np.arange(S), np.diff(acc.nbr_off))
    pick = rng.integers(0, row.size, 40)
    i, k = row[pick], acc.nbr[pick].astype(np.int64)
    real = k < S
    mid = (acc.points[i[real]] + acc.points[k[real]]) / 2 + acc.ref
    along = acc.points[k[real]] - acc.points[i[real]]
    in_plane = np.cross(along, rng.normal(size=along.shape))
    from scipy.spatial import Delaunay

    tets = Delaunay(acc.points).simplices
    tets = tets[np.all(tets < S, axis=1)][:40]
    p = acc.points[tets]
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    vert = p[:, 0] + (np.einsum("ij,ij->i", a, a)[:, None] * np.cross(b, c) + np.einsum("ij,ij->i", b, b)[:, None]
                      * np.cross(c, a) + np.einsum("ij,ij->i", c, c)[:, None] * np.cross(a, b)) / (2 * det)[:, None]
    vert = vert + acc.ref
    start = rng.uniform(scene.box_lo, scene.box_hi, (len(vert), 3))
    extra_o = np.concatenate([mid, mid, start])
    extra_d = np.concatenate([in_plane, along, vert - start])
    o, d = np.concatenate([o, extra_o]), np.concatenate([d, extra_d])
    own = np.concatenate([own, np.full(len(extra_o), -1)])
    hits, traces = check_traces(acc, o, d, own)
    nbrs = [set(acc.nbr[acc.nbr_off[s]:acc.nbr_off[s + 1]].tolist()) for s in range(S)]
    for i, tr in enumerate(traces):
        assert tr.kind == "sites" and tr.boxes is None
        walked = [r for r in tr.regions if r >= 0]
        assert len(walked) == tr.steps
        assert all(b in nbrs[a] for a, b in zip(walked, walked[1:]))  # the walk crosses cell faces
        for k, cell in enumerate(walked):
            lst = acc.lists[acc.list_off[cell]:acc.list_off[cell + 1]]
            assert np.all(np.isin(tr.tested[k], lst))


def test_voronoi_trace_at_the_step_cap_ends_with_the_brute_force(monkeypatch):
    pytest.importorskip("scipy")
    from raycomplex_addon.core.algorithms import voronoi as vmod

    monkeypatch.setattr(vmod.Voronoi, "MAX_STEPS", (0, 2))
    scene = poisson_scene(n=300, c=5.0, seed=12)
    acc = build("voronoi", scene)
    o, d, own = raw_rays(scene, 20, seed=13)
    _, traces = check_traces(acc, o, d, own)
    capped = [tr for tr in traces if tr.regions and tr.regions[-1] == -1 and tr.steps == 2]
    assert capped and all(len(tr.tested[-1]) >= scene.n - 1 for tr in capped)


@pytest.mark.parametrize("name", ["grid", "octree", "voronoi"])
def test_lattice_scene_ties(name):
    """Cospherical sites, spheres touching cell planes: the ties of every partition."""
    if name == "voronoi":
        pytest.importorskip("scipy")
    scene = lattice_scene(4, 3.0, 1.0)
    rng = np.random.default_rng(14)
    g = np.arange(4) * 3.0
    o = np.stack([rng.choice(g, 60) + 1.5 * rng.integers(0, 2, 60) for _ in range(3)], axis=1)
    d = np.where(rng.random((60, 3)) < 0.3, -0.0, rng.normal(size=(60, 3)))
    d[np.all(d == 0, axis=1), 0] = 1.0
    for options in OPTION_SETS:
        check_traces(build(name, scene, **options), o, d, np.full(60, -1))
