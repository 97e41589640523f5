"""The uniform grid (section 5.2, regular space partitioning): same first hits as the brute force for
every option, on random scenes and on the hard cases of cell boundaries; the paper's pow2 cell
counts; the mailbox; the counters against a one-ray-at-a-time reference traversal."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agreement import assert_same_hits, axis_rays, brute_force, lattice_scene
from raycomplex_addon.core import Rays, build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.algorithms import grid as grid_module
from raycomplex_addon.core.algorithms.grid import pow2_cells
from raycomplex_addon.core.geometry.slab import clip

COMBOS = [dict(resolution=res, cell_test=ct, mailbox=mb)
          for res, ct, mb in itertools.product(("pow2", "proportional"), ("exact", "weak"), (False, True))]


def every_option(scene, rays, **extra):
    """assert_same_hits for every resolution / criterion / mailbox combination; the runs."""
    out = []
    for combo in COMBOS + [dict(resolution="explicit", cells=c, cell_test=ct, mailbox=mb)
                           for c, ct, mb in itertools.product((1, 3), ("exact", "weak"), (False, True))]:
        out.append(assert_same_hits(scene, rays, "grid", **{**combo, **extra}))
    return out


# -- the pow2 rule --------------------------------------------------------------------------------
@pytest.mark.parametrize("c", [0.5, 1.0, 5.0, 10.0, 50.0])
def test_pow2_reproduces_the_papers_cell_counts(c):
    expected = {10000: 16, 20000: 16, 50000: 32, 100000: 32, 200000: 32, 500000: 64}
    for n, per_axis in expected.items():
        scene = poisson_scene(n=n, c=c, seed=1)
        lo, hi = scene.bounds
        cells = pow2_cells(hi - lo, n / float(np.prod(hi - lo)))
        assert cells.tolist() == [per_axis] * 3, (n, c, cells)
        width = (hi - lo) / cells
        a0 = scene.rho ** (-1 / 3)  # the cell width lies in [1, 2) rho^(-1/3) (grown box: just above)
        assert np.all(width >= a0 * 0.999) and np.all(width < 2.06 * a0)


def test_grid_uses_the_pow2_rule_by_default():
    scene = poisson_scene(n=20000, c=5.0, seed=2)
    acc = build("grid", scene)
    assert acc.cells.tolist() == [16, 16, 16]
    assert acc.options["resolution"] == "pow2"


def test_proportional_rule_gives_about_k_n_cells():
    scene = poisson_scene(n=5000, c=5.0, seed=3)
    for k in (0.5, 1.0, 4.0):
        acc = build("grid", scene, resolution="proportional", k=k)
        assert abs(np.prod(acc.cells) / (k * scene.n) - 1) < 0.2


# -- agreement with the brute force -----------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(n=st.integers(0, 40), seed=st.integers(0, 2**31 - 1), mixed=st.booleans(),
       spread=st.sampled_from([2.0, 10.0, 40.0]), model=st.sampled_from(["inside", "outside", "surface"]))
def test_random_scenes_agree_with_naive(n, seed, mixed, spread, model):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-spread, spread, (n, 3))
    radii = rng.uniform(0.2, 3.0, n) if mixed else np.full(n, 1.0)
    scene = user_scene(centres, radii) if n else user_scene(np.zeros((0, 3)), np.zeros(0))
    m = 60
    if model == "surface" and n:
        idx = rng.integers(0, n, m)
        normal = rng.normal(size=(m, 3))
        normal /= np.linalg.norm(normal, axis=1)[:, None]
        d = rng.normal(size=(m, 3))
        d = np.where((np.sum(d * normal, axis=1) < 0)[:, None], -d, d)
        rays = make_rays(centres[idx] + radii[idx, None] * normal, d, idx, model="surface")
    else:
        scale = spread * (1.0 if model == "inside" else 4.0)
        rays = make_rays(rng.uniform(-scale, scale, (m, 3)), rng.normal(size=(m, 3)))
    got = {}
    for combo in COMBOS:
        got[tuple(combo.values())] = assert_same_hits(scene, rays, "grid", **combo)[1]
    for res in ("pow2", "proportional"):
        for ct in ("exact", "weak"):
            off, on = got[(res, ct, False)], got[(res, ct, True)]
            # the mailbox never changes a hit, and lowers or keeps N_I ray by ray; same cells visited
            assert np.array_equal(off.index, on.index) and np.array_equal(off.t, on.t)
            assert np.all(on.tests <= off.tests) and np.array_equal(on.steps, off.steps)


@pytest.mark.parametrize("model", ["volume", "surface", "boundary", "outside", "eye"])
def test_poisson_scene_agrees_with_naive(model):
    scene = poisson_scene(n=1200, c=10.0, seed=5)
    rays = random_rays(scene, 600, model, seed=6)
    every_option(scene, rays)


def test_float32_kernel_agrees_with_naive_float32():
    scene = poisson_scene(n=800, c=20.0, seed=7)
    rays = random_rays(scene, 800, "volume", seed=7)
    for combo in COMBOS[:4]:
        assert_same_hits(scene, rays, "grid", dtype="float32", **combo)


# -- hard cases ---------------------------------------------------------------------------------
def lattice_on_planes():
    """4^3 unit spheres at 0, 3, 6, 9 with 11 cells of width 1 per axis: every centre, every sphere
    extreme (centre +- r) and every tangent line lies on cell planes."""
    scene = lattice_scene(4, 3.0, 1.0)
    lo, hi = scene.bounds
    assert np.allclose(lo, -1.0) and np.allclose(hi, 10.0)
    return scene


def vertex_rays(scene, m=300, seed=0):
    """Rays from grid vertices (integer points) towards other integer points, some axis-parallel,
    some diagonal through cell vertices and edges, with -0.0 components kept (Rays built directly)."""
    rng = np.random.default_rng(seed)
    o = rng.integers(-3, 13, (m, 3)).astype(float)
    target = rng.integers(-1, 11, (m, 3)).astype(float)
    d = target - o
    d[np.all(d == 0, axis=1)] = (1.0, 1.0, 1.0)
    d[: m // 4] = np.sign(rng.normal(size=(m // 4, 3))) * (rng.random((m // 4, 3)) < 0.5)
    d[: m // 4][np.all(d[: m // 4] == 0, axis=1)] = (0.0, 0.0, -1.0)
    d = d / np.linalg.norm(d, axis=1)[:, None]
    d = np.where(d == 0, np.where(rng.random(d.shape) < 0.5, -0.0, 0.0), d)
    return Rays(o, d, np.full(m, -1, np.int64), "vertex")


def tangent_rays(scene):
    """Axis-parallel rays tangent to lattice spheres along cell planes (offset exactly r = 1)."""
    base = axis_rays(scene, per_axis=6, seed=3)
    o, d = base.origins.copy(), base.directions.copy()
    axis = np.argmax(np.abs(d), axis=1)
    other = (axis + 1) % 3
    o[np.arange(len(o)), other] += 1.0
    return Rays(o, np.where(d == 0, -0.0, d), np.full(len(o), -1, np.int64), "tangent")


def test_rays_along_cell_planes_through_vertices_and_tangent():
    scene = lattice_on_planes()
    for rays in (axis_rays(scene, per_axis=10), vertex_rays(scene), tangent_rays(scene)):
        for combo in COMBOS:
            combo = dict(combo, resolution="explicit", cells=11)
            acc, got, ref = assert_same_hits(scene, rays, "grid", **combo)
            assert acc.cells.tolist() == [11, 11, 11]
        assert np.any(ref.index >= 0)


def test_tangent_rays_hit_on_cell_planes():
    scene = lattice_on_planes()
    rays = tangent_rays(scene)
    ref = brute_force(scene, rays)
    assert np.mean(ref.index >= 0) > 0.5  # the tangent rays really touch spheres
    every_option(scene, rays)


def test_centres_on_cell_boundaries_other_resolutions():
    scene = lattice_on_planes()
    rays = random_rays(scene, 500, "volume", seed=4)
    for cells in ("11,11,11", "22,11,1", 2, 4):
        for ct, mb in itertools.product(("exact", "weak"), (False, True)):
            assert_same_hits(scene, rays, "grid", resolution="explicit", cells=cells, cell_test=ct, mailbox=mb)


def test_spheres_larger_than_a_cell():
    rng = np.random.default_rng(8)
    scene = user_scene(rng.uniform(0, 10, (30, 3)), rng.uniform(2.0, 5.0, 30))
    rays = make_rays(rng.uniform(-5, 15, (400, 3)), rng.normal(size=(400, 3)))
    for cells in (12, 30):
        for ct, mb in itertools.product(("exact", "weak"), (False, True)):
            acc, _, _ = assert_same_hits(scene, rays, "grid", resolution="explicit", cells=cells, cell_test=ct, mailbox=mb)
            assert acc.width.max() < scene.radii.min()


def test_one_cell_grid():
    scene = poisson_scene(n=300, c=10.0, seed=9)
    rays = random_rays(scene, 300, "volume", seed=9)
    for ct, mb in itertools.product(("exact", "weak"), (False, True)):
        acc, got, ref = assert_same_hits(scene, rays, "grid", resolution="explicit", cells=1, cell_test=ct, mailbox=mb)
        assert acc.cells.tolist() == [1, 1, 1]
        assert np.all(got.tests == scene.n) and np.all(got.steps == 1)  # the one list, every sphere


def test_spheres_outside_the_scenes_box():
    rng = np.random.default_rng(10)
    centres = rng.uniform(-20, 20, (60, 3))
    scene = user_scene(centres, 1.5, box=([-2, -2, -2], [2, 2, 2]))  # most centres lie outside the box
    rays = make_rays(rng.uniform(-25, 25, (500, 3)), rng.normal(size=(500, 3)))
    runs = every_option(scene, rays)
    acc = runs[0][0]
    assert np.all(acc.lo <= (centres - 1.5).min(axis=0)) and np.all(acc.hi >= (centres + 1.5).max(axis=0))
    assert np.any(runs[0][2].index >= 0)


def test_rays_that_never_enter_the_grid():
    scene = poisson_scene(n=200, c=10.0, seed=11)
    lo, hi = scene.bounds
    rng = np.random.default_rng(11)
    o = hi + rng.uniform(1, 50, (100, 3))
    d = rng.uniform(0.1, 1.0, (100, 3))  # pointing away in every coordinate
    par = make_rays(np.array([[lo[0] - 1, hi[1] + 1, 0.5 * (lo[2] + hi[2])]] * 2), [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    for rays in (make_rays(o, d), par):
        for combo in COMBOS:
            acc, got, _ = assert_same_hits(scene, rays, "grid", **combo)
            assert np.all(got.index == -1) and np.all(got.tests == 0) and np.all(got.steps == 0)


def test_rays_from_far_away_enter_and_agree():
    scene = poisson_scene(n=500, c=10.0, seed=12)
    rng = np.random.default_rng(12)
    target = scene.box_lo + (scene.box_hi - scene.box_lo) * rng.random((300, 3))
    o = scene.centre + 1e4 * rng.normal(size=(300, 3))
    every_option(scene, make_rays(o, target - o))


def test_empty_scene_and_one_sphere():
    empty = user_scene(np.zeros((0, 3)), np.zeros(0))
    rays = make_rays(np.random.default_rng(0).normal(size=(50, 3)), np.random.default_rng(1).normal(size=(50, 3)))
    for combo in COMBOS:
        acc, got, _ = assert_same_hits(empty, rays, "grid", **combo)
        assert np.all(got.index == -1) and np.all(got.tests == 0)
    one = user_scene([[0.5, -0.25, 2.0]], 1.25)
    rays = make_rays(np.random.default_rng(2).uniform(-4, 4, (300, 3)), np.random.default_rng(3).normal(size=(300, 3)))
    every_option(one, rays)
    surface = random_rays(one, 100, "surface", seed=4)
    got = build("grid", one).intersect(surface)
    assert np.all(got.index == -1) and np.all(got.tests == 0)  # leaving the only sphere: nothing to test


def test_negative_zero_directions_match_positive_zero():
    scene = lattice_on_planes()
    rays = vertex_rays(scene, 200, seed=5)
    plus = Rays(rays.origins, rays.directions + 0.0, rays.origin_sphere)
    for combo in COMBOS:
        acc = build("grid", scene, resolution="explicit", cells=11, cell_test=combo["cell_test"], mailbox=combo["mailbox"])
        a, b = acc.intersect(rays), acc.intersect(plus)
        assert np.array_equal(a.index, b.index) and np.array_equal(a.t, b.t)
        assert np.array_equal(a.tests, b.tests) and np.array_equal(a.steps, b.steps)


# -- the mailbox and the counters ----------------------------------------------------------------
def reference_traversal(acc, rays, t_best):
    """Cells each ray visits, one ray at a time (scalar 3DDDA with the grid's planes and tie rule),
    stopping where the true first hit lies inside the cell; returns a list of lists of flat cells."""
    N = acc.cells
    planes = [acc.planes[acc._poff(a):acc._poff(a) + N[a] + 1] for a in range(3)]
    out = []
    for i in range(len(rays)):
        o, d = rays.origins[i], rays.directions[i] + 0.0
        t0, t1, hit = clip(o[None], d[None], acc.lo, acc.hi)
        if not hit[0]:
            out.append([])
            continue
        p = o + t0[0] * d
        c = [min(max(int(math.floor((p[a] - acc.lo[a]) / acc.width[a])), 0), N[a] - 1) for a in range(3)]
        tm = [math.inf if d[a] == 0 else (planes[a][c[a] + (d[a] > 0)] - o[a]) / d[a] for a in range(3)]
        cells = []
        while True:
            cells.append((c[0] * N[1] + c[1]) * N[2] + c[2])
            a = 0 if (tm[0] <= tm[1] and tm[0] <= tm[2]) else (1 if tm[1] <= tm[2] else 2)
            if t_best[i] <= tm[a]:
                break
            c[a] += 1 if d[a] > 0 else -1
            if not 0 <= c[a] < N[a]:
                break
            tm[a] = (planes[a][c[a] + (d[a] > 0)] - o[a]) / d[a]
        out.append(cells)
    return out


@pytest.mark.parametrize("cell_test", ["exact", "weak"])
@pytest.mark.parametrize("scene_kind", ["poisson", "lattice"])
def test_counters_match_a_scalar_reference(cell_test, scene_kind):
    if scene_kind == "poisson":
        scene = poisson_scene(n=600, c=5.0, seed=13)
        rays = random_rays(scene, 400, "surface", seed=13)
        opts = dict(resolution="proportional", k=2.0)
    else:
        scene = lattice_on_planes()
        rays = vertex_rays(scene, 300, seed=13)
        opts = dict(resolution="explicit", cells=11)
    plain = build("grid", scene, cell_test=cell_test, mailbox=False, **opts)
    boxed = build("grid", scene, cell_test=cell_test, mailbox=True, **opts)
    a, b = plain.intersect(rays), boxed.intersect(rays)
    ref = brute_force(scene, rays)
    assert np.array_equal(a.index, ref.index) and np.array_equal(b.index, ref.index)
    assert np.array_equal(a.t, b.t)
    paths = reference_traversal(plain, rays, ref.t)
    offsets = plain.offsets.astype(np.int64)
    for i, cells in enumerate(paths):
        lists = [plain.lists[offsets[c]:offsets[c + 1]].astype(np.int64) for c in cells]
        allp = np.concatenate(lists) if lists else np.zeros(0, np.int64)
        allp = allp[allp != rays.origin_sphere[i]]
        assert a.steps[i] == len(cells) == b.steps[i]
        assert a.tests[i] == allp.size  # every sphere on every visited list
        assert b.tests[i] == np.unique(allp).size  # each sphere once
    assert np.all(b.tests <= a.tests) and b.tests.sum() < a.tests.sum()


@pytest.mark.parametrize("cell_test", ["exact", "weak"])
@pytest.mark.parametrize("scene_kind", ["poisson", "lattice"])
def test_counters_match_with_a_refilled_working_set(monkeypatch, cell_test, scene_kind):
    """The traversal steps a working set refilled from the block as rays retire: rays entering at
    later loop iterations must count their steps, mailbox and own sphere from their own first cell."""
    monkeypatch.setattr(grid_module, "WORKING_SET", 12)
    test_counters_match_a_scalar_reference(cell_test, scene_kind)


@pytest.mark.parametrize("model", ["volume", "surface"])
def test_refilled_working_set_agrees_with_naive(monkeypatch, model):
    scene = poisson_scene(n=1500, c=10.0, seed=17)
    rays = random_rays(scene, 700, model, seed=17)
    whole = {key: build("grid", scene, **combo).intersect(rays) for key, combo in enumerate(COMBOS)}
    monkeypatch.setattr(grid_module, "WORKING_SET", 20)
    for key, combo in enumerate(COMBOS):
        _, got, _ = assert_same_hits(scene, rays, "grid", **combo)
        for field in ("t", "index", "tests", "steps"):  # the working set changes no answer, no counter
            assert np.array_equal(getattr(got, field), getattr(whole[key], field)), (combo, field)


def test_mailbox_keeps_hits_found_beyond_the_cell():
    """A big sphere listed in many cells, hit far beyond the first cell that lists it, must still be
    the answer with the mailbox on (its hit distance is kept, not re-tested and not lost)."""
    scene = user_scene([[5.0, 5.0, 5.0], [9.5, 5.0, 5.0]], [4.0, 0.4])
    o = np.array([[0.2, 5.0, 8.9], [0.2, 5.0, 5.0], [0.0, 1.2, 5.0]])
    d = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.05, 0.0]])
    rays = make_rays(o, d)
    for ct in ("exact", "weak"):
        acc, got, ref = assert_same_hits(scene, rays, "grid", resolution="explicit", cells=10, cell_test=ct, mailbox=True)
        assert np.all(got.tests <= 2)


# -- the structure --------------------------------------------------------------------------------
def test_lists_hold_exactly_the_spheres_meeting_each_cell():
    scene = poisson_scene(n=400, c=10.0, seed=14)
    for ct in ("exact", "weak"):
        acc = build("grid", scene, resolution="explicit", cells=7, cell_test=ct)
        N, off = acc.cells, acc.offsets.astype(np.int64)
        for flat in range(int(np.prod(N))):
            i, j, k = flat // (N[1] * N[2]), (flat // N[2]) % N[1], flat % N[2]
            lo = np.array([acc.planes[acc._poff(a) + v] for a, v in enumerate((i, j, k))])
            hi = np.array([acc.planes[acc._poff(a) + v + 1] for a, v in enumerate((i, j, k))])
            c, r = scene.centres, scene.radii
            if ct == "exact":
                g = np.maximum(np.maximum(lo - c, c - hi), 0.0)
                near = np.sum(g * g, axis=1)
                must, may = near < (r * 0.999999) ** 2, near <= (r + 1e-6) ** 2
            else:
                must = np.all((c - r[:, None] * 0.999999 < hi) & (c + r[:, None] * 0.999999 > lo), axis=1)
                may = np.all((c - r[:, None] - 1e-6 <= hi) & (c + r[:, None] + 1e-6 >= lo), axis=1)
            on = np.zeros(scene.n, bool)
            on[acc.lists[off[flat]:off[flat + 1]].astype(np.int64)] = True
            assert np.all(on[must]) and not np.any(on & ~may), (ct, flat)
            assert np.all(np.diff(acc.lists[off[flat]:off[flat + 1]].astype(np.int64)) > 0)  # index order


def test_statistics_and_memory():
    scene = poisson_scene(n=70000, c=5.0, seed=15)
    acc = build("grid", scene, cell_test="weak", mailbox=True)
    h = acc.cell_histogram()
    assert h.sum() == np.prod(acc.cells)
    assert int(np.dot(np.arange(h.size), h)) == acc.lists.size
    assert acc.lists.dtype == np.int32 and acc.offsets.dtype == np.int32
    assert acc.memory_bytes == sum(a.nbytes for a in acc._structure_arrays())
    info = acc.info()
    assert info["cells"] == [32, 32, 32] and info["entries"] == acc.lists.size
    small = build("grid", poisson_scene(n=3000, c=5.0, seed=15), mailbox=False)
    assert small.lists.dtype == np.uint16


def test_memory_and_lists_grow_about_linearly():
    sizes, mem = [4000, 32000], []
    for n in sizes:
        acc = build("grid", poisson_scene(n=n, c=5.0, seed=16), resolution="proportional")
        mem.append(acc.memory_bytes)
    slope = math.log(mem[1] / mem[0]) / math.log(sizes[1] / sizes[0])
    assert 0.85 < slope < 1.15, slope


def test_bad_options_raise():
    scene = poisson_scene(n=100, c=5.0, seed=0)
    with pytest.raises(ValueError, match="resolution"):
        build("grid", scene, resolution="cubic")
    with pytest.raises(ValueError, match="cells"):
        build("grid", scene, resolution="explicit")
    with pytest.raises(ValueError, match="cells"):
        build("grid", scene, cells=4)
    with pytest.raises(ValueError, match="cells"):
        build("grid", scene, resolution="explicit", cells="4,x,4")
    with pytest.raises(ValueError, match="cells"):
        build("grid", scene, resolution="explicit", cells="4,0,4")
    with pytest.raises(ValueError, match="k"):
        build("grid", scene, resolution="proportional", k=0.0)
    with pytest.raises(ValueError, match="cell_test"):
        build("grid", scene, cell_test="loose")


# -- the slab clip ----------------------------------------------------------------------------------
def test_slab_clip_is_robust_for_parallel_rays_and_faces():
    lo, hi = np.zeros(3), np.ones(3)
    o = np.array([[0.0, 0.5, 0.5], [-1.0, 1.0, 0.5], [-1.0, 1.0 + 1e-12, 0.5], [0.5, 0.5, 0.5], [2.0, 0.5, 0.5],
                  [1.0, 1.0, 1.0]])
    d = np.array([[1.0, -0.0, 0.0], [1.0, 0.0, -0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0],
                  [1.0, 0.0, 0.0]])
    t0, t1, hit = clip(o, d, lo, hi)
    assert hit.tolist() == [True, True, False, True, False, True]
    assert t0[0] == 0 and t1[0] >= 1 and t0[1] == 1 and t1[1] >= 2 and t1[3] >= 0.5 and t0[5] == 0
    assert np.all(np.isfinite(t0[hit])) and not np.any(np.isnan(t1))
