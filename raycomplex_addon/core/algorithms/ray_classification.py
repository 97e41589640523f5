"""Ray classification (Arvo and Kirk 1987, "Fast ray tracing by ray classification"; section 4 and
Table 5 of the paper: "r = 1, a in [1, 2] rho^(-1/3)", lists "built in a lazy evaluation fashion").

A ray is a point of 5D ray space: its origin cell (the uniform grid's pow2 cells, :func:`grid.pow2_cells`)
and its direction cell (:mod:`direction_cube`, ``M`` x ``M`` per face).  Each of the fixed hypercubes
lists, sorted by a lower bound lb_j of the hit distance, the spheres that can meet its beam within
the horizon H = ``horizon`` x a; lists are built lazily, per origin cell.  A ray walks its list, then
continues with a new leg at s + H while its best hit lies beyond the leg.

Invariants: every list is conservative (each sphere hit at t in [s, s + H] is on it), so answers equal
the brute force's (hit distances from :func:`kernel.pair_hits` at the ray's own origin); N_I per leg is
the sequential count (entries with s + lb_j <= t*), ``steps`` the legs.  Lengths in the scene's unit,
angles in radians.  Beam test, memory and cost against Table 5: docs/algorithms/ray_classification.md.
Coordinates: cells, beams and lists are local to ``ref`` (:mod:`geometry.frame`), so N_I does not depend on
where the scene sits; the exact test runs on the raw coordinates.
Sort keys are the multiple of q = H / 65000 taken before the rounding margin is subtracted, so they
never go negative (float32, tiny radii).  In float32 the pad is 2^-19 (16 eps32) of the scale and rays are clipped to the box grown by it (the
float32 kernel sees inputs rounded by up to eps32 |x|).
"""
from __future__ import annotations

import itertools
import math
import threading

import numpy as np

from .._optional import scipy_spatial
from ..accelerator import Accelerator, Hits, Option, Trace, parse_bytes, positive_float, positive_int, register
from ..geometry.direction_cube import all_cells, cell_cones, cell_of
from .grid import PAD, index_dtype, pow2_cells, stable_argsort
from ..geometry import frame
from ..geometry.kernel import pair_hits
from ..model.rays import Rays
from ..geometry.slab import clip

FACE_REACH = math.acos(1.0 / math.sqrt(3.0))  # [rad] largest angle from a face's axis to its directions
CHUNK_PAIRS = 1 << 19  # (ray, entry) pairs per query chunk
MIN_HORIZON, MAX_HORIZON = 0.1, 64.0  # [origin-cell widths] see the ``horizon`` option
MAX_M = 64  # 6 M^2 = 24576 direction cells per origin cell at most
LB_STEPS = 65000  # lb quantum q = H / LB_STEPS
KEY_MAX = 0xFFFF  # sort keys 0 .. KEY_MAX: one 16-bit radix pass
BUDGET_PER_SPHERE, MIN_BUDGET = 4096, 64 << 20  # [bytes] the default list budget (Table 5: ~2.4 KB per sphere)
BUILD_GROUP = 256  # origin cells built per vectorised pass (bounds the build's temporaries)
PREFILTER = False  # numba: the pre-filter only skips pairs the exact test misses (tests/core/test_backends.py)
EVICT_TO = 0.75  # an eviction frees the least recently used cells down to this share of the budget


def _box_lb(cx, cy, cz, r, lo, hi, tol, q):
    """Lower bound of the hit distance from a box [lo, hi] (arrays (..., 3) broadcasting against the
    centre coordinates cx, cy, cz) to spheres of radius r.  Returns (key, lb): the sort key
    key = floor(max(dist(c, box) - r, 0) / q), clamped to 0 .. KEY_MAX (an integer float), and
    lb = key q - tol <= dist - r - tol.  The key is taken before the rounding margin tol is
    subtracted, so it never goes negative whatever tol / q is (float32, tiny radii: tol can be many
    quanta), and clamping it only lowers lb; lb is increasing in key, so the list order by key is
    the order by lb.  The same arithmetic at build and query, so the stored order is the query's."""
    g = np.maximum(np.maximum(lo[..., 0] - cx, cx - hi[..., 0]), 0.0)
    d2 = g * g
    g = np.maximum(np.maximum(lo[..., 1] - cy, cy - hi[..., 1]), 0.0)
    d2 += g * g
    g = np.maximum(np.maximum(lo[..., 2] - cz, cz - hi[..., 2]), 0.0)
    d2 += g * g
    key = np.minimum(np.floor(np.maximum(np.sqrt(d2) - r, 0.0) / q), KEY_MAX)
    return key, key * q - tol


@register
class RayClassification(Accelerator):
    name = "ray_classification"
    OPTIONS = {
        "M": Option(3, positive_int(MAX_M), "direction cells per face side (6 M^2 direction cells per origin cell)"),
        # a ray crossing the box takes up to sqrt(3) N_axis / horizon legs (one vectorised round
        # each): below MIN_HORIZON the legs, not the lists, cost the time (1e-4: 11 s, 1e-9: forever)
        "horizon": Option(2.0, positive_float(MIN_HORIZON, MAX_HORIZON),
                          "beam length H in origin-cell widths: lists hold the spheres with lb <= H"),
        "list_budget": Option(None, parse_bytes, "bytes the built lists may hold before the least recently used "
                                                 "origin cells are freed (default: 4 KiB per sphere, at least 64 MiB)"),
    }
    COMMON = {**Accelerator.COMMON, "block": Option(32768, positive_int(), "rays per block")}
    DEFAULT_ORIGINS = "volume"
    BATCH_ONLY = True  # one ray at a time: 0.05 to 0.4 s (a list per hypercube built on demand)
    BACKENDS = ("numpy", "numba")  # numba: the legs compiled (core/jit/ray_classification.py), the same lists
    MEMORY_OPTIONS = ("M", "horizon", "list_budget")

    @staticmethod
    def list_budget(scene, opt) -> int:
        """Bytes the built lists may hold (option ``list_budget``; default 4 KiB per sphere, >= 64 MiB)."""
        b = opt.get("list_budget")
        return int(b) if b is not None else max(BUDGET_PER_SPHERE * scene.n, MIN_BUDGET)

    @classmethod
    def estimate_memory_bytes(cls, scene, opt) -> int:
        """The KD tree (about 40 bytes per sphere), the centres (24 n), the row of every origin cell
        (4 each; about n cells, the paper's resolution) and, for the hypercubes built on demand, the
        offsets of D = 6 M^2 lists per origin cell, counted for about n / 2 built cells (a volume
        ray batch meets most cells; the lists then hold about a sphere each)."""
        n = scene.n
        D = 6 * int(opt["M"]) ** 2
        cells = max(float(n), 1.0)
        built = cells / 2.0 + 1.0
        lists = built * D * (8 + 2 * min(n, (float(opt["horizon"]) + 2) ** 3))
        return int(64 * n + 12 * cells + min(lists, cls.list_budget(scene, opt)))

    def _load_libraries(self) -> None:
        scipy_spatial("ray classification")

    def _build(self) -> None:
        M, h = self.options["M"], self.options["horizon"]
        sc = self.scene
        self.ref = frame.local_origin(sc.centres)  # local coordinates (see the module docstring)
        c_local = sc.centres - self.ref if np.any(self.ref) else sc.centres
        lo, hi = (b - self.ref for b in sc.bounds)
        if sc.n:
            lo = np.minimum(lo, (c_local - sc.radii[:, None]).min(0))
            hi = np.maximum(hi, (c_local + sc.radii[:, None]).max(0))
        extent = hi - lo
        self.scale = scale = frame.local_scale(lo, hi)
        self.pad = PAD * scale
        if self.dtype == np.float32:  # the float32 kernel sees every coordinate rounded (eps32 |x|)
            self.pad = max(self.pad, frame.float32_pad(scale, self.ref))
        hi = np.where(extent > 0, hi, lo + max(self.pad, 1e-300))
        extent = hi - lo
        self.lo, self.hi = lo.astype(float), hi.astype(float)  # local coordinates (world: + ref)
        self.cells = pow2_cells(extent, sc.n / float(np.prod(extent))) if sc.n else np.ones(3, np.int64)
        self.width = extent / self.cells
        self.M = int(M)
        self.D = 6 * self.M * self.M
        self.H = float(h) * float(self.width.max())
        self.tol = 64.0 * float(np.finfo(self.dtype).eps) * (1.0 + scale)
        if self.dtype == np.float32:  # the float32 kernel sees spheres and rays moved by this much
            self.tol += 2.0 * frame.float32_shift(scale, self.ref)
        self.q = self.H / LB_STEPS  # lb quantum: lists are sorted by lb rounded down to a multiple of q
        self.cx, self.cy, self.cz = (np.ascontiguousarray(c_local[:, k]) for k in range(3))
        self.rmax = float(sc.radii.max()) if sc.n else 0.0
        self.dir_axis, self.dir_delta = cell_cones(*all_cells(self.M), self.M)
        self.dir_cos, self.dir_sin = np.cos(self.dir_delta + 1e-9), np.sin(self.dir_delta + 1e-9)
        self._lock = threading.Lock()
        self._tree = None
        if sc.n:
            cKDTree = scipy_spatial("ray classification").cKDTree
            self._tree = cKDTree(c_local)
        # built origin cells: ``row`` per origin cell (-1: not built), per built cell the D + 1 list
        # offsets of its hypercubes into ``pool`` (the lists, sorted by (lb, index)); one tuple, swapped
        # whole, so a reader's snapshot is consistent; ``stamp`` the last use of each cell (the LRU order)
        ncells = int(np.prod(self.cells))
        self._lists = (np.full(ncells, -1, np.int32), np.zeros((0, self.D + 1), np.int64),
                       np.zeros(0, index_dtype(max(sc.n - 1, 0)) if sc.n < 2**16 else np.int32), np.zeros(0, np.uint16))
        self.stamp = np.zeros(ncells, np.int64)
        self._tick = 0
        self.budget = self.list_budget(sc, self.options)
        self._demanded = np.zeros(ncells, bool)  # cells ever built (memory_bytes: their lists' bytes, capped)
        self._demanded_bytes = 0
        self.evictions = 0

    @property
    def row(self):
        return self._lists[0]

    @property
    def offsets(self):
        return self._lists[1]

    @property
    def pool(self):
        return self._lists[2]

    @property
    def keys(self):
        """The lb key of every pool entry (lb = key q - tol, the query's bound without its sqrt)."""
        return self._lists[3]

    # -- geometry --------------------------------------------------------------------------------
    def _cell_boxes(self, oc):
        """Boxes of origin cells (linear ids), grown by the pad: lo, hi (k, 3)."""
        nx, ny, nz = (int(v) for v in self.cells)
        ijk = np.stack([oc // (ny * nz), (oc // nz) % ny, oc % nz], axis=1)
        lo = self.lo + ijk * self.width - self.pad
        return lo, lo + self.width + 2 * self.pad

    def _cell_of_points(self, p):
        ijk = np.floor((p - self.lo) / self.width).astype(np.int64)
        ijk = np.clip(ijk, 0, self.cells - 1)
        return (ijk[:, 0] * self.cells[1] + ijk[:, 1]) * self.cells[2] + ijk[:, 2]

    def _cap_cells(self, w, dist, reach):
        """(pair, direction cell) candidates: the direction cells that may hold a direction of the cap
        {angle(d, w) <= alpha}, alpha = arcsin(reach / dist) (everything if dist <= reach).

        ``w`` (k, 3) is the vector from the origin cell's centre to each sphere's centre, ``dist`` its length
        and ``reach`` = r_j + rb [unit].  Per face of the direction cube the cap's (u, v) ranges are the
        longitude extents arcsin(sin alpha / sin theta) about the two other axes (the whole face range when
        the cap holds a pole).  Returns two int64 arrays (pair index, direction cell); the list is
        conservative: every direction cell meeting the cap is in it (the beam test refines it)."""
        M, k = self.M, w.shape[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            sa = np.where(dist > reach, reach / np.where(dist > 0, dist, 1.0), 1.0)
            wu = np.where(dist[:, None] > 0, w / np.where(dist > 0, dist, 1.0)[:, None], 0.0)
        alpha = np.arcsin(np.minimum(sa, 1.0)) + 1e-9
        every = (dist <= reach) | (alpha >= 0.5 * np.pi)
        pairs, cells = [], []
        if every.any():
            e = np.flatnonzero(every)
            pairs.append(np.repeat(e, self.D))
            cells.append(np.tile(np.arange(self.D), e.size))
        rest = np.flatnonzero(~every)
        wu, alpha = wu[rest], alpha[rest]
        sin_a, cos_reach = np.sin(alpha), np.cos(np.minimum(alpha + FACE_REACH + 1e-9, np.pi))
        q = np.pi / 4
        for face in range(6):
            ax, s = face % 3, (-1.0 if face >= 3 else 1.0)
            a1, a2 = [i for i in range(3) if i != ax]
            sel = np.flatnonzero(s * wu[:, ax] >= cos_reach)  # the cap reaches the face's pyramid
            w_f, sin_f, cos_f = wu[sel], sin_a[sel], np.cos(alpha[sel])
            ranges = []
            for other, third in ((a1, a2), (a2, a1)):  # u = d_a1 / |d_k|: longitude about a2; v: about a1
                rho = np.hypot(w_f[:, ax], w_f[:, other])
                phi = np.arctan2(w_f[:, other], s * w_f[:, ax])
                with np.errstate(divide="ignore", invalid="ignore"):
                    beta = np.arcsin(np.minimum(sin_f / np.where(rho > 0, rho, 1.0), 1.0)) + 1e-9
                full = (sin_f >= rho) | (np.abs(w_f[:, third]) >= cos_f)  # the cap holds a pole
                lo_c = np.full(sel.size, np.inf)
                hi_c = np.full(sel.size, -np.inf)
                for shift in (0.0, 2 * np.pi, -2 * np.pi):
                    lo_s = np.maximum(phi - beta + shift, -q)
                    hi_s = np.minimum(phi + beta + shift, q)
                    ok = lo_s <= hi_s
                    lo_c = np.where(ok, np.minimum(lo_c, lo_s), lo_c)
                    hi_c = np.where(ok, np.maximum(hi_c, hi_s), hi_c)
                lo_c = np.where(full, -q, lo_c)
                hi_c = np.where(full, q, hi_c)
                ranges.append((lo_c, hi_c))
            hit = (ranges[0][0] <= ranges[0][1]) & (ranges[1][0] <= ranges[1][1])
            if not hit.any():
                continue
            sel = sel[hit]
            cols = []
            for lo_c, hi_c in ranges:
                lo_u = np.tan(lo_c[hit]) - 1e-9
                hi_u = np.tan(hi_c[hit]) + 1e-9
                cols.append(np.clip(np.floor((lo_u + 1.0) * (M / 2.0)), 0, M - 1).astype(np.int64))
                cols.append(np.clip(np.floor((hi_u + 1.0) * (M / 2.0)), 0, M - 1).astype(np.int64))
            u0, u1, v0, v1 = cols
            nu, nv = u1 - u0 + 1, v1 - v0 + 1
            cnt = nu * nv
            pr = np.repeat(sel, cnt)
            local = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            nvr = np.repeat(nv, cnt)
            iu = np.repeat(u0, cnt) + local // nvr
            iv = np.repeat(v0, cnt) + local % nvr
            pairs.append(rest[pr])
            cells.append((face * M + iu) * M + iv)
        if not pairs:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(pairs), np.concatenate(cells)

    # -- lazy construction -----------------------------------------------------------------------
    def _build_cells(self, oc: np.ndarray):
        """The hypercube lists of origin cells ``oc`` (unique, none built), all their 6 M^2 direction
        cells at once, in one vectorised pass: (offsets (k, D + 1) into entries, entries, their lb keys).

        One KD-tree ball query per origin cell (radius H + rb + r_max) gives the nearby spheres; those with
        lb <= H get their direction cells from :meth:`_cap_cells` and the beam test (the cell's bounding cone
        meets the cap: angle(a, w) <= alpha + delta, margin 1e-9).  Lists are sorted by (lb key, index), the
        lb key quantised to ``q`` = H / LB_STEPS (:meth:`_store` appends them)."""
        sc, D = self.scene, self.D
        blo, bhi = self._cell_boxes(oc)
        m = (blo + bhi) / 2
        rb = np.linalg.norm(bhi - blo, axis=1) / 2 * (1 + 1e-12)
        found = self._tree.query_ball_point(m, self.H + rb + self.rmax + 2 * self.tol, workers=2)
        counts = np.fromiter(map(len, found), np.int64, count=len(found))
        k = np.repeat(np.arange(oc.size), counts)
        sph = np.fromiter(itertools.chain.from_iterable(found), np.int64, count=int(counts.sum()))
        key, _ = _box_lb(self.cx[sph], self.cy[sph], self.cz[sph], sc.radii[sph], blo[k], bhi[k], self.tol, self.q)
        near = key * self.q - self.tol <= self.H  # lb <= H
        k, sph, key = k[near], sph[near], key[near].astype(np.int64)
        w = np.stack([self.cx[sph], self.cy[sph], self.cz[sph]], axis=1) - m[k]  # local
        dist = np.sqrt(np.einsum("ij,ij->i", w, w))
        reach = sc.radii[sph] + rb[k] + self.tol  # tol: the kernel's rounding may grow a sphere
        pr, dc = self._cap_cells(w, dist, reach)
        # the beam test: the direction cell's bounding cone (axis a, half-angle delta) meets the cap
        # (axis w, half-angle alpha): angle(a, w) <= alpha + delta, with cos(alpha + delta) expanded
        with np.errstate(divide="ignore", invalid="ignore"):
            sa = np.where(dist > reach, reach / np.where(dist > 0, dist, 1.0), 1.0)
        ca = np.sqrt(np.maximum(1.0 - sa * sa, 0.0))
        cosb = np.einsum("ij,ij->i", self.dir_axis[dc], w[pr])
        thr = ca[pr] * self.dir_cos[dc] - sa[pr] * self.dir_sin[dc]  # cos(alpha + delta), alpha + delta < pi
        beam = (dist[pr] <= reach[pr]) | (cosb >= dist[pr] * (thr - 1e-9))
        pr, dc = pr[beam], dc[beam]
        hc = k[pr] * D + dc  # local hypercube id: row of the new cell, direction cell
        order = stable_argsort(key[pr], KEY_MAX + 1)
        order = order[stable_argsort(hc[order], oc.size * D)]
        entries, hc, keys = sph[pr][order], hc[order], key[pr][order].astype(np.uint16)
        offsets = np.zeros((oc.size, D + 1), np.int64)
        offsets[:, 1:] = np.cumsum(np.bincount(hc, minlength=oc.size * D).reshape(oc.size, D), axis=1)
        start = np.r_[0, np.cumsum(offsets[:, -1])[:-1]]
        return offsets + start[:, None], entries, keys

    def _store(self, oc, offsets, entries, keys, keep) -> None:
        """Append the lists of new origin cells ``oc`` (``offsets`` (k, D + 1) into ``entries``), first
        freeing least recently used cells (not in ``keep``) if the lists would pass the budget."""
        row, old_off, pool, old_keys = self._lists
        new = entries.size * (pool.itemsize + 2) + offsets.nbytes
        held = pool.nbytes + old_keys.nbytes + old_off.nbytes
        if held + new > self.budget:
            row, old_off, pool, old_keys = self._evict(held + new - int(EVICT_TO * self.budget), keep)
        rows = old_off.shape[0]
        old_off = np.concatenate([old_off, offsets + pool.size])
        pool = np.concatenate([pool, entries.astype(pool.dtype)])
        old_keys = np.concatenate([old_keys, keys])
        row = row.copy()
        row[oc] = rows + np.arange(oc.size, dtype=np.int32)
        self._lists = (row, old_off, pool, old_keys)  # one swap: readers see a cell only with its lists
        fresh = ~self._demanded[oc]  # first builds only: a cell freed and built again counts once
        self._demanded[oc] = True
        per_cell = (offsets[:, -1] - offsets[:, 0]) * (pool.itemsize + 2) + offsets.shape[1] * 8
        self._demanded_bytes += int(per_cell[fresh].sum())

    def _evict(self, free: int, keep):
        """The lists with the least recently used origin cells (oldest ``stamp`` first, then cell id;
        never those in ``keep``) dropped until ``free`` bytes are freed, compacted."""
        row, offsets, pool, keys = self._lists
        built = np.flatnonzero(row >= 0)
        cand = built[~np.isin(built, keep)]
        r = row[cand]
        size = (offsets[r, -1] - offsets[r, 0]) * (pool.itemsize + 2) + offsets.shape[1] * 8
        order = np.lexsort((cand, self.stamp[cand]))
        drop = cand[order[:int(np.searchsorted(np.cumsum(size[order]), free)) + 1]]
        self.evictions += 1
        live = np.setdiff1d(built, drop)
        r = row[live]
        r = r[np.argsort(r)]  # keep the pool's order
        first, length = offsets[r, 0], offsets[r, -1] - offsets[r, 0]
        new_first = np.cumsum(length) - length
        idx = np.repeat(first - new_first, length) + np.arange(int(length.sum()))
        new_row = np.full(row.size, -1, np.int32)
        inv = np.full(offsets.shape[0], -1, np.int64)
        inv[r] = np.arange(r.size)
        new_row[live] = inv[row[live]]
        return new_row, offsets[r] - (first - new_first)[:, None], pool[idx], keys[idx]

    def _resident(self, oc: np.ndarray, keep=None):
        """(row, offsets, pool) with origin cells ``oc`` built (in groups of BUILD_GROUP cells, each one
        vectorised pass), stamped as used now; ``keep`` (default ``oc``) is never evicted meanwhile."""
        with self._lock:
            self._tick += 1
            self.stamp[oc] = self._tick
            row = self._lists[0]
            new = np.unique(oc[row[oc] < 0])
            keep = np.unique(oc) if keep is None else keep
            for g in range(0, new.size, BUILD_GROUP):
                part = new[g:g + BUILD_GROUP]
                self._store(part, *self._build_cells(part), keep)
            return self._lists

    def hypercube_count(self) -> int:
        """Hypercubes built so far (6 M^2 per origin cell built)."""
        return int(self.offsets.shape[0] * self.D)

    def _structure_arrays(self):
        arrays = [self.row, self.offsets, self.pool, self.keys, self.cx, self.cy, self.cz, self.stamp, self._demanded]
        if self._tree is not None:
            arrays += [self._tree.data, self._tree.indices]
        return arrays

    @property
    def memory_bytes(self) -> int:
        """The fixed arrays plus the lists' share, deterministically: the bytes of every origin cell's
        lists ever built (D + 1 offsets, its entries and their keys), capped at the budget, which the resident lists
        never pass (beyond the cells one query round needs).  It does not depend on how a batch is
        split, on the backend, or on the order the cells were built and freed."""
        fixed = sum(a.nbytes for a in self._structure_arrays()[4:])
        return int(fixed + self.row.nbytes + min(self.budget, self._demanded_bytes))

    def info(self) -> dict:
        out = super().info()
        out.update(hypercubes=self.hypercube_count(), candidates=int(self.pool.size), cells=self.cells.tolist(),
                   width=self.width.tolist(), H=self.H, list_budget=self.budget, evictions=self.evictions)
        return out

    # -- query -----------------------------------------------------------------------------------
    def _intersect(self, rays: Rays, record: list | None = None) -> Hits:
        """``record`` (a one-ray block, :meth:`trace`): the query appends one (region, spheres counted
        in N_I) per leg, region (origin cell, direction cell), or ("scene", every sphere) for a ray
        beyond the pad's cover (the brute force)."""
        m, sc = len(rays), self.scene
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests, steps = np.zeros(m, np.int64), np.zeros(m, np.int64)
        if not sc.n:
            return Hits(best_t, best_i, tests, steps)
        o, d, idx, s, t1, dc = self._first_legs(rays, best_t, best_i, tests, record)
        while idx.size:
            p = np.clip(o[idx] + s[:, None] * d[idx], self.lo, self.hi)
            oc = self._cell_of_points(p)
            row, offsets, pool, keys = self._resident(oc)
            r = row[oc]
            first, end = offsets[r, dc], offsets[r, dc + 1]
            steps[idx] += 1
            leg = None
            if record is not None:
                leg = []
                record.append(((int(oc[0]), int(dc[0])), leg))
            self._scan(rays, idx, s, oc, first, end, pool, keys, best_t, best_i, tests, leg)
            # every sphere hit at t <= s + H is found: continue the others from s + H (inside the box)
            s_next = s + self.H * (1.0 - 1e-9)
            go = (best_t[idx] > s + self.H * (1.0 - 1e-9)) & (s_next <= t1)
            idx, s, t1, dc = idx[go], s_next[go], t1[go], dc[go]
        return Hits(best_t, best_i, tests, steps)

    def _intersect_numba(self, rays: Rays) -> Hits:
        """The whole batch on the compiled legs (core/jit/ray_classification.py), in rounds: every
        waiting ray runs until it is done or meets an origin cell that is not built; those cells are
        built (as many as half the budget holds, by :meth:`_resident`) and the waiting rays resume."""
        m, sc, dt, jit = len(rays), self.scene, self.dtype, self._kernels()
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests, steps = np.zeros(m, np.int64), np.zeros(m, np.int64)
        if not sc.n:
            return Hits(best_t, best_i, tests, steps)
        o, d, idx, s0, t1_in, dc_in = self._first_legs(rays, best_t, best_i, tests)
        s, t1, dc = np.zeros(m), np.zeros(m), np.zeros(m, np.int64)
        s[idx], t1[idx], dc[idx] = s0, t1_in, dc_in
        need = np.full(m, -1, np.int64)
        raw = (rays.origins.astype(dt), rays.directions.astype(dt), sc.centres.astype(dt), sc.radii.astype(dt))
        own = rays.origin_sphere.astype(np.int64)
        o, d = np.ascontiguousarray(o), np.ascontiguousarray(d, dtype=np.float64)
        act = idx
        while act.size:
            with self._lock:
                self._tick += 1
                tick, (row, offsets, pool, keys) = self._tick, self._lists
            jit.legs(act, o, d, *raw, self.cx, self.cy, self.cz, sc.radii, own, dc, s, t1, row, offsets, pool, keys,
                     self.stamp, tick, self.lo, self.hi, self.width, self.cells.astype(np.int64), self.tol,
                     self.q, self.H, PREFILTER, best_t, best_i, tests, steps, need)
            act = act[need[act] >= 0]
            if act.size:
                cells = np.unique(need[act])
                self._resident(cells[:self._cells_per_round()])
        return Hits(best_t, best_i, tests, steps)

    def _cells_per_round(self) -> int:
        """How many new origin cells one round builds: half the budget over the mean bytes of a cell's
        lists so far (before any: the estimate's (horizon + 2)^3 entries per list)."""
        row, offsets, pool, keys = self._lists
        built = offsets.shape[0]
        per = ((pool.nbytes + keys.nbytes + offsets.nbytes) / built if built else
               self.D * (8 + (pool.itemsize + 2) * min(self.scene.n, (float(self.options["horizon"]) + 2) ** 3)))
        return max(1, int(0.5 * self.budget / max(per, 1.0)))

    def _first_legs(self, rays, best_t, best_i, tests, record=None):
        """Where the rays' first legs start: (local origins o, directions d, ids of the rays in the box,
        their leg starts s, box exits t1, direction cells dc); rays beyond the pad's cover are answered
        here by the brute force (their N_I: n)."""
        sc = self.scene
        o, d = rays.origins - self.ref, rays.directions  # local
        grow = self.pad if self.dtype == np.float32 else 0.0  # float32: the padded box (see the grid)
        t0, t1, inbox = clip(o, d, self.lo - grow, self.hi + grow)
        far = frame.far_rays(o, self.scale, ref=self.ref, dtype=self.dtype)
        if far.any():  # beyond the pad's cover: the brute force
            ids = np.flatnonzero(far)
            tests[ids] = frame.brute_force(rays.origins, d, rays.origin_sphere, sc.centres, sc.radii, self.ref,
                                           self.dtype, ids, best_t, best_i)
            inbox &= ~far
            if record is not None:
                record.append(("scene", np.delete(np.arange(sc.n), rays.origin_sphere[0]) if rays.origin_sphere[0] >= 0
                               else np.arange(sc.n)))
        idx = np.flatnonzero(inbox)
        s = np.where(t0[idx] > 0, np.maximum(t0[idx] - self.pad, 0.0), 0.0)  # leg starts
        t1 = t1[idx]
        dc = cell_of(d[idx], self.M)[0]
        return o, d, idx, s, t1, dc

    def _scan(self, rays, idx, s, oc, first, end, pool, keys, best_t, best_i, tests, leg=None) -> None:
        """Rays idx walk their lists [first, end) in chunks of doubling size: entries with
        s + lb <= best hit are tested, a ray retires once its chunk's last lb exceeds its best hit."""
        sc, cen, rad = self.scene, self.scene.centres, self.scene.radii
        off = s * (1.0 - 1e-12)
        act = np.flatnonzero(end > first)
        pos = first[act]
        C = 16
        while act.size:
            for part in range(0, act.size, max(1, CHUNK_PAIRS // C)):
                sub = act[part:part + max(1, CHUNK_PAIRS // C)]
                keep = self._chunk(rays, idx[sub], off[sub], pos[part:part + sub.size], end[sub], C, pool, keys,
                                   best_t, best_i, tests, leg)
                act[part:part + sub.size] = np.where(keep, sub, -1)
            pos = pos + C
            live = act >= 0
            act, pos = act[live], pos[live]
            C = min(2 * C, 256)

    def _chunk(self, rays, ray, off, pos, end, C, pool, keys, best_t, best_i, tests, leg=None):
        """One chunk of C list entries for each ray ``ray``: (rays, C) arrays, one axis at a time."""
        sc = self.scene
        ent = pos[:, None] + np.arange(C)[None, :]
        valid = ent < end[:, None]
        at = np.minimum(ent, end[:, None] - 1)
        sph = pool[at].astype(np.intp)
        cx, cy, cz, r = self.cx[sph], self.cy[sph], self.cz[sph], sc.radii[sph]
        lb = keys[at] * self.q - self.tol  # the build's _box_lb for the leg's cell: key q - tol
        lb += off[:, None]
        bt = best_t[ray]
        go = valid & (lb <= bt[:, None]) & (sph != rays.origin_sphere[ray][:, None])
        o, d = rays.origins[ray], rays.directions[ray]
        ol = o - self.ref  # the pre-filter on local coordinates (cx: local), the kernel on raw ones
        fx, fy, fz = ol[:, 0:1] - cx, ol[:, 1:2] - cy, ol[:, 2:3] - cz
        b = fx * d[:, 0:1]
        b += fy * d[:, 1:2]
        b += fz * d[:, 2:3]
        ff = fx * fx
        ff += fy * fy
        ff += fz * fz
        rr = r * r
        # line pre-filter: the kernel's disc = r^2 - |f + b d|^2 ~ r^2 - ff + b^2 (b here is -kernel's b),
        # and a hit needs the far root -b + sqrt(disc) > 0, so b < r; margins 1e-10 relative plus tol
        # (the kernel's dtype: in float32 its rounding grows a sphere by ~eps32 |f|)
        nf = np.sqrt(ff) + r
        hit = go & (rr - ff + b * b >= -(1e-10 * (ff + rr) + 2.0 * self.tol * nf)) & (b <= r + 1e-10 * nf + self.tol)
        rows, cols = np.nonzero(hit)
        T = np.full(sph.shape, np.inf)
        if rows.size:
            c = sc.centres[sph[rows, cols]]
            T[rows, cols] = pair_hits(o[rows], d[rows], c, r[rows, cols], self.dtype)
        tmin = T.min(axis=1)
        imin = np.where(T == tmin[:, None], sph, np.iinfo(np.intp).max).min(axis=1)
        bi = best_i[ray]
        better = np.isfinite(tmin) & ((tmin < bt) | ((tmin == bt) & (imin < bi)))
        bt = np.where(better, tmin, bt)
        best_t[ray], best_i[ray] = bt, np.where(better, imin, bi)
        counted = go & (lb <= bt[:, None])
        tests[ray] += np.count_nonzero(counted, axis=1)
        if leg is not None:  # a one-ray block: the row's counted spheres, in list order
            leg.extend(sph[counted].tolist())
        return (pos + C < end) & (lb[:, -1] <= bt)

    def trace(self, origin, direction, origin_sphere: int = -1) -> Trace:
        """One region per leg, the hypercube (origin cell, direction cell) whose list the leg walked,
        with the spheres of it counted in N_I, as :meth:`_intersect` records them on the one-ray block."""
        rays = self._trace_ray(origin, direction, origin_sphere)
        legs: list = []
        h = self._intersect(rays, record=legs)
        return Trace("lists", [region for region, _ in legs], [list(map(int, x)) for _, x in legs],
                     int(h.index[0]), float(h.t[0]), int(h.steps[0]))
