"""Icosphere tessellation of the spheres (the triangle meshes the benchmark's peers trace)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from raycomplex_addon.core import build, make_rays, poisson_scene, random_rays, user_scene
from raycomplex_addon.core.geometry.tessellate import (icosphere, sphere_of, tessellate, triangles_per_sphere,
                                              vertices_per_sphere)


@pytest.mark.parametrize("level", [0, 1, 2, 3])
def test_icosphere_is_a_closed_outward_mesh_on_the_unit_sphere(level):
    v, f = icosphere(level)
    assert len(f) == 20 * 4**level == triangles_per_sphere(level)
    assert len(v) == vertices_per_sphere(level)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, rtol=0, atol=1e-12)
    # every vertex used, every directed edge once and its reverse once: closed, consistently wound
    assert set(np.unique(f)) == set(range(len(v)))
    directed = {tuple(e) for e in np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])}
    assert len(directed) == 3 * len(f)
    assert all((b, a) in directed for a, b in directed)
    edges = len(directed) // 2
    assert len(v) - edges + len(f) == 2  # Euler characteristic of the sphere
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", normal, tri.mean(axis=1)) > 0)  # counter-clockwise from outside
    # no degenerate or duplicated vertices: the nearest pair is a real edge, not a copy
    d = np.linalg.norm(v[:, None] - v[None], axis=2) + np.eye(len(v)) * 9
    assert d.min() > 0.5 / 2**level * 0.5


def test_inscribed_volume_grows_towards_the_sphere():
    vols = []
    for level in range(5):
        v, f = icosphere(level)
        tri = v[f]
        vols.append(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6)
    assert all(a < b for a, b in zip(vols, vols[1:]))
    assert vols[0] > 0 and vols[-1] < 4 / 3 * np.pi and vols[-1] > 0.99 * 4 / 3 * np.pi


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 12), st.integers(0, 2), st.integers(0, 2**31 - 1))
def test_each_sphere_owns_its_block_of_vertices_and_faces(n, level, seed):
    rng = np.random.default_rng(seed)
    c = rng.uniform(-50, 50, (n, 3))
    r = rng.uniform(0.1, 5, n)
    verts, faces = tessellate(c, r, level, dtype=np.float64)
    nv, nf = vertices_per_sphere(level), triangles_per_sphere(level)
    assert verts.shape == (n * nv, 3) and faces.shape == (n * nf, 3) and faces.dtype == np.int32
    owner_v = np.repeat(np.arange(n), nv)
    np.testing.assert_allclose(np.linalg.norm(verts - c[owner_v], axis=1), r[owner_v], rtol=1e-12)
    owner_f = sphere_of(np.arange(n * nf), level)
    assert np.array_equal(owner_f, np.repeat(np.arange(n), nf))
    assert np.all(faces // nv == owner_f[:, None])  # a face's vertices belong to its sphere
    assert np.array_equal(sphere_of([-1, 0, nf], level), [-1, 0, 1])


def test_float32_output():
    verts, faces = tessellate([[1e3, 0, 0]], [2.0], 1)
    assert verts.dtype == np.float32 and faces.dtype == np.int32
    np.testing.assert_allclose(np.linalg.norm(verts.astype(float) - [1e3, 0, 0], axis=1), 2.0, rtol=1e-4)


def nearest_triangle(o, d, tri):
    """Brute-force Moller-Trumbore over every (ray, triangle) pair: index of the first hit, -1 if none."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d[:, None], e2[None])
    det = np.einsum("rtj,tj->rt", p, e1)
    s = o[:, None] - tri[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.einsum("rtj,rtj->rt", s, p) / det
        q = np.cross(s, e1[None])
        v = np.einsum("rj,rtj->rt", d, q) / det
        t = np.einsum("rtj,tj->rt", q, e2) / det
    ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(ok, t, np.inf)
    best = np.argmin(t, axis=1)
    return np.where(np.isfinite(t[np.arange(len(o)), best]), best, -1)


def test_rays_at_sphere_centres_hit_that_spheres_triangles_first():
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    scene = user_scene(8.0 * grid + rng.uniform(-0.5, 0.5, grid.shape), rng.uniform(0.5, 1.5, len(grid)))
    i = np.arange(scene.n)
    away = rng.normal(size=(scene.n, 3))
    away /= np.linalg.norm(away, axis=1, keepdims=True)
    o = scene.centres + (scene.radii + 1.0)[:, None] * away  # 1 outside its sphere, nearer to it than to any other
    rays = make_rays(o, -away)
    exact = build("naive", scene).intersect(rays).index
    verts, faces = tessellate(scene.centres, scene.radii, 2, dtype=np.float64)
    mesh = sphere_of(nearest_triangle(rays.origins, rays.directions, verts[faces]), 2)
    assert np.array_equal(exact, i) and np.array_equal(mesh, exact)


def test_random_rays_agree_with_the_exact_spheres_but_for_the_thin_shell():
    scene = poisson_scene(n=30, c=10.0, seed=5)
    rays = random_rays(scene, 300, "volume", seed=2)
    exact = build("naive", scene).intersect(rays).index
    verts, faces = tessellate(scene.centres, scene.radii, 2, dtype=np.float64)
    mesh = sphere_of(nearest_triangle(rays.origins, rays.directions, verts[faces]), 2)
    assert np.mean(mesh == exact) > 0.95
    assert np.all(exact[mesh >= 0] >= 0)  # the mesh is inside the spheres: a mesh hit is a sphere hit


@pytest.mark.parametrize("level", [-1, 8, 1.5, True, "2"])
def test_bad_level(level):
    with pytest.raises(ValueError, match="level"):
        tessellate([[0, 0, 0]], [1.0], level)


@pytest.mark.parametrize("centres,radii,word", [
    ([[0, 0, 0]], [0.0], "radii"), ([[0, 0, 0]], [-1.0], "radii"), ([[0, 0, np.nan]], [1.0], "centres"),
    ([[0, 0]], [1.0], "centres"), ([[0, 0, 0]], [1.0, 2.0], "radii"), ([[0, 0, 0]], [np.inf], "radii")])
def test_bad_spheres(centres, radii, word):
    with pytest.raises(ValueError, match=word):
        tessellate(centres, radii, 1)
