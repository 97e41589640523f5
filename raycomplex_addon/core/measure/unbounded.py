"""Algorithms on the unbounded Poisson scene (:mod:`..model.unbounded`): no walls, so no finite-scene effect.

``naive``: the brute force within the horizon, walking the ray one field cell at a time (a reference for
answers, not for N_I).  ``provocative`` (section 5.1): each ray from its own eye; N_I is the count of
:mod:`..algorithms.provocative` exactly (spheres with |c_j - eye| - r <= t*), counted in shells around the
eye.  ``grid``: the 3DDDA (Amanatides and Woo 1987) on the infinite lattice, each cell's list built on
first visit.  ``octree`` where it fits: rays from one eye, the finite octree built over the spheres of
the horizon ball around it (at most :data:`OCTREE_SPHERES`).  ``voronoi``, ``ray_coherence``,
``ray_classification``: refused (:data:`REFUSED`).
Every hit is :func:`..geometry.kernel.pair_hits` folded by :func:`..geometry.kernel.nearest`, so answers are
the brute force's sphere and t bits.  Counting rules in detail: docs/model.md.  Lengths in the scene's unit.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..accelerator import Hits
from ..geometry.kernel import nearest, pair_hits
from ..model.rays import Rays
from ..model.unbounded import BlockCache, PoissonField, philox4x64, _u64, _uniform, _KEY_COUNT
from .stats import mean_ci

ALGORITHMS = ("naive", "provocative", "grid", "octree")
OCTREE_SPHERES = 200_000  # the most spheres an octree over one eye's horizon ball may hold (expected count)
REFUSED = {
    "voronoi": "the Voronoi diagram needs a finite scene (its cells are built from every site at once)",
    "ray_coherence": "ray coherence needs a finite scene (a direction cube per object over all objects)",
    "ray_classification": "ray classification needs a finite scene (its root hypercubes hold every object)",
}
GRID_CELL = 1.5  # default grid cell width in units of rho^(-1/3) (the middle of the paper's [1, 2))
CHUNK = 1 << 20  # field cells (or centres) handled at once by a shell count
GRAIN_RAYS, GRAIN_SHELLS = 64, 8  # rays per chunk of the compiled walks and shell counts (about 0.1-1 ms)


class UnboundedError(ValueError):
    """A request the unbounded scene cannot answer (one line, naming the algorithm)."""


def check_algorithm(name: str) -> None:
    if name in REFUSED:
        raise UnboundedError(f"{name} cannot run on an unbounded scene: {REFUSED[name]} (extent = 'finite')")
    if name not in ALGORITHMS:
        raise UnboundedError(f"unknown algorithm {name!r} for an unbounded scene; it runs {', '.join(ALGORITHMS)}")


# -- the brute force within the horizon ---------------------------------------------------------------
def first_hits(field: PoissonField, cache: BlockCache, rays: Rays, dtype=np.float64):
    """(t, sphere id, tests made, horizon miss) per ray; t = inf and id -1 for a miss (module doc);
    ``dtype`` the kernel's precision (:func:`..geometry.kernel.pair_hits`)."""
    o, d = rays.origins, rays.directions
    m, b, r, H = len(rays), field.cell, field.r, field.horizon
    best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
    tested = np.zeros(m, np.int64)
    from ..model.unbounded import _KEY_POSITION, _jit, _parallel

    jit = _jit()
    if jit is not None:  # the same walk per ray, cells drawn where the ray is (no cache needed)
        _parallel(jit.first_hits, m, np.ascontiguousarray(o, np.float64), np.ascontiguousarray(d, np.float64), float(b),
                  float(r), float(H), np.uint64(field.seed), np.uint64(_KEY_COUNT), np.uint64(_KEY_POSITION), field._cdf,
                  np.dtype(dtype) == np.float32, best_t, best_i, tested, grain=GRAIN_RAYS)
        return best_t, best_i, tested, ~np.isfinite(best_t)
    K = int(math.ceil((b + 2 * r) / b)) + 1  # field cells per axis the grown box of one step can touch
    offs = np.stack(np.meshgrid(*[np.arange(K)] * 3, indexing="ij"), -1).reshape(-1, 3)
    active, t0 = np.arange(m), np.zeros(m)
    while active.size:
        t1 = np.minimum(t0[active] + b, H)
        p0 = o[active] + t0[active, None] * d[active]
        p1 = o[active] + t1[:, None] * d[active]
        clo = np.floor((np.minimum(p0, p1) - r) / b).astype(np.int64)
        chi = np.floor((np.maximum(p0, p1) + r) / b).astype(np.int64)
        cells = clo[:, None, :] + offs[None]
        ok = np.all(cells <= chi[:, None, :], axis=2)
        ray_of = np.broadcast_to(active[:, None], ok.shape)[ok]
        centres, ids, owner = cache.spheres(cells[ok])
        ray = ray_of[owner]
        t = pair_hits(o[ray], d[ray], centres, np.full(ray.size, r), dtype)
        tested += np.bincount(ray, minlength=m)
        nearest(ray, t, ids, best_t, best_i)
        t0[active] = t1
        active = active[(best_t[active] > t1) & (t1 < H)]
    miss = best_t > H
    best_t[miss], best_i[miss] = np.inf, -1
    return best_t, best_i, tested, miss


# -- provocative: shells around the eye ---------------------------------------------------------------
def _run_counts(field: PoissonField, ix, iy, zlo, zhi) -> np.ndarray:
    """Centres in the z-runs of cells (ix, iy, zlo..zhi) (empty when zlo > zhi): four cells per counter."""
    from ..model.unbounded import _jit, _parallel

    jit = _jit()
    if jit is not None:
        out = np.empty(ix.size, np.int64)
        _parallel(jit.run_counts, ix.size, *(np.ascontiguousarray(x, np.int64) for x in (ix, iy, zlo, zhi)),
                  np.uint64(field.seed), np.uint64(_KEY_COUNT), field._cdf, out, grain=1 << 10)
        return out
    q0, q1 = zlo >> 2, zhi >> 2
    nq = np.where(zhi >= zlo, q1 - q0 + 1, 0)
    run = np.repeat(np.arange(ix.size), nq)
    q = q0[run] + np.arange(run.size) - (np.cumsum(nq) - nq)[run]
    w = philox4x64(_u64(ix[run]), _u64(iy[run]), _u64(q), np.zeros(run.size, np.uint64), field.seed, _KEY_COUNT)
    total = np.zeros(ix.size, np.int64)
    for lane in range(4):
        z = 4 * q + lane
        n = np.searchsorted(field._cdf, _uniform(w[lane]), side="right")
        keep = (z >= zlo[run]) & (z <= zhi[run])
        total += np.bincount(run[keep], weights=n[keep], minlength=ix.size).astype(np.int64)
    return total


def shell_counts(field: PoissonField, eyes: np.ndarray, t_star: np.ndarray, d_hit: np.ndarray) -> np.ndarray:
    """Per ray: #{j : |c_j - eye| - r <= t*  or  |c_j - eye| <= d_hit} over the whole field (module doc),
    |c - eye| computed as :mod:`..algorithms.provocative` computes it."""
    b, r = field.cell, field.r
    T = np.maximum(t_star + r, d_hit)
    pad = 1e-9 * (np.max(np.abs(eyes), axis=1) + T + b)
    Tin, Tout = T - pad, T + pad
    m = eyes.shape[0]
    out = np.zeros(m, np.int64)
    lo = np.floor((eyes[:, :2] - Tout[:, None]) / b).astype(np.int64)
    hi = np.floor((eyes[:, :2] + Tout[:, None]) / b).astype(np.int64)
    from ..model.unbounded import _KEY_POSITION, _jit, _parallel

    jit = _jit()
    if jit is not None:  # the same count per ray, no (ray, column) arrays (core/jit/unbounded.py)
        _parallel(jit.shell_counts, m, np.ascontiguousarray(eyes, np.float64), *(np.ascontiguousarray(x, np.float64)
                  for x in (t_star, d_hit, Tin, Tout)), lo, hi, float(b), float(r), np.uint64(field.seed),
                  np.uint64(_KEY_COUNT), np.uint64(_KEY_POSITION), field._cdf, out, grain=GRAIN_SHELLS)
        return out
    ncol = np.prod(hi - lo + 1, axis=1)
    # columns in chunks of rays so that the (ray, column) arrays stay small
    bounds = np.searchsorted(np.cumsum(ncol), np.arange(0, int(ncol.sum()) + CHUNK, CHUNK), side="right")
    starts = np.unique(np.concatenate([[0], np.minimum(bounds, m), [m]]))
    for a, z in zip(starts[:-1], starts[1:]):
        rows = np.arange(a, z)
        if rows.size:
            _shell_rows(field, eyes, t_star, d_hit, Tin, Tout, lo, hi, ncol, rows, out)
    return out


def _shell_rows(field, eyes, t_star, d_hit, Tin, Tout, lo, hi, ncol, rows, out) -> None:
    b, r = field.cell, field.r
    nc = ncol[rows]
    ray = np.repeat(rows, nc)
    k = np.arange(ray.size) - (np.cumsum(nc) - nc)[np.searchsorted(rows, ray)]
    ny = (hi[ray, 1] - lo[ray, 1] + 1)
    ix, iy = lo[ray, 0] + k // ny, lo[ray, 1] + k % ny
    e = eyes[ray]
    gx0, gx1 = ix * b - e[:, 0], (ix + 1) * b - e[:, 0]
    gy0, gy1 = iy * b - e[:, 1], (iy + 1) * b - e[:, 1]
    dmin = np.maximum(0, np.maximum(gx0, -gx1)) ** 2 + np.maximum(0, np.maximum(gy0, -gy1)) ** 2
    dmax = np.maximum(gx0 * gx0, gx1 * gx1) + np.maximum(gy0 * gy0, gy1 * gy1)
    touch = dmin <= Tout[ray] ** 2
    ray, ix, iy, e, dmin, dmax = ray[touch], ix[touch], iy[touch], e[touch], dmin[touch], dmax[touch]
    h = np.sqrt(Tout[ray] ** 2 - dmin)
    zlo, zhi = np.floor((e[:, 2] - h) / b).astype(np.int64), np.floor((e[:, 2] + h) / b).astype(np.int64)
    hin = np.sqrt(np.maximum(Tin[ray] ** 2 - dmax, 0.0))
    inside = Tin[ray] ** 2 > dmax
    ilo = np.where(inside, np.ceil((e[:, 2] - hin) / b), 0).astype(np.int64)
    ihi = np.where(inside, np.floor((e[:, 2] + hin) / b) - 1, -1).astype(np.int64)
    ihi = np.where(ilo <= ihi, ihi, ilo - 1)  # empty runs: ilo > ihi
    # cells wholly inside the shell: their counts
    for s in range(0, ix.size, CHUNK // 8):
        sl = slice(s, s + CHUNK // 8)
        out += np.bincount(ray[sl], weights=_run_counts(field, ix[sl], iy[sl], ilo[sl], ihi[sl]),
                           minlength=out.size).astype(np.int64)
    # cells on the shell's surface: their centres (the touching run less the inside run)
    empty = ilo > ihi
    nb = np.where(empty, zhi - zlo + 1, (ilo - zlo) + (zhi - ihi))
    col = np.repeat(np.arange(ix.size), nb)
    j = np.arange(col.size) - (np.cumsum(nb) - nb)[col]
    below = np.where(empty, zhi - zlo + 1, ilo - zlo)[col]
    iz = np.where(j < below, zlo[col] + j, ihi[col] + 1 + (j - below))
    for s in range(0, col.size, CHUNK // 16):
        c = col[s:s + CHUNK // 16]
        cells = np.stack([ix[c], iy[c], iz[s:s + CHUNK // 16]], axis=1)
        centres, _, owner = field.spheres(cells, with_ids=False)
        rr = ray[c][owner]
        dist = np.sqrt(np.sum((centres - eyes[rr]) ** 2, axis=1))  # as the finite algorithm's build
        near = (dist - r <= t_star[rr]) | (dist <= d_hit[rr])
        out += np.bincount(rr[near], minlength=out.size)


def provocative(field: PoissonField, cache: BlockCache, rays: Rays, dtype=np.float64):
    """(t, id, N_I, miss) of the provocative algorithm, each ray from its own origin as its eye."""
    t, i, _, miss = first_hits(field, cache, rays, dtype)
    t_star = np.where(miss, field.horizon, t)
    d_hit = np.zeros(len(rays))
    hit = ~miss
    if hit.any():
        centres, ids = _centres_of(field, i[hit])
        d_hit[hit] = np.sqrt(np.sum((centres - rays.origins[hit]) ** 2, axis=1))
    return t, i, shell_counts(field, rays.origins, t_star, d_hit), miss


def _centres_of(field: PoissonField, ids: np.ndarray):
    """The centres of spheres by id (their cells re-drawn)."""
    from ..model.unbounded import COORD_BITS, COORD_LIMIT, RANK_BITS

    mask = (1 << COORD_BITS) - 1
    rank = ids & ((1 << RANK_BITS) - 1)
    u = ids >> RANK_BITS
    cells = np.stack([(u >> (2 * COORD_BITS)) & mask, (u >> COORD_BITS) & mask, u & mask], axis=1) - COORD_LIMIT
    centres, got, owner = field.spheres(cells)
    first = np.cumsum(np.bincount(owner, minlength=cells.shape[0])) - np.bincount(owner, minlength=cells.shape[0])
    return centres[first + rank], got[first + rank]


# -- the grid on the infinite lattice ------------------------------------------------------------------
def grid_width(field: PoissonField, cell: float = GRID_CELL) -> float:
    """Grid cell width a = cell rho^(-1/3) [unit]."""
    return float(cell) * field.rho ** (-1.0 / 3.0)


def _grid_lists(field, cache, gcells, a, cell_test):
    """CSR lists (offsets (G + 1,), ids, centres) of the grid cells ``gcells`` (G, 3), in id order."""
    b, r = field.cell, field.r
    # the finite grid's list pad, scaled by each cell's own coordinates (so a list never depends on the batch)
    pad = r + 2.0**-30 * (np.max(np.abs(gcells), axis=1) * a + a + r)
    lo, hi = gcells * a - pad[:, None], (gcells + 1) * a + pad[:, None]
    clo, chi = np.floor(lo / b).astype(np.int64), np.floor(hi / b).astype(np.int64)
    K = int(math.ceil((a + 2 * float(pad.max(initial=0.0))) / b)) + 1
    offs = np.stack(np.meshgrid(*[np.arange(K)] * 3, indexing="ij"), -1).reshape(-1, 3)
    cells = clo[:, None, :] + offs[None]
    ok = np.all(cells <= chi[:, None, :], axis=2)
    g_of = np.broadcast_to(np.arange(gcells.shape[0])[:, None], ok.shape)[ok]
    from ..model.unbounded import _jit

    # compiled draws are cheaper than the block cache's bookkeeping: draw the cells again (the same spheres)
    centres, ids, owner = (field if _jit() is not None else cache).spheres(cells[ok])
    g = g_of[owner]
    blo, bhi = gcells[g] * a, (gcells[g] + 1) * a
    pg = pad[g]
    if cell_test == "weak":
        keep = np.all((centres >= blo - pg[:, None]) & (centres <= bhi + pg[:, None]), axis=1)
    else:
        gap = np.maximum(0.0, np.maximum(blo - centres, centres - bhi))
        keep = np.sum(gap * gap, axis=1) <= pg * pg
    g, ids, centres = g[keep], ids[keep], centres[keep]
    order = np.lexsort((ids, g))
    g, ids, centres = g[order], ids[order], centres[order]
    offsets = np.concatenate([[0], np.cumsum(np.bincount(g, minlength=gcells.shape[0]))])
    return offsets, ids, centres


def grid(field: PoissonField, cache: BlockCache, rays: Rays, *, a: float, cell_test: str = "exact",
         mailbox: bool = True, dtype=np.float64):
    """(t, id, N_I, steps, miss) of the uniform grid of cell width ``a`` (module doc)."""
    if cell_test not in ("exact", "weak"):
        raise ValueError(f"cell_test must be exact or weak, got cell_test={cell_test!r}")
    o, d = rays.origins, rays.directions + 0.0
    m, r, H = len(rays), field.r, field.horizon
    best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
    steps, total = np.zeros(m, np.int64), np.zeros(m, np.int64)
    from ..model.unbounded import _KEY_POSITION, _jit, _parallel

    jit = _jit()
    if jit is not None:  # the same walk and lists per ray, each cell's list made where the ray is
        _parallel(jit.grid_walk, m, np.ascontiguousarray(o, np.float64), np.ascontiguousarray(d, np.float64), float(a),
                  float(field.cell), float(r), float(H), cell_test == "weak", bool(mailbox),
                  np.dtype(dtype) == np.float32, np.uint64(field.seed), np.uint64(_KEY_COUNT),
                  np.uint64(_KEY_POSITION), field._cdf, best_t, best_i, total, steps, grain=GRAIN_RAYS)
        return best_t, best_i, total, steps, ~np.isfinite(best_t)
    cell = np.floor(o / a).astype(np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.where(d > 0, 1, np.where(d < 0, -1, 0)).astype(np.int64)
        t_max = np.where(d > 0, ((cell + 1) * a - o) / d, np.where(d < 0, (cell * a - o) / d, np.inf))
        t_delta = np.where(d != 0, a / np.abs(d), np.inf)
    seen_r, seen_i = [], []
    active = np.arange(m)
    while active.size:
        gc, inv = np.unique(cell[active], axis=0, return_inverse=True)
        offsets, ids, centres = _grid_lists(field, cache, gc, a, cell_test)
        inv = inv.ravel()
        n = (offsets[1:] - offsets[:-1])[inv]
        ray = np.repeat(active, n)
        k = offsets[inv][np.repeat(np.arange(active.size), n)] + np.arange(ray.size) - np.repeat(np.cumsum(n) - n, n)
        t = pair_hits(o[ray], d[ray], centres[k], np.full(ray.size, r), dtype)
        nearest(ray, t, ids[k], best_t, best_i)
        steps[active] += 1
        total[active] += n
        if mailbox:
            seen_r.append(ray)
            seen_i.append(ids[k])
        t_exit = np.min(t_max[active], axis=1)
        go = (best_t[active] > t_exit) & (t_exit < H)
        active = active[go]
        axis = np.argmin(t_max[active], axis=1)
        cell[active, axis] += step[active, axis]
        t_max[active, axis] += t_delta[active, axis]
    if mailbox:
        pairs = np.stack([np.concatenate(seen_r), np.concatenate(seen_i)], axis=1) if seen_r else np.zeros((0, 2), np.int64)
        total = np.bincount(np.unique(pairs, axis=0)[:, 0], minlength=m).astype(np.int64)
    miss = best_t > H
    best_t[miss], best_i[miss] = np.inf, -1
    return best_t, best_i, total, steps, miss


# -- the measurement -----------------------------------------------------------------------------------
OPTIONS = {  # what each algorithm on the field takes, with its default (resolve_options checks them)
    "naive": {"dtype": "float64"},
    "provocative": {"dtype": "float64"},
    "grid": {"cell_test": "exact", "mailbox": True, "dtype": "float64", "width": GRID_CELL, "pow2_n": None},
    "octree": {"cell_test": "exact", "mailbox": False, "dtype": "float64", "leaf_size": 8, "max_depth": 12},
}
IGNORED = ("workers", "block", "max_memory")  # execution options of the finite road: no effect here


def resolve_options(algorithm: str, options: dict | None) -> dict:
    """The options of ``algorithm`` on the field, defaults filled in, each checked (one-line
    :class:`UnboundedError` naming the bad one).  grid: ``width`` [rho^(-1/3)], or ``a`` [unit], or
    ``pow2_n``: the width the finite grid's power-of-two rule gives a cube of that many spheres at
    this rho (the resolution rule without the finite scene)."""
    check_algorithm(algorithm)
    known = OPTIONS[algorithm]
    opts = dict(known)
    for k, v in (options or {}).items():
        if k in IGNORED:
            continue
        if k not in known and not (algorithm == "grid" and k == "a"):
            raise UnboundedError(f"option {k} is not used by {algorithm} on an unbounded scene (it takes "
                                 f"{', '.join(known)}), got {k}={v!r}")
        opts[k] = v
    if opts["dtype"] not in ("float64", "float32"):
        raise UnboundedError(f"dtype must be float64 or float32, got dtype={opts['dtype']!r}")
    if algorithm in ("grid", "octree"):
        if opts["cell_test"] not in ("exact", "weak"):
            raise UnboundedError(f"cell_test must be exact or weak, got cell_test={opts['cell_test']!r}")
        if not isinstance(opts["mailbox"], (bool, np.bool_)):
            raise UnboundedError(f"mailbox must be true or false, got mailbox={opts['mailbox']!r}")
    if algorithm == "grid":
        for k in ("width", "a"):
            v = opts.get(k)
            if k in opts and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0):
                raise UnboundedError(f"{k} must be a finite number > 0, got {k}={v!r}")
        n = opts["pow2_n"]
        if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1):
            raise UnboundedError(f"pow2_n must be an integer >= 1 (the cube of spheres whose pow2 rule fixes the "
                                 f"width), got pow2_n={n!r}")
    return opts


def pow2_width(field: PoissonField, n: int) -> float:
    """The cell width [rho^(-1/3)] the finite grid's pow2 rule gives the cube of ``n`` spheres (side
    (n / rho)^(1/3) + 2r, the box holding them whole) at this field's rho: in [1, 2), jumping at n = 8^k."""
    from ..algorithms.grid import pow2_cells

    side = (n / field.rho) ** (1.0 / 3.0) + 2 * field.r
    return side / int(pow2_cells(np.array([side]), n / side**3)[0]) * field.rho ** (1.0 / 3.0)  # the rule's rho: n / box


class FieldStructure:
    """An algorithm on the field behind the accelerator's interface (``intersect(rays) -> Hits``,
    ``options``, ``backend``, ``memory_bytes`` = the block cache's peak, ``build_s`` = 0: nothing is
    built ahead), so the measure loop and the sweep runner take it as they take a finite structure.
    Sphere indices are field ids; every miss is a horizon miss (``horizon_misses``)."""

    build_s = 0.0

    def __init__(self, algorithm: str, field: PoissonField, options: dict | None = None, *, cache_block: int = 2,
                 cache_bytes: int = 64 << 20):
        from ..jit import runtime

        self.name, self.field = algorithm, field
        options = dict(options or {})
        requested = options.pop("backend", "auto")
        if requested not in runtime.BACKENDS:
            raise UnboundedError(f"backend must be one of {', '.join(runtime.BACKENDS)}, got backend={requested!r}")
        try:  # the field's draws (core/jit/unbounded.py); the walks and hits stay NumPy
            self.backend = runtime.resolve_backend(algorithm, requested, ("numpy", "numba"))
        except ValueError as exc:
            raise UnboundedError(str(exc)) from None
        self.options = resolve_options(algorithm, options)
        self.cache = BlockCache(field, block=cache_block, max_bytes=cache_bytes)
        self.horizon_misses = 0
        o = self.options
        if algorithm == "grid":
            w = pow2_width(field, o["pow2_n"]) if o["pow2_n"] is not None else float(o["width"])
            self.a = float(o["a"]) if "a" in o else grid_width(field, w)

        self._octree = None  # (eye, structure, sphere ids) once the first rays name their eye
        if algorithm == "octree":  # refused before any ray when the horizon ball cannot fit
            reach = field.horizon + field.r
            expected = field.rho * 4.0 / 3.0 * math.pi * reach**3
            if expected > OCTREE_SPHERES:
                most = (OCTREE_SPHERES / (field.rho * 4.0 / 3.0 * math.pi)) ** (1.0 / 3.0) - field.r
                raise UnboundedError(f"octree on an unbounded scene: the horizon ball holds about {expected:.3g} spheres, "
                                     f"more than {OCTREE_SPHERES} (an octree over every sphere a ray can reach); give a "
                                     f"horizon <= {most:.4g} ({most / field.mean_free_path:.3g} mean free paths) or use "
                                     f"the grid")

    @property
    def memory_bytes(self) -> int:
        return int(self.cache.peak_bytes) + (self._octree[1].memory_bytes if self._octree else 0)

    def intersect(self, rays: Rays) -> Hits:
        from ..model.unbounded import draws_on

        with draws_on(self.backend):
            return self._intersect(rays)

    def _intersect(self, rays: Rays) -> Hits:
        o, dt = self.options, np.dtype(self.options["dtype"]).type
        if self.name == "naive":
            t, i, n, ms = first_hits(self.field, self.cache, rays, dt)
            st = np.zeros_like(n)
        elif self.name == "octree":
            t, i, n, st, ms = self._octree_hits(rays)
        elif self.name == "provocative":
            t, i, n, ms = provocative(self.field, self.cache, rays, dt)
            st = np.zeros_like(n)
        else:
            t, i, n, st, ms = grid(self.field, self.cache, rays, a=self.a, cell_test=o["cell_test"],
                                   mailbox=bool(o["mailbox"]), dtype=dt)
        self.horizon_misses += int(ms.sum())
        return Hits(t, i, n, st)

    def _octree_hits(self, rays: Rays):
        """The finite octree over the spheres whose centres lie within horizon + r of the rays' one eye
        (every sphere a ray can hit before the horizon), its indices mapped to field ids (sorted, so the
        lowest index is the lowest id); a hit beyond the horizon is a miss."""
        from ..accelerator import build
        from ..model.scene import user_scene

        eye = rays.origins[0] if len(rays) else np.zeros(3)
        if len(rays) and not np.all(rays.origins == eye):
            raise UnboundedError("octree on an unbounded scene answers rays from one eye (origins = 'eye'): "
                                 "it is built over that eye's horizon ball")
        if self._octree is None or not np.array_equal(self._octree[0], eye):
            f, reach = self.field, self.field.horizon + self.field.r
            lo, hi = f.cells_of(eye - reach), f.cells_of(eye + reach)
            axes = [np.arange(a, z + 1) for a, z in zip(lo, hi)]
            cells = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            centres, ids, _ = self.cache.spheres(cells)
            keep = np.sqrt(np.sum((centres - eye) ** 2, axis=1)) <= reach
            order = np.argsort(ids[keep])
            centres, ids = centres[keep][order], ids[keep][order]
            o = self.options
            acc = build("octree", user_scene(centres, np.full(ids.size, f.r)), cell_test=o["cell_test"],
                        mailbox=bool(o["mailbox"]), dtype=o["dtype"], leaf_size=int(o["leaf_size"]),
                        max_depth=int(o["max_depth"]), backend=self.backend)
            self.build_s = acc.build_s
            self._octree = (eye.copy(), acc, ids)
        _, acc, ids = self._octree
        h = acc.intersect(rays)
        miss = ~(h.t <= self.field.horizon)
        t = np.where(miss, np.inf, h.t)
        return t, np.where(miss, -1, ids[np.maximum(h.index, 0)]), h.tests, h.steps, miss


def measure_unbounded(algorithm: str, field: PoissonField, rays: Rays, *, cache_block: int = 2,
                      cache_bytes: int = 64 << 20, options: dict | None = None, batch: int = 4096) -> dict:
    """Shoot ``rays`` at the field with ``algorithm``: the record of :func:`.loop.measure` plus the
    horizon's misses (``horizon_misses``), the cache's peak bytes and the theory's value where one exists."""
    from .loop import measure_steps, run

    acc = FieldStructure(algorithm, field, options, cache_block=cache_block, cache_bytes=cache_bytes)
    tally = run(measure_steps(acc, None, origins=rays.model, seed=0, count=len(rays), batch=batch,
                              source=lambda a, b: rays[a:b]))
    n, st, ms = tally.tests, tally.steps, tally.index < 0
    mean, hw = mean_ci(n)
    from .effects import effects_on

    rec = {"algorithm": algorithm, "extent": "unbounded", "options": acc.options, "origins": rays.model, "c": field.c,
           "rho": field.rho, "r": field.r, "seed": field.seed, "horizon": field.horizon, "rays": int(n.size),
           "N_I_mean": mean, "N_I_ci95": hw, "steps_mean": float(st.mean()) if st.size else math.nan,
           "hit_rate": float(1.0 - ms.mean()) if ms.size else math.nan, "horizon_misses": int(ms.sum()),
           "cache_peak_bytes": acc.memory_bytes, "cache_blocks_drawn": int(acc.cache.drawn),
           "query_s": tally.query_s, "rays_per_s": n.size / tally.query_s if tally.query_s > 0 else math.inf,
           "_t": tally.t, "_index": tally.index, "_tests": n}
    rec["effects"] = effects_on(rec)
    return rec


def t_error(field, acc, rays, tally) -> dict:
    """As the runner's t_error metric: against the same algorithm in float64 on the same rays."""
    if acc.options["dtype"] == "float64":
        return {"t_error_max": 0.0, "t_error_rel_max": 0.0, "index_mismatches": 0, "reference_rays_per_s": None}
    ref = FieldStructure(acc.name, field, dict(acc.options, dtype="float64"))
    t0 = time.perf_counter()
    h = ref.intersect(rays)
    ref_s = time.perf_counter() - t0
    same = (h.index == tally.index) & np.isfinite(h.t) & np.isfinite(tally.t)
    err = np.abs(tally.t[same] - h.t[same])
    return {"t_error_max": float(err.max()) if err.size else 0.0,
            "t_error_rel_max": float((err / np.maximum(h.t[same], 1e-300)).max()) if err.size else 0.0,
            "index_mismatches": int((h.index != tally.index).sum()),
            "reference_rays_per_s": len(rays) / ref_s if ref_s > 0 else None}


def theory(algorithm: str, field: PoissonField, origins: str, options: dict | None = None) -> float | None:
    """The Poisson-model E[N_I] this run should meet: eq. 11 exactly (provocative, eye in free space) or
    :func:`..theory.grid.grid_expected_tests` (grid); None otherwise."""
    opts = dict(options or {})
    if algorithm == "provocative" and origins == "unbounded-outside":
        from ..theory.provocative import provocative_expected_tests

        return provocative_expected_tests(field.rho, field.r)
    if algorithm == "grid" and origins in ("unbounded-outside", "unbounded-volume"):
        from ..theory.grid import grid_expected_tests

        a = FieldStructure("grid", field, opts).a
        return grid_expected_tests(field.rho, field.r, a, opts.get("cell_test", "exact"), bool(opts.get("mailbox", True)),
                                   origins.split("-")[1])["N_I"]
    return None


# -- the paper report's column -------------------------------------------------------------------------
def paper_column(rows: list[dict], *, rays: int = 20000, seed: int = 1) -> dict:
    """Sets ``unbounded_N_I`` and ``unbounded_ci95`` on each row (a finite measure record) whose algorithm
    runs unbounded: the same algorithm, cell criterion, mailbox and origin model (volume or outside; an
    eye becomes a free eye per ray) at the row's c on the unbounded scene
    (grid: width :data:`GRID_CELL` rho^(-1/3), so also without the resolution rule), ``rays`` rays from
    free space (provocative: a tenth of them below c = 2 %, whose rays cost 10^4 to 10^5 field cells each).
    One measurement per (algorithm, c, options), shared by the rows; returns them by that key."""
    from ..model.spec import SceneSpec, make_field

    done: dict = {}
    drawn: dict = {}  # the rays of (c, origins, count): one draw for every option set measured on them
    for r in rows:
        alg = r.get("algorithm")
        if alg not in ("provocative", "grid"):  # the paper's tables' algorithms that run without walls at any c
            continue
        so = r.get("set_options") or r.get("options") or {}
        opts = {k: so[k] for k in ("cell_test", "mailbox") if k in so} if alg == "grid" else {}
        origins = r.get("origins") if r.get("origins") in ("volume", "outside") else "outside"  # eye: a free eye
        key = (alg, float(r["c"]), origins, tuple(sorted(opts.items())))
        if key not in done:
            field = make_field(SceneSpec(kind="poisson", c=float(r["c"]), extent="unbounded", seed=seed))
            m = rays // 10 if alg == "provocative" and r["c"] < 2 else rays
            if (field, m, origins) not in drawn:
                drawn[field, m, origins] = unbounded_rays_for(field, m, seed, origins)
            rec = measure_unbounded(alg, field, drawn[field, m, origins], options=opts)
            done[key] = {k: v for k, v in rec.items() if not k.startswith("_")}
        r["unbounded_N_I"], r["unbounded_ci95"] = done[key]["N_I_mean"], done[key]["N_I_ci95"]
    return done


def unbounded_rays_for(field: PoissonField, m: int, seed: int, origins: str = "outside") -> Rays:
    from ..model.unbounded import unbounded_rays

    return unbounded_rays(field, m, origins=origins, seed=seed)
