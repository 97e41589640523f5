"""Batches of rays and the origin models that produce them.

The paper shoots "random rays" without saying where they start; here the origin model is explicit
and recorded in every result (``Rays.model``):

``volume``    origins uniform in the centres' cube (inside spheres or not), directions uniform;
``outside``   origins uniform in the cube but outside every sphere (rejection sampling);
``surface``   origins uniform on sphere surfaces, directions uniform in the outward hemisphere; the
              ray carries its origin sphere's index, which every algorithm excludes (secondary rays);
``boundary``  origins uniform on the cube's faces, directions uniform in the inward hemisphere;
``eye``       every ray from one fixed eye (default: the cube's centre), directions uniform.

Rays depend only on the seed, the scene and the ray options, never on the algorithm, so results of
different algorithms on one seed are paired ray for ray.  They are drawn in blocks of ``BLOCK`` rays,
each block from its own seed, so the first m rays of a larger batch are the same m rays.  Where numba
is, the draws are compiled (core/jit/rays.py: the same bits; ``draws_on`` picks the backend); their cost
and how the bits are kept: docs/model.md, "Drawing rays: cost".
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from .._validate import as_finite_array, scaled_directions
from ..geometry.kernel import dot3, norm3
from ..jit import runtime
from .scene import Scene

RAY_STREAM = 1  # spawn key of the rays' random streams (the scene uses 0)
BLOCK = 65536
ORIGIN_MODELS = ("volume", "outside", "surface", "boundary", "eye")


@dataclass(frozen=True, eq=False)
class Rays:
    """m rays: ``origins`` (m, 3), unit ``directions`` (m, 3), ``origin_sphere`` (m,) the index of the
    sphere a ray leaves (-1: none), and the name of the ``model`` that produced them."""

    origins: np.ndarray
    directions: np.ndarray
    origin_sphere: np.ndarray
    model: str = "given"
    eye: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.origins.shape[0])

    def __getitem__(self, s: slice) -> "Rays":
        return Rays(self.origins[s], self.directions[s], self.origin_sphere[s], self.model, self.eye)


def make_rays(origins, directions, origin_sphere=None, *, model: str = "given") -> Rays:
    """Validated rays: finite origins, finite non-zero directions normalised to unit length, -0.0
    components made +0.0 (so that ``d >= 0`` and ``1/d`` agree on the sign)."""
    o = as_finite_array(origins, "origins")
    d = as_finite_array(directions, "directions")
    o = o.reshape(-1, 3) if o.size else np.zeros((0, 3))
    d = d.reshape(-1, 3) if d.size else np.zeros((0, 3))
    if d.shape[0] != o.shape[0]:
        if o.shape[0] == 1:
            o = np.broadcast_to(o, d.shape)
        else:
            raise ValueError(f"origins and directions must have the same number of rays, got {o.shape[0]} and {d.shape[0]}")
    d = scaled_directions(d)  # by the largest component first: no under- or overflow
    d = d / norm3(d)[:, None]  # fixed-order sums: the same bits on every numpy
    if origin_sphere is None:
        idx = np.full(o.shape[0], -1, dtype=np.int64)
    else:
        idx = np.broadcast_to(_sphere_indices(origin_sphere), (o.shape[0],)).copy()
    return Rays(np.ascontiguousarray(o + 0.0), np.ascontiguousarray(d + 0.0), idx, model)


def _sphere_indices(x) -> np.ndarray:
    """``origin_sphere`` as int64: integers >= -1 (-1: no sphere), a bad entry named with its index."""
    a = np.asarray(x)
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"origin_sphere must be integers >= -1 (-1: none), got {x!r}")
    flat = a.ravel()
    bad = (flat < -1) | (flat != np.floor(flat)) if np.issubdtype(a.dtype, np.floating) else flat < -1
    if np.issubdtype(a.dtype, np.floating):
        bad |= ~np.isfinite(flat)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"origin_sphere must be integers >= -1 (-1: none), got {flat[i].item()!r} at index {i}")
    return a.astype(np.int64)


def unit_vectors(u: np.ndarray) -> np.ndarray:
    """Directions uniform on the unit sphere from uniforms u (k, 2) (Archimedes: z uniform in [-1, 1])."""
    z = 2.0 * u[:, 0] - 1.0
    phi = 2.0 * np.pi * u[:, 1]
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def random_rays(scene: Scene, m: int, model: str = "volume", *, seed: int = 0, eye=None) -> Rays:
    """m rays of an origin model (see the module docstring) for ``scene``.

    ``eye`` (for ``model="eye"``) defaults to the centre of the centres' cube."""
    if model not in ORIGIN_MODELS:
        raise ValueError(f"origin model must be one of {', '.join(ORIGIN_MODELS)}; got {model!r}")
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 0:
        raise ValueError(f"ray count must be a non-negative integer, got {m!r}")
    if model in ("surface",) and scene.n == 0:
        raise ValueError("origin model 'surface' needs at least one sphere; the scene is empty")
    eye_pt = None
    if model == "eye":
        eye_pt = scene.centre.astype(float) if eye is None else as_finite_array(eye, "eye", shape=(3,))
    blocks = [ray_block(scene, model, seed, b, eye_pt, min(BLOCK, m - b * BLOCK)) for b in range(-(-m // BLOCK))]
    if not blocks:
        return Rays(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), model, eye_pt)
    if len(blocks) == 1:
        return blocks[0]
    return Rays(*(np.concatenate([getattr(b, k) for b in blocks]) for k in ("origins", "directions", "origin_sphere")),
                model, eye_pt)


def ray_block(scene: Scene, model: str, seed: int, block: int, eye=None, count: int = BLOCK) -> Rays:
    """Block number ``block`` of :func:`random_rays`: rays ``block * BLOCK`` onwards (``count`` of
    them, at most BLOCK), drawn from the block's own seed, without drawing the blocks before it.
    ``eye`` defaults to the cube's centre for the eye model."""
    eye_pt = None
    if model == "eye":
        eye_pt = scene.centre.astype(float) if eye is None else np.asarray(eye, dtype=float)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(RAY_STREAM, block))))
    o, d, i = _draw(scene, model, count, rng, eye_pt)
    # our own draws: finite, non-zero, normalised once by _draw as make_rays would (not validated again)
    return Rays(np.ascontiguousarray(np.asarray(o, np.float64) + 0.0), d, i, model, eye_pt)


def _draw(scene: Scene, model: str, k: int, rng: np.random.Generator, eye):
    """One block of k rays, directions normalised as :func:`make_rays` does (once).  Each ray takes its
    uniforms from its own row (one draw of (k, 7)), so a block's first rays do not depend on k (prefix
    stability)."""
    lo, hi = scene.box_lo, scene.box_hi
    none = np.full(k, -1, dtype=np.int64)
    if model == "outside":
        return _outside(scene, k, rng)
    u = rng.random((k, 7))
    if model == "volume":
        jit = _jit()
        if jit is not None:  # origins and directions in one compiled pass (the same bits)
            return (*_unit_directions(jit, u, lo, hi - lo), none)
        return lo + (hi - lo) * u[:, 2:5], _directions(u[:, 0:2]), none
    if model == "eye":
        return np.broadcast_to(eye, (k, 3)).copy(), _directions(u), none
    d = unit_vectors(u[:, 0:2])
    if model == "surface":
        idx = np.minimum((u[:, 2] * scene.n).astype(np.int64), scene.n - 1)
        normal = unit_vectors(u[:, 3:5])
        d = np.where((dot3(d, normal) < 0)[:, None], -d, d)
        return scene.centres[idx] + scene.radii[idx, None] * normal, _normalised(d), idx
    # boundary: a face (all six have the same area for a cube), a point on it, an inward direction
    face = np.minimum((u[:, 2] * 6).astype(np.int64), 5)
    axis, upper = face % 3, face >= 3
    o = lo + (hi - lo) * u[:, 3:6]
    rows = np.arange(k)
    o[rows, axis] = np.where(upper, hi[axis], lo[axis])
    d[rows, axis] = np.where(upper, -1.0, 1.0) * np.abs(d[rows, axis])
    return o, _normalised(d), none


# -- the draws' backend: core/jit/rays.py where numba is (the same bits), else NumPy -------------------
_DRAWS = runtime.DrawBackend("the ray draws", "rays")
draws_on = _DRAWS.on  # draws_on(backend): the draws of the block with backend (the same rays either way)
_jit = _DRAWS.kernels  # the compiled draws, or None for the NumPy path
GRAIN = 1 << 13  # candidates or rays per chunk of the compiled draws (about 0.1-0.5 ms)


def _parallel(kernel, n: int, *args) -> None:
    runtime.parallel_for(kernel, n, *args, grain=GRAIN)


def _normalised(d: np.ndarray) -> np.ndarray:
    """:func:`make_rays`' normalisation of directions we drew (finite, non-zero: not checked again)."""
    jit = _jit()
    if jit is not None:
        out = np.empty(d.shape)
        jit.normalise(0, d.shape[0], np.ascontiguousarray(d, np.float64), out)  # ~5 ns a ray: one thread
        return out
    big = np.max(np.abs(d), axis=1)
    d = d / big[:, None]
    return d / norm3(d)[:, None] + 0.0


def _directions(u: np.ndarray) -> np.ndarray:
    """``_normalised(unit_vectors(u[:, 0:2]))`` for uniforms u (k, >= 2); compiled, one pass after NumPy's
    cos and sin."""
    jit = _jit()
    if jit is None:
        return _normalised(unit_vectors(u[:, 0:2]))
    return _unit_directions(jit, u)[1]


_NONE3, _NONE1 = np.zeros((0, 3)), np.zeros(0)


def _unit_directions(jit, u: np.ndarray, lo=None, span=None):
    """(origins, directions) of uniforms u (k, >= 2; >= 5 with ``lo``): directions from u[:, 0:2] as
    :func:`_directions`, and with ``lo`` the volume model's origins lo + span u[:, 2:5] (else an empty
    array), in one pass."""
    phi = 2.0 * np.pi * u[:, 1]  # as unit_vectors
    out = np.empty((u.shape[0], 3))
    o = _NONE3 if lo is None else np.empty((u.shape[0], 3))
    blo, sp = (_NONE1, _NONE1) if lo is None else (np.ascontiguousarray(lo, np.float64),
                                                   np.ascontiguousarray(span, np.float64))
    jit.unit_directions(0, u.shape[0], u, np.cos(phi), np.sin(phi), out, blo, sp, o)  # ~10 ns a ray: one thread
    return (None if lo is None else o), out


OUTSIDE_ROUND = 4096  # candidates per rejection round (fixed, for prefix stability)


def _outside(scene: Scene, k: int, rng: np.random.Generator):
    """k rays with origins uniform in the cube and outside every sphere, by rejection in rounds of
    fixed size (so the accepted sequence does not depend on k).  The rounds a block is expected to
    need are drawn and tested at once (the same numbers: a Generator's draws concatenate), more if
    short; the block's generator is not used after it, so drawing ahead changes nothing.  Compiled,
    the accepted candidates go straight into the block's arrays (the first k, in order)."""
    jit = _jit() if scene.n else None
    test = _free_test(scene, jit)
    o, du, have, rounds = [], [], 0, 0
    if jit is not None:
        o_out, du = np.empty((k, 3)), np.empty((k, 2))
    free = max(np.exp(-scene.c / 100.0), 0.05)  # the Boolean model's free share of space
    while rounds < 100000:
        want = min(max(1, int(np.ceil((k - have) / (OUTSIDE_ROUND * free) * 1.05))), 100000 - rounds)
        u = rng.random((want * OUTSIDE_ROUND, 5))
        cand, state = test(u)
        if jit is None:
            ok = state == 0
            o.append(cand[ok]), du.append(u[ok, 0:2])
            have += int(ok.sum())
        else:
            have = jit.accept(0, u.shape[0], state, cand, u, have, k, o_out, du)
        rounds += want
        if have >= k:
            if jit is not None:
                return o_out, _unit_directions(jit, du)[1], np.full(k, -1, dtype=np.int64)
            return np.concatenate(o)[:k], _directions(np.concatenate(du)[:k]), np.full(k, -1, dtype=np.int64)
    raise ValueError(f"origin model 'outside': the spheres cover the cube (occupancy c={scene.c:.4g} %); no free point found")


def _free_test(scene: Scene, jit):
    """A function of candidate uniforms u (m, 5): (points lo + (hi - lo) u[:, 2:5], each one's state:
    0 outside every sphere, 1 inside one), by the KD tree (:func:`point_in_spheres`, the reference) or,
    with ``jit`` (core/jit/rays.py), by a uniform grid of the spheres whose undecided points (on a
    sphere within rounding) the tree settles."""
    lo, hi = scene.box_lo, scene.box_hi
    if jit is None:
        inside = point_in_spheres(scene) if scene.n else (lambda p: np.zeros(len(p), bool))

        def test_numpy(u):
            cand = lo + (hi - lo) * u[:, 2:5]
            return cand, inside(cand).view(np.uint8)
        return test_numpy
    grid = _sphere_grid(scene, jit)
    blo, span = np.ascontiguousarray(lo, np.float64), np.ascontiguousarray(hi - lo, np.float64)

    def test_numba(u):
        cand, state = np.empty((u.shape[0], 3)), np.empty(u.shape[0], np.uint8)
        _parallel(jit.outside_test, u.shape[0], u, blo, span, *grid, cand, state)
        undecided = np.flatnonzero(state == jit.UNDECIDED)
        if undecided.size:
            state[undecided] = point_in_spheres(scene)(cand[undecided])
        return cand, state
    return test_numba


def _sphere_grid(scene: Scene, jit):
    """The compiled inside test's grid of ``scene``'s spheres, (glo, s, g, starts, items, xyzr) of
    core/jit/rays.sphere_grid; made once per scene (cached with it, as the KD tree).  Cells of width
    s >= 2 (r_max + pad), so a sphere meets at most 2 per axis, and about 2 n cells at most."""
    got = _GRIDS.get(scene)
    if got is None:
        c, r = np.ascontiguousarray(scene.centres, np.float64), np.ascontiguousarray(scene.radii, np.float64)
        glo = np.ascontiguousarray(scene.box_lo, np.float64)
        side = np.maximum(np.asarray(scene.box_hi, np.float64) - glo, 0.0)
        # a sphere's box grows by pad: far beyond any rounding of a point within MARGIN of its surface
        pad = 1e-9 * (float(r.max()) + float(np.abs(c).max()) + float(np.abs(glo).max()))
        s = max(2.0 * (float(r.max()) + pad), (float(np.prod(side)) / (2 * scene.n)) ** (1.0 / 3.0)) or 1.0
        while np.prod(np.ceil(side / s) + 1) > 4 * scene.n + 64:  # a flat or thin box: fewer, wider cells
            s *= 1.25
        g = np.maximum(np.ceil(side / s), 1).astype(np.int64)
        got = _GRIDS[scene] = (glo, s, g, *jit.sphere_grid(c, r, glo, s, g, pad))
    return got


_GRIDS: "weakref.WeakKeyDictionary[Scene, tuple]" = weakref.WeakKeyDictionary()


def point_in_spheres(scene: Scene):
    """A function telling, for points (m, 3), whether each lies inside (or on) some sphere; made once
    per scene (its KD tree: 0.05 s at n = 10^5, once per block of rays before)."""
    f = _INSIDE.get(scene)
    if f is None:
        f = _INSIDE[scene] = _point_in_spheres(scene)
    return f


_INSIDE: "weakref.WeakKeyDictionary[Scene, object]" = weakref.WeakKeyDictionary()


def _point_in_spheres(scene: Scene):
    from .._optional import scipy_spatial

    cKDTree = scipy_spatial("the 'outside' origin model").cKDTree
    tree = cKDTree(scene.centres)
    n, radii = scene.n, scene.radii  # not the scene: the cache's value must not keep its key alive
    rmax = float(radii.max())

    def inside(p: np.ndarray) -> np.ndarray:
        k = 8
        while True:
            kk = min(k, n)
            dist, idx = tree.query(p, k=kk, distance_upper_bound=rmax, workers=-1)  # same answer on any count
            dist, idx = dist.reshape(len(p), kk), idx.reshape(len(p), kk)
            found = idx < n
            rad = np.where(found, radii[np.minimum(idx, n - 1)], -np.inf)
            hit = np.any(found & (dist <= rad), axis=1)
            # a point whose k nearest all lie within rmax may have a farther, larger sphere
            if kk == n or not np.any(found.all(axis=1) & ~hit):
                return hit
            k *= 4
    return inside
