"""The octree (Glassner 1984; Revelles et al. 2000 traversal): the brute force's first hits for every
option, on random scenes and on the hard cases of node boundaries; the build's limits; the counters
against a literal one-ray-at-a-time recursive Revelles traversal; the worst case of section 2."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agreement import assert_same_hits, axis_rays, brute_force, lattice_scene
from raycomplex_addon.core import Rays, build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.model.worst_case_scenes import packed_scene

COMBOS = [dict(cell_test=ct, mailbox=mb, leaf_size=ls, max_depth=md)
          for ct, mb, (ls, md) in itertools.product(("exact", "weak"), (False, True),
                                                     ((0, 4), (1, 12), (4, 12), (1000, 12), (2, 0)))]


def every_option(scene, rays, **extra):
    """assert_same_hits for every criterion / mailbox / leaf size / depth combination; the runs."""
    return [assert_same_hits(scene, rays, "octree", **{**combo, **extra}) for combo in COMBOS]


def rays_with_negative_zeros(origins, directions):
    """Rays built directly (make_rays turns -0.0 into +0.0): zero components keep their sign."""
    o = np.asarray(origins, float).reshape(-1, 3)
    d = np.asarray(directions, float).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1)[:, None]
    d[d == 0] = -0.0
    return Rays(np.ascontiguousarray(o), np.ascontiguousarray(d), np.full(len(o), -1, np.int64), "given")


# -- agreement with the brute force -----------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 60), seed=st.integers(0, 10**6), big=st.booleans(),
       model=st.sampled_from(["volume", "surface", "boundary", "eye"]),
       combo=st.sampled_from(COMBOS))
def test_random_scenes_agree_with_naive(n, seed, big, model, combo):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-5, 5, (n, 3))
    radii = rng.uniform(0.2, 3.0 if big else 1.0, n)
    scene = user_scene(centres, radii)
    rays = random_rays(scene, 150, model, seed=seed)
    assert_same_hits(scene, rays, "octree", **combo)


@pytest.mark.parametrize("c", [0.5, 5.0, 50.0])
def test_poisson_scenes_agree_with_naive(c):
    scene = poisson_scene(n=1500, c=c, seed=4)
    for model in ("volume", "surface", "eye"):
        rays = random_rays(scene, 800, model, seed=5)
        for combo in (dict(), dict(mailbox=True, cell_test="weak"), dict(leaf_size=1), dict(leaf_size=2, max_growth=np.inf, max_depth=6)):
            assert_same_hits(scene, rays, "octree", **combo)


def test_float32_kernel_agrees_with_float32_naive():
    scene = poisson_scene(n=800, c=10.0, seed=6)
    assert_same_hits(scene, random_rays(scene, 600, "volume", seed=6), "octree", dtype="float32", rtol=1e-5)


def test_axis_parallel_rays_on_a_lattice():
    scene = lattice_scene(4, 3.0, 1.0)  # centres and tangent planes on node planes
    rays = axis_rays(scene, per_axis=10, seed=1)
    every_option(scene, rays)


def test_negative_zero_direction_components():
    scene = lattice_scene(4, 3.0, 1.0)
    rng = np.random.default_rng(2)
    o, d = [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            dirs = np.zeros((12, 3))
            dirs[:, axis] = sign
            start = scene.centres[rng.integers(0, scene.n, 12)] + rng.choice([0.0, 0.5, 1.0, -1.0], (12, 3))
            start[:, axis] = -5.0 if sign > 0 else 14.0
            o.append(start), d.append(dirs)
    # diagonal rays in a coordinate plane: one -0.0 component
    dirs = np.array([[1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [1.0, 0.0, -1.0]] * 3)
    o.append(np.repeat(scene.centres[[0, 21, 42]], 4, axis=0) - 4.0 * dirs), d.append(dirs)
    rays = rays_with_negative_zeros(np.concatenate(o), np.concatenate(d))
    assert np.any(np.signbit(rays.directions) & (rays.directions == 0))
    for _, got, ref in every_option(scene, rays):
        assert np.array_equal(got.index, ref.index)
    # and the same rays with +0.0 give the same answers
    plus = make_rays(rays.origins, rays.directions)
    a = build("octree", scene).intersect(rays)
    b = build("octree", scene).intersect(plus)
    assert np.array_equal(a.index, b.index) and np.array_equal(a.t, b.t)


def _planes(acc, level):
    """The plane coordinates of depth ``level`` per axis, as the octree computes them."""
    idx = np.arange(2**level + 1)
    return [acc.plane(np.stack([idx] * 3, axis=1), level)[:, a] for a in range(3)]


def test_rays_along_mid_planes_and_through_vertices():
    scene = poisson_scene(n=400, c=20.0, seed=7)
    acc = build("octree", scene, leaf_size=2)
    assert acc.tree_depth >= 2
    rng = np.random.default_rng(8)
    o, d = [], []
    for level in (1, 2, 3):
        px, py, pz = _planes(acc, level)
        for _ in range(30):
            # a vertex of depth `level`, and a ray through it from inside or outside the root
            v = np.array([rng.choice(px), rng.choice(py), rng.choice(pz)])
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            o.append(v - rng.choice([0.0, 3.0, 60.0]) * u), d.append(u)
            # a ray lying in a mid-plane (origin on it, direction in it)
            a = rng.integers(3)
            w = rng.normal(size=3)
            w[a] = 0.0
            p = scene.box_lo + rng.random(3) * (scene.box_hi - scene.box_lo)
            p[a] = (px, py, pz)[a][rng.integers(1, 2**level)]
            o.append(p), d.append(w)
            # an axis-parallel ray along an edge (two coordinates on planes)
            e = p.copy()
            b = (a + 1) % 3
            e[b] = (px, py, pz)[b][rng.integers(0, 2**level + 1)]
            f = np.zeros(3)
            f[3 - a - b] = rng.choice([-1.0, 1.0])
            o.append(e), d.append(f)
    rays = make_rays(np.array(o), np.array(d))
    every_option(scene, rays)


def test_sphere_centres_on_node_boundaries():
    # corners fix the box (and so the root); then spheres exactly on the planes of depths 1 to 3
    corners = np.array(list(itertools.product([0.0, 16.0], repeat=3)))
    base = user_scene(corners, 1.0)
    acc = build("octree", base)
    rng = np.random.default_rng(9)
    pts = []
    for level in (1, 2, 3):
        px, py, pz = _planes(acc, level)
        for _ in range(25):
            pts.append([rng.choice(px[1:-1]), rng.choice(py[1:-1]), rng.uniform(1, 15)])
            pts.append([rng.choice(px), rng.choice(py), rng.choice(pz)])  # on a vertex
    centres = np.concatenate([corners, np.clip(np.array(pts), 0.0, 16.0)])
    scene = user_scene(centres, 1.0)
    built = build("octree", scene)
    assert np.array_equal(built.root_lo, acc.root_lo) and np.array_equal(built.root_hi, acc.root_hi)
    rays = random_rays(scene, 400, "volume", seed=9)
    grazing = make_rays(centres[8:40] + np.array([1.0, -3.0, 0.0]), np.tile([0.0, 1.0, 0.0], (32, 1)))
    every_option(scene, rays)
    every_option(scene, grazing)


def test_spheres_larger_than_a_cell():
    rng = np.random.default_rng(10)
    centres = rng.uniform(0, 20, (200, 3))
    radii = np.where(rng.random(200) < 0.05, 6.0, 0.3)
    scene = user_scene(centres, radii)
    rays = random_rays(scene, 500, "volume", seed=10)
    runs = every_option(scene, rays)
    acc = runs[2][0]  # leaf size 1: the big spheres sit on many leaves
    assert acc.structure_stats()["leaves"] > 50


def test_one_leaf_and_depth_zero_test_every_sphere():
    scene = poisson_scene(n=300, c=10.0, seed=11)
    rays = random_rays(scene, 300, "volume", seed=11)
    for opts in (dict(leaf_size=10**6), dict(max_depth=0)):
        acc, got, ref = assert_same_hits(scene, rays, "octree", **opts)
        assert acc.structure_stats()["nodes"] == 1
        entered = got.steps > 0
        assert np.all(got.tests[entered] == scene.n) and np.all(got.steps[entered] == 1)


def test_spheres_outside_the_user_box_are_inside_the_root():
    rng = np.random.default_rng(12)
    centres = rng.uniform(-10, 10, (120, 3))
    scene = user_scene(centres, rng.uniform(0.3, 2.0, 120), box=([-2.0, -2.0, -2.0], [2.0, 2.0, 2.0]))
    acc = build("octree", scene)
    assert np.all(acc.root_lo <= (scene.centres - scene.radii[:, None]).min(axis=0))
    assert np.all(acc.root_hi >= (scene.centres + scene.radii[:, None]).max(axis=0))
    rays = make_rays(rng.uniform(-12, 12, (400, 3)), rng.normal(size=(400, 3)))
    every_option(scene, rays)


def test_rays_that_never_enter_the_root():
    scene = poisson_scene(n=200, c=5.0, seed=13)
    lo, hi = scene.bounds
    rng = np.random.default_rng(13)
    d = rng.normal(size=(100, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    o = (lo + hi) / 2 + d * 3.0 * np.max(hi - lo)  # far outside, pointing away
    rays = make_rays(o, d)
    for acc, got, _ in every_option(scene, rays):
        assert np.all(got.index == -1) and np.all(got.tests == 0) and np.all(got.steps == 0)


def test_rays_from_surfaces_and_from_inside_spheres():
    scene = poisson_scene(n=500, c=30.0, seed=14)
    every_option(scene, random_rays(scene, 300, "surface", seed=14))
    inside = scene.centres[:200] + 0.5 * scene.radii[:200, None] * np.random.default_rng(14).normal(size=(200, 3)) / 3
    every_option(scene, make_rays(inside, np.random.default_rng(15).normal(size=(200, 3))))


def test_empty_scene_and_one_sphere():
    empty = user_scene(np.zeros((0, 3)), np.zeros(0))
    rays = make_rays(np.zeros((5, 3)), np.eye(3)[[0, 1, 2, 0, 1]])
    hits = build("octree", empty).intersect(rays)
    assert np.all(hits.index == -1) and np.all(np.isinf(hits.t)) and np.all(hits.tests == 0)
    one = user_scene([[1.0, 2.0, 3.0]], 0.5)
    rays = random_rays(one, 200, "volume", seed=16)
    toward = make_rays(np.zeros((3, 3)), [[1.0, 2.0, 3.0]] * 3)
    for r in (rays, toward):
        every_option(one, r)
    assert np.all(build("octree", one).intersect(toward).index == 0)


def test_duplicate_centres_stop_at_the_depth_limit():
    rng = np.random.default_rng(17)
    dup = np.repeat(rng.uniform(0, 10, (3, 3)), 20, axis=0)  # 20 copies each, leaf size 4
    centres = np.concatenate([dup, rng.uniform(0, 10, (40, 3))])
    scene = user_scene(centres, np.r_[np.full(60, 0.01), np.full(40, 0.4)])
    for md in (3, 9):
        acc = build("octree", scene, leaf_size=4, max_depth=md)
        assert acc.tree_depth == md  # only the depth limit stops the copies
        assert acc.structure_stats()["leaf_occupancy_max"] >= 20
    rays = random_rays(scene, 300, "volume", seed=17)
    every_option(scene, rays)
    # ties between duplicates: the lowest index wins, as in the brute force
    _, got, ref = assert_same_hits(scene, make_rays(dup[::20] - [5.0, 0, 0], [[1.0, 0, 0]] * 3), "octree")
    assert np.all(got.index % 20 == 0) and np.all(got.index < 60)


# -- structure ------------------------------------------------------------------------------------------
def test_leaves_respect_the_leaf_size_unless_a_limit_stops_them():
    scene = poisson_scene(n=3000, c=5.0, seed=18)
    acc = build("octree", scene, leaf_size=5, max_growth=np.inf)
    leaf = acc.first_child < 0
    occ = np.diff(acc.offsets)[leaf]
    at_limit = acc.depth[leaf] == acc.options["max_depth"]
    assert np.all((occ <= 5) | at_limit)
    st_ = acc.structure_stats()
    assert sum(st_["depth_histogram"]) == st_["leaves"] == leaf.sum()
    assert st_["internal"] * 8 + 1 == st_["nodes"]  # every split makes 8 children
    # every (leaf, sphere) pair on a list meets the leaf; every sphere meeting a leaf is listed
    lo = acc.plane(acc_coords(acc), acc.depth.astype(int))
    hi = acc.plane(acc_coords(acc) + 1, acc.depth.astype(int))
    for node in np.flatnonzero(leaf)[::37]:
        dist2 = np.sum(np.maximum(np.maximum(lo[node] - scene.centres, scene.centres - hi[node]), 0) ** 2, axis=1)
        meets = np.flatnonzero(dist2 <= scene.radii**2)
        listed = acc.spheres[acc.offsets[node]:acc.offsets[node + 1]]
        assert set(meets) <= set(listed.tolist())
        assert np.all(dist2[listed] <= (scene.radii[listed] + 2 * acc.margin) ** 2)


def acc_coords(acc):
    """Integer coordinates of every node, rebuilt from the children links (the root is (0, 0, 0))."""
    ijk = np.zeros((acc.first_child.size, 3), np.int64)
    for node in range(acc.first_child.size):
        fc = acc.first_child[node]
        if fc >= 0:
            for j in range(8):
                ijk[fc + j] = 2 * ijk[node] + [(j >> a) & 1 for a in range(3)]
    return ijk


def test_growth_guard_keeps_packed_scenes_small():
    scene = packed_scene(400, seed=1)
    acc = build("octree", scene)
    assert acc.structure_stats()["refs_per_sphere"] < 40
    free = build("octree", scene, max_growth=np.inf, max_depth=4)
    assert free.structure_stats()["references"] > acc.structure_stats()["references"]


def test_memory_counts_the_arrays_with_narrow_integers():
    scene = poisson_scene(n=2000, c=5.0, seed=19)
    acc = build("octree", scene)
    assert acc.memory_bytes == sum(a.nbytes for a in acc._structure_arrays())
    assert acc.spheres.dtype == np.int32 and acc.first_child.dtype == np.int32 and acc.offsets.dtype == np.int32
    assert acc.info()["structure"]["memory_bytes"] == acc.memory_bytes


@pytest.mark.parametrize("bad", [dict(leaf_size=-1), dict(max_depth=-1), dict(max_depth=99), dict(cell_test="loose"),
                                 dict(max_growth=0.0), dict(max_growth=float("nan")), dict(in_flight=1),
                                 dict(mailbox="maybe"), dict(leaf_size=2.5)])
def test_bad_options_raise(bad):
    scene = poisson_scene(n=10, c=5.0, seed=0)
    with pytest.raises(ValueError, match=list(bad)[0]):
        build("octree", scene, **bad)


# -- counters ---------------------------------------------------------------------------------------------
def revelles(acc, o, d, leaves=None):
    """A literal one-ray recursive Revelles et al. (2000) traversal: proc_subtree with first_node
    (Table 1, X and Z bits as corrected) and new_node (Table 2), mirrored by a, and the stop rule.
    Returns (best index, N_I, leaf steps, internal steps); appends the leaves visited to ``leaves``."""
    sc = acc.scene
    a = sum(1 << k for k in range(3) if d[k] < 0)
    lo, hi = acc.root_lo, acc.root_hi
    with np.errstate(divide="ignore", invalid="ignore"):
        near = np.where(d < 0, hi, lo)
        far = np.where(d < 0, lo, hi)
        t0 = np.where(d != 0, (near - o) / d, np.where((o >= lo) & (o <= hi), -np.inf, np.inf))
        t1 = np.where(d != 0, (far - o) / d, np.where((o >= lo) & (o <= hi), np.inf, -np.inf))
    state = dict(best_t=np.inf, best_i=-1, tests=0, leaf=0, internal=0, stop=False)
    if max(t0) > min(t1) or min(t1) < 0:
        return -1, 0, 0, 0

    def mid_param(node_ijk, level, k):
        m = acc.plane(np.full(3, 2 * node_ijk + 1), level + 1)[k]
        if d[k] == 0:
            return -np.inf if o[k] > m else np.inf
        return (m - o[k]) / d[k]

    def first_node(t0, tm):
        enter = int(np.argmax(t0))  # the entry plane
        j = 0
        for k in range(3):
            if k != enter and tm[k] < t0[enter]:
                j |= 1 << k
        return j

    def proc(node, level, ijk, t0, t1):
        if state["stop"] or min(t1) < 0:
            return
        fc = acc.first_child[node]
        if fc < 0:
            state["leaf"] += 1
            if leaves is not None:
                leaves.append(node)
            for s in acc.spheres[acc.offsets[node]:acc.offsets[node + 1]]:
                state["tests"] += 1
                f = o - sc.centres[s]
                b = -f @ d
                disc = sc.radii[s] ** 2 - np.sum((f + b * d) ** 2)
                if disc >= 0:
                    for t in sorted([b - np.sqrt(disc), b + np.sqrt(disc)]):
                        if t >= 0 and (t < state["best_t"] or (t == state["best_t"] and s < state["best_i"])):
                            state["best_t"], state["best_i"] = t, int(s)
                            break
            if state["best_t"] <= min(t1):
                state["stop"] = True
            return
        state["internal"] += 1
        tm = np.array([mid_param(ijk[k], level, k) for k in range(3)])
        j = first_node(t0, tm)
        while j < 8 and not state["stop"]:
            bits = [(j >> k) & 1 for k in range(3)]
            c0 = np.array([tm[k] if bits[k] else t0[k] for k in range(3)])
            c1 = np.array([t1[k] if bits[k] else tm[k] for k in range(3)])
            actual = j ^ a
            child_ijk = 2 * np.asarray(ijk) + [(actual >> k) & 1 for k in range(3)]
            proc(fc + actual, level + 1, child_ijk, c0, c1)
            exit_axis = int(np.argmin(c1))  # new_node: the exit plane of the child
            j = 8 if bits[exit_axis] else j | (1 << exit_axis)

    proc(0, 0, np.zeros(3, np.int64), t0, t1)
    return state["best_i"], state["tests"], state["leaf"], state["internal"]


@pytest.mark.parametrize("model", ["volume", "boundary", "eye"])
def test_counters_match_a_literal_recursive_revelles_traversal(model):
    scene = poisson_scene(n=700, c=10.0, seed=20)
    acc = build("octree", scene, leaf_size=3)
    # (an eye off the node planes: on them the literal traversal also visits zero-length cells at
    # t = 0, which this implementation skips; both give the same hits)
    rays = random_rays(scene, 120, model, seed=20, eye=scene.centre + [0.123, -0.456, 0.789])
    hits, stats = acc.intersect_stats(rays)
    assert np.array_equal(hits.steps, stats["leaf_steps"] + stats["internal_steps"])
    for i in range(len(rays)):
        idx, ni, leaf, internal = revelles(acc, rays.origins[i], rays.directions[i])
        assert (idx, ni, leaf, internal) == (hits.index[i], hits.tests[i], stats["leaf_steps"][i],
                                             stats["internal_steps"][i]), i


def test_mailbox_never_changes_a_hit_and_lowers_n_i():
    scene = poisson_scene(n=1500, c=40.0, seed=21)
    rays = random_rays(scene, 800, "volume", seed=21)
    for ct in ("exact", "weak"):
        plain = build("octree", scene, cell_test=ct, leaf_size=2).intersect(rays)
        boxed = build("octree", scene, cell_test=ct, leaf_size=2, mailbox=True).intersect(rays)
        assert np.array_equal(plain.index, boxed.index) and np.array_equal(plain.t, boxed.t)
        assert np.array_equal(plain.steps, boxed.steps)
        assert np.all(boxed.tests <= plain.tests) and boxed.tests.sum() < plain.tests.sum()


def test_mailbox_tests_each_sphere_at_most_once():
    scene = poisson_scene(n=300, c=40.0, seed=22)
    acc = build("octree", scene, leaf_size=1, mailbox=True)
    rays = random_rays(scene, 60, "volume", seed=22)
    hits = acc.intersect(rays)
    ref = build("octree", scene, leaf_size=1, mailbox=False)
    for i in range(len(rays)):
        # the distinct spheres on the leaves the ray visits (the reference walk, without the mailbox)
        visited = _visited_spheres(ref, rays.origins[i], rays.directions[i])
        assert hits.tests[i] == len(visited), i


def _visited_spheres(acc, o, d):
    """Distinct spheres on the leaves a literal Revelles walk visits before it stops."""
    leaves = []
    revelles(acc, o, d, leaves)
    return {int(s) for node in leaves for s in acc.spheres[acc.offsets[node]:acc.offsets[node + 1]]}


# -- the worst case of section 2 ----------------------------------------------------------------------------
def test_worst_case_n_i_grows_linearly():
    means = []
    for n in (100, 200, 400, 800):
        scene = packed_scene(n, seed=3)
        rays = random_rays(scene, 300, "volume", seed=3)
        _, got, _ = assert_same_hits(scene, rays, "octree")
        means.append(got.tests.mean())
    ratios = np.array(means[1:]) / np.array(means[:-1])
    assert np.all(ratios > 1.7), means  # doubling n about doubles N_I
    flat = []
    for n in (1000, 4000):
        scene = poisson_scene(n=n, c=5.0, seed=3)
        flat.append(build("octree", scene).intersect(random_rays(scene, 2000, "volume", seed=3)).tests.mean())
    assert flat[1] < 1.5 * flat[0], flat
