"""The 2D complementer plane (section 4.7) against the brute force, on random and degenerate inputs;
its storage against a direct count; its decision depth against log n."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from raycomplex_addon.core.worstcase.flatland import ComplementerPlane, event_angles
from raycomplex_addon.core.worstcase.flatscene import brute_force, flat_rays, flat_scene, object_hits
from raycomplex_addon.core.worstcase.scenes2d import (cluster_scene, random_discs, random_flat_rays, random_segments,
                                                      ring_scene, row_scene)


def assert_agrees(scene, o, d, cp=None):
    cp = cp or ComplementerPlane(scene)
    rays = flat_rays(o, d)
    t, i, depth = cp.query(rays)
    bt, bi = brute_force(scene, rays)
    bad = np.flatnonzero((i != bi) | ~((t == bt) | (np.isinf(t) & np.isinf(bt))))
    assert bad.size == 0, (f"{bad.size} of {len(rays)} rays disagree; first: o={rays.origins[bad[0]].tolist()} "
                           f"d={rays.directions[bad[0]].tolist()} got {i[bad[0]]} t={t[bad[0]]!r}, "
                           f"brute force {bi[bad[0]]} t={bt[bad[0]]!r}")
    return cp, i, depth


def star_scene():
    """Segments sharing the endpoint (0, 0), a segment ending on nothing, discs tangent to segments."""
    segs = np.array([[[0, 0], [3, 0]], [[0, 0], [0, 3]], [[0, 0], [-2, 2]], [[0, 0], [-3, -1]], [[5, 0], [5, 4]]], float)
    return flat_scene(np.array([[1.5, 1.0], [1.0, -1.0], [6.0, 2.0]]), 1.0, segs)


@pytest.mark.parametrize("make", [lambda: random_discs(24, 10, seed=1), lambda: random_discs(30, 35, seed=2),
                                  lambda: random_segments(16, seed=3), lambda: ring_scene(12),
                                  lambda: cluster_scene(30, seed=4), star_scene])
def test_random_rays_agree_with_brute_force(make):
    scene = make()
    o, d = random_flat_rays(scene, 30000, seed=5)
    _, i, _ = assert_agrees(scene, o, d)
    assert 0.05 < np.mean(i >= 0) < 1.0  # the rays are not all misses


@settings(max_examples=15, deadline=None)
@given(n=st.integers(1, 10), c=st.floats(1.0, 40.0), seed=st.integers(0, 10**6))
def test_property_random_discs(n, c, seed):
    scene = random_discs(n, c, seed=seed)
    o, d = random_flat_rays(scene, 2000, seed=seed)
    assert_agrees(scene, o, d)


def test_row_of_touching_discs_tangent_and_axis_rays():
    """Collinear touching discs: rays along the shared tangent lines (grazing all of them), along the
    axis (through every touching point), vertical through touching points, at every event angle
    from points of the axis (origins on boundaries and at touching points)."""
    scene = row_scene(8)
    o, d = [], []
    for y in (1.0, -1.0, 0.0, 0.5):
        for x0 in (-3.0, 0.0, 1.0, 2.0, 5.0, 20.0):
            for dx in (1.0, -1.0):
                o.append((x0, y)), d.append((dx, 0.0))
    for x in np.arange(-1, 16, 1.0):
        for y0 in (-3.0, 3.0, 0.0, 1.0, -1.0):
            for dy in (1.0, -1.0):
                o.append((x, y0)), d.append((0.0, dy))
    cp = ComplementerPlane(scene)
    for th in cp.events:
        for x0 in np.arange(-2, 16, 0.5):
            o.append((x0, 0.0)), d.append((math.cos(th), math.sin(th)))
    _, i, _ = assert_agrees(scene, np.array(o), np.array(d), cp)
    assert np.mean(i >= 0) > 0.8


def test_shared_endpoints_and_tangent_discs():
    """Rays from (and through) the star's shared endpoint, endpoints and tangent points, in event
    directions, random directions and the 8 axis/diagonal directions."""
    scene = star_scene()
    cp = ComplementerPlane(scene)
    rng = np.random.default_rng(0)
    pts = np.concatenate([np.array([[0, 0], [3, 0], [0, 3], [1.5, 0], [1, 0], [5, 2], [5, 0], [5, 4], [6, 1]], float),
                          rng.random((10, 2)) * 8 - 2])
    ang = np.concatenate([cp.events, rng.random(20) * 2 * np.pi, np.arange(8) * np.pi / 4])
    O = np.repeat(pts, ang.size, axis=0)
    D = np.tile(np.stack([np.cos(ang), np.sin(ang)], 1), (pts.shape[0], 1))
    assert_agrees(scene, O, D, cp)
    assert_agrees(scene, O - 2.5 * D, D, cp)  # from behind, through those points


def test_directions_exactly_at_event_angles_through_tangent_points():
    scene = random_discs(30, 30, seed=4)
    cp = ComplementerPlane(scene)
    rng = np.random.default_rng(1)
    th = cp.events
    D = np.stack([np.cos(th), np.sin(th)], 1)
    i = rng.integers(0, scene.n, th.size)
    perp = np.stack([-D[:, 1], D[:, 0]], 1) * rng.choice([-1.0, 1.0], th.size)[:, None]
    tangent = scene.centres[i] + perp * scene.radii[i][:, None]
    assert_agrees(scene, tangent - 5 * D, D, cp)  # grazing at the tangent point
    assert_agrees(scene, tangent, D, cp)  # starting at the tangent point
    o, _ = random_flat_rays(scene, th.size, seed=2)
    assert_agrees(scene, o, D, cp)  # random origins, event directions


def test_origins_inside_and_on_boundaries():
    scene = random_discs(20, 20, seed=6)
    rng = np.random.default_rng(3)
    i = rng.integers(0, scene.n, 3000)
    a = rng.random(3000) * 2 * np.pi
    d = np.stack([np.cos(a), np.sin(a)], 1)
    cp, got, _ = assert_agrees(scene, scene.centres[i], d)  # inside: the exit point of that disc
    assert np.array_equal(got, i)
    b = rng.random(3000) * 2 * np.pi
    on = scene.centres[i] + scene.radii[i][:, None] * np.stack([np.cos(b), np.sin(b)], 1)
    assert_agrees(scene, on, d, cp)


def test_segments_collinear_with_rays():
    segs = np.array([[[0, 0], [1, 0]], [[2, 0], [3, 0]], [[3, 0], [4, 0]], [[0, 1], [4, 1]]], float)
    scene = flat_scene(segments=segs)
    o = np.array([[-1, 0], [0.5, 0], [2, 0], [3, 0], [5, 0], [-1, 1], [2, 1], [1.5, 0]], float)
    for d in ([1.0, 0.0], [-1.0, 0.0]):
        _, i, _ = assert_agrees(scene, o, np.tile(d, (o.shape[0], 1)))
    t, _, _ = object_hits(scene, np.array([[0.5, 0.0]]), np.array([[1.0, 0.0]]), np.array([0]))
    assert t[0] == 0.0  # starting on a segment: hit at t = 0


def test_storage_matches_direct_count_on_tiny_inputs():
    """Every territory's list equals the objects whose projection covers the territory's middle,
    ordered by their distance along the direction (computed by a ray from far behind)."""
    for scene in (random_discs(5, 20, seed=8), star_scene(), row_scene(4)):
        cp = ComplementerPlane(scene)
        assert cp.tokens.shape == (cp.E, cp.B) and cp.storage()["territories"] == cp.E * (cp.B + 1)
        total = 0
        for k, th in enumerate(cp.samples):
            d = np.array([math.cos(th), math.sin(th)])
            p = np.array([-d[1], d[0]])
            vals = np.sort(cp.X @ p + cp.rho)
            assert np.array_equal(cp.X[cp.tokens[k].astype(int)] @ p + cp.rho[cp.tokens[k].astype(int)], vals)
            for t in range(cp.B + 1):
                if t in (0, cp.B):
                    assert cp.territory_list(k, t).size == 0
                    continue
                s = 0.5 * (vals[t - 1] + vals[t])
                if vals[t] - vals[t - 1] < 1e-9:  # direct count ill-defined below rounding
                    total += cp.territory_list(k, t).size
                    continue
                origin = s * p - 1e3 * d
                ids = np.arange(scene.n)
                tt, near, _ = object_hits(scene, np.tile(origin, (scene.n, 1)), np.tile(d, (scene.n, 1)), ids)
                covers = ids[np.isfinite(tt)]
                expect = covers[np.argsort(near[covers], kind="stable")]
                assert np.array_equal(cp.territory_list(k, t), expect), (k, t)
                total += expect.size
        assert total == cp.entries.size
        assert cp.memory_bytes == sum(a.nbytes for a in cp.arrays().values())


def test_event_angles_are_where_breakpoints_coincide():
    scene = random_discs(6, 20, seed=9)
    cp = ComplementerPlane(scene)
    assert cp.E == 6 * 15  # equal radii: 6 distinct tangent directions per pair (outer tangents parallel)
    for th in cp.events:
        p = np.array([-math.sin(th), math.cos(th)])
        v = np.sort(cp.X @ p + cp.rho)
        assert np.min(np.diff(v)) < 1e-9
    rng = np.random.default_rng(0)
    nxt = np.append(cp.events[1:], cp.events[0] + 2 * np.pi)
    for k in range(cp.E):  # the order is constant inside an interval
        th = cp.events[k] + (nxt[k] - cp.events[k]) * rng.uniform(0.01, 0.99)
        p = np.array([-math.sin(th), math.cos(th)])
        assert np.array_equal(np.argsort(cp.X @ p + cp.rho, kind="stable"), cp.tokens[k])
    mixed = random_discs(4, 20, seed=1)
    r2 = flat_scene(mixed.centres, [1.0, 1.5, 0.5, 2.0 / 3.0], validate=False)
    X = np.repeat(r2.centres, 2, axis=0)
    rho = np.ravel(np.stack([-r2.radii, r2.radii], 1))
    assert event_angles(X, rho, np.repeat(np.arange(4), 2)).size == 8 * 6  # 4 tangents x 2 orientations


def test_query_depth_is_logarithmic():
    """Comparisons per query (direction + territory + list searches) on random rays: bounded by the
    binary-search depths plus the constant guard, and growing by an additive amount per doubling."""
    means = []
    for n in (8, 16, 32, 64):
        scene = random_discs(n, 10, seed=n)
        cp = ComplementerPlane(scene)
        o, d = random_flat_rays(scene, 5000, seed=1)
        _, _, depth = cp.query(flat_rays(o, d))
        lists = np.diff(cp.offsets.astype(np.int64), axis=1).max()
        bound = (math.ceil(math.log2(cp.E + 1)) + 2 * math.ceil(math.log2(cp.B + 1)) + 2 * math.ceil(math.log2(lists + 1)) + 4)
        assert depth.max() <= bound, (n, depth.max(), bound)
        means.append(depth.mean())
    steps = np.diff(means)
    assert np.all(steps > 0) and np.all(steps < 7), means  # ~ (2 + 2 + 0.5) log2 per doubling
    assert means[-1] < 2 * means[0]  # n x 8, depth x < 2: far from linear


@pytest.mark.parametrize("kwargs, message", [
    (dict(centres=[[0, 0], [1.5, 0]], radii=1.0), "discs 0 and 1 overlap"),
    (dict(centres=[[0, 0]], radii=1.0, segments=[[[-2, 0.5], [2, 0.5]]]), "crosses disc 0"),
    (dict(segments=[[[0, 0], [2, 2]], [[0, 2], [2, 0]]]), "segments 0 and 1 (objects 0 and 1) cross"),
    (dict(segments=[[[0, 0], [2, 0]], [[1, 0], [3, 0]]]), "overlap collinearly"),
    (dict(centres=[[0, 0]], radii=0.0), "radii must be > 0"),
    (dict(segments=[[[1, 1], [1, 1]]]), "distinct endpoints"),
    (dict(centres=[[0, np.nan]], radii=1.0), "centres must be finite"),
])
def test_invalid_scenes_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        flat_scene(**kwargs)


def test_touching_objects_are_accepted_and_bad_rays_rejected():
    flat_scene([[0, 0], [2, 0]], 1.0, [[[0, 1], [3, 1]], [[3, 1], [3, 4]]])  # tangent discs and segment, shared endpoint
    with pytest.raises(ValueError, match="directions must be non-zero"):
        flat_rays([[0, 0]], [[0, 0]])


def test_empty_and_single_object_scenes():
    o, d = np.array([[0.0, -5.0], [3.0, 3.0]]), np.array([[0.0, 1.0], [1.0, 0.0]])
    t, i, _ = ComplementerPlane(flat_scene()).query(flat_rays(o, d))
    assert np.all(i == -1) and np.all(np.isinf(t))
    _, i, _ = assert_agrees(flat_scene([[0.0, 0.0]], 1.0), o, d)
    assert i.tolist() == [0, -1]
