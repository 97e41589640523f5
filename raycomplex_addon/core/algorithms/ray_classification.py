"""Ray classification (Arvo and Kirk 1987, "Fast ray tracing by ray classification"; section 4 and
Table 5 of the paper: "r = 1, a in [1, 2] rho^(-1/3)", lists "built in a lazy evaluation fashion").

A ray is a point of 5D ray space: its origin cell (the uniform grid's pow2 cells, :func:`grid.pow2_cells`)
and its direction cell (:mod:`direction_cube`, ``M`` x ``M`` per face).  Each of the fixed hypercubes
lists, sorted by a lower bound lb_j of the hit distance, the spheres that can meet its beam within
the horizon H = ``horizon`` x a; lists are built lazily, per origin cell.  A ray walks its list, then
continues with a new leg at s + H while its best hit lies beyond the leg.

Invariants: every list is conservative (each sphere hit at t in [s, s + H] is on it), so answers equal
the brute force's; N_I per leg is the sequential count (entries with s + lb_j <= t*; with ``mailbox``
not those on the list of the ray's previous leg, all tested then), ``steps`` the legs; cells, beams
and lists are local to ``ref`` (:mod:`geometry.frame`).  Lengths in the scene's unit, angles in
radians.  The list criterion (+ - * / sqrt and comparisons only, so both backends make the same
lists), sort keys, float32 pads, memory and cost against Table 5: docs/algorithms/ray_classification.md.
"""
from __future__ import annotations

import sys
import threading

import numpy as np

from .. import memory
from ..accelerator import Accelerator, Hits, Option, Trace, parse_bool, parse_bytes, positive_float, positive_int, register
from ..geometry.direction_cube import all_cells, cell_cones, cell_of, rect_cones
from .grid import PAD, index_dtype, pow2_cells, stable_argsort
from ..geometry import frame
from ..geometry.kernel import pair_hits
from ..model.rays import Rays
from ..geometry.slab import clip
from ..jit import runtime as jit_runtime

CHUNK_PAIRS = 1 << 19  # (ray, entry) pairs per query chunk
MIN_HORIZON, MAX_HORIZON = 0.1, 64.0  # [origin-cell widths] see the ``horizon`` option
MAX_M = 64  # 6 M^2 = 24576 direction cells per origin cell at most
LB_STEPS = 65000  # lb quantum q = H / LB_STEPS
KEY_MAX = 0xFFFF  # sort keys 0 .. KEY_MAX: one 16-bit radix pass
BUDGET_PER_SPHERE, MIN_BUDGET = 4096, 64 << 20  # [bytes] the default list budget (Table 5: ~2.4 KB per sphere)
BUILD_GROUP = 256  # origin cells built per vectorised pass (bounds the build's temporaries)
EVICT_TO = 0.95  # an eviction frees the least recently used cells down to this share of the budget (0.75: a
# cyclic batch of volume rays, lists 1.3x the budget, rebuilt 60 % of the cells a block; 0.95: 37 %)
LEG_GRAIN = 2048  # rays per chunk of the compiled walk (at least n / 64: a chunk zeroes n mailbox stamps)
_ARG = sys.getrefcount(object())  # what getrefcount adds for its argument (1 on CPython 3.11; tests check)
BUILD_GRAIN = 8  # origin cells per chunk of the compiled build (a cell's lists: ~0.25 ms at n = 20,000)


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


def _bounding_ball(blo, bhi):
    """Centre m (k, 3) and radius rb (k,) of the balls around boxes [blo, bhi], rb padded by 1e-12
    relative; the sum of squares in a fixed order (the compiled build's)."""
    e = bhi - blo
    rb = np.sqrt((e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1]) + e[:, 2] * e[:, 2]) / 2 * (1 + 1e-12)
    return (blo + bhi) / 2, rb


def beam_passes(axis, cos_d, sin_d, wx, wy, wz, dist, sa, ca):
    """The beam test (the ray coherence theorem's cone, section 4): may a ray leaving the ball
    (m, rb) with direction in the cone (unit ``axis`` (k, 3), half-angle delta given by cos_d, sin_d)
    hit the ball (m + w, r)?  sa = sin alpha = (r + rb) / |w| (< 1: the balls are apart), ca = cos
    alpha, dist = |w|: kept iff angle(axis, w) <= alpha + delta, compared as cosines with
    cos(alpha + delta) = ca cos_d - sa sin_d (alpha < pi / 2 and delta < pi / 2) and a margin 1e-9.
    Correctly rounded operations only, in a fixed order (the compiled build's)."""
    cosb = (axis[..., 0] * wx + axis[..., 1] * wy) + axis[..., 2] * wz
    thr = ca * cos_d - sa * sin_d
    return cosb >= dist * (thr - 1e-9)


def beam_deep(axis, cos_d, sin_d, wx, wy, wz, dist, sa, ca):
    """Whether the cap (axis w, half-angle alpha; as :func:`beam_passes`) holds the whole cone (axis,
    delta): alpha >= delta and angle(axis, w) <= alpha - delta, cos(alpha - delta) = ca cos_d + sa
    sin_d, with the margin 1e-9 on the strict side.  Then the direction cell is on the list without
    asking its quarters (every direction of it meets the sphere's ball)."""
    cosb = (axis[..., 0] * wx + axis[..., 1] * wy) + axis[..., 2] * wz
    return (sa >= sin_d) & (cosb >= dist * ((ca * cos_d + sa * sin_d) + 1e-9))


def _direction_tables(M: int):
    """The beam test's cone tables, made once with NumPy's trigonometry and then only read: per direction
    cell its bounding cone, the cones of its 2 x 2 quarters and of the 2 x 2 sub-rectangles of each
    quarter (the cell's 4 x 4 grid): axes (D, 3), (D, 4, 3), (D, 4, 4, 3) and the cos and sin of each
    half-angle plus 1e-9 ((D,), (D, 4), (D, 4, 4)).  The cones of a level cover the cell."""
    face, iu, iv = all_cells(M)
    axis, delta = cell_cones(face, iu, iv, M)
    D, h = axis.shape[0], 2.0 / M
    q_axis, q_delta = np.empty((D, 4, 3)), np.empty((D, 4))
    s_axis, s_delta = np.empty((D, 4, 4, 3)), np.empty((D, 4, 4))
    for qa in range(2):
        for qb in range(2):
            u0, v0 = -1.0 + h * iu + qa * (h / 2), -1.0 + h * iv + qb * (h / 2)
            q_axis[:, 2 * qa + qb], q_delta[:, 2 * qa + qb] = rect_cones(face, u0, v0, u0 + h / 2, v0 + h / 2)
            for sa in range(2):
                for sb in range(2):
                    u1, v1 = u0 + sa * (h / 4), v0 + sb * (h / 4)
                    s_axis[:, 2 * qa + qb, 2 * sa + sb], s_delta[:, 2 * qa + qb, 2 * sa + sb] = rect_cones(
                        face, u1, v1, u1 + h / 4, v1 + h / 4)
    return tuple(np.ascontiguousarray(x) for x in (axis, np.cos(delta + 1e-9), np.sin(delta + 1e-9),
                                                    q_axis, np.cos(q_delta + 1e-9), np.sin(q_delta + 1e-9),
                                                    s_axis, np.cos(s_delta + 1e-9), np.sin(s_delta + 1e-9)))


@register
class RayClassification(Accelerator):
    name = "ray_classification"
    OPTIONS = {
        "M": Option(3, positive_int(MAX_M), "direction cells per face side (6 M^2 direction cells per origin cell)"),
        # a ray crossing the box takes up to sqrt(3) N_axis / horizon legs (one vectorised round
        # each): below MIN_HORIZON the legs, not the lists, cost the time (1e-4: 11 s, 1e-9: forever)
        # 1 cell width: Table 5's N_I and memory at c = 0.5 and 5 %, and the fastest (2 was the default
        # until issue 13's third pass: N_I 15-25 % above Table 5, 1.6x its memory; docs/algorithms)
        "horizon": Option(1.0, positive_float(MIN_HORIZON, MAX_HORIZON),
                          "beam length H in origin-cell widths: lists hold the spheres with lb <= H"),
        "list_budget": Option(None, parse_bytes, "bytes the built lists may hold before the least recently used "
                                                 "origin cells are freed (default: 4 KiB per sphere, at least 64 MiB)"),
        "mailbox": Option(True, parse_bool, "a sphere on the list of the ray's previous leg is not tested or "
                                            "counted again"),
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
        """The sphere buckets and the centres' copies (28 bytes per sphere, counted as 64), per origin
        cell its row, stamp, flag and bucket start (21 bytes each, counted as 12 per sphere: about n / 2
        cells or fewer, the paper's resolution) and, for the hypercubes built on demand, the
        offsets of D = 6 M^2 lists per origin cell, counted for about n / 2 built cells (a volume
        ray batch meets most cells; the lists then hold about a sphere each)."""
        n = scene.n
        D = 6 * int(opt["M"]) ** 2
        cells = max(float(n), 1.0)
        built = cells / 2.0 + 1.0
        lists = built * D * (8 + 2 * cls._entries_per_list(scene, opt))
        return int(64 * n + 12 * cells + min(lists, cls.list_budget(scene, opt)))

    @staticmethod
    def _entries_per_list(scene, opt) -> float:
        """About a sphere per origin cell within a list's reach: (horizon + 2 + 2 r_max / a)^3 cells,
        a >= (V / n)^(1/3) the cell width (so the radii count where spheres are large against the
        cells: c = 50 %), at most n."""
        n = scene.n
        if n == 0:
            return 0.0
        lo, hi = scene.bounds
        a = max(float(np.prod(np.maximum(hi - lo, 0.0))) / n, 0.0) ** (1 / 3)
        grow = 2.0 * float(scene.radii.max()) / a if a > 0 else 0.0
        return float(min(n, (float(opt["horizon"]) + 2.0 + grow) ** 3))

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
        self.cones = _direction_tables(self.M)  # the beam test's cone tables (cell, quarters, sixteenths)
        self._jit_cones = None  # the same tables as the compiled build reads them (:meth:`_compiled_cones`)
        self._lock = threading.Lock()
        # the candidates' search reach beyond a cell's padded box: lb <= H needs box distance - r
        # < H + tol + q (the key's floor), so a centre within H + r_max + tol + 2 q, padded
        self.reach = (self.H + self.rmax + self.tol + 2 * self.q) * (1 + 1e-9) + self.tol
        # the spheres bucketed by the origin cell holding their centre (in index order per cell):
        # ``border`` the sphere ids, ``bstart`` (cells + 1) each cell's first
        ncells = int(np.prod(self.cells))
        bucket = self._cell_of_points(c_local) if sc.n else np.zeros(0, np.int64)
        self.border = np.argsort(bucket, kind="stable").astype(np.int32)
        self.bstart = np.r_[0, np.cumsum(np.bincount(bucket, minlength=ncells))].astype(np.int64)
        # built origin cells: ``row`` per origin cell (-1: not built), per built cell the D + 1 list
        # offsets of its hypercubes into ``pool`` (the lists, sorted by (lb, index)); one tuple, swapped
        # whole, so a reader's snapshot is consistent; ``stamp`` the last use of each cell (the LRU order)
        # (the buffers ``_off_buf``, ``_pool_buf``, ``_keys_buf`` have spare room, the tuple holds views)
        self._pool_buf = np.zeros(0, index_dtype(max(sc.n - 1, 0)) if sc.n < 2**16 else np.int32)
        self._keys_buf, self._off_buf = np.zeros(0, np.uint16), np.zeros((0, self.D + 1), np.int64)
        self._lists = (np.full(ncells, -1, np.int32), self._off_buf, self._pool_buf, self._keys_buf)
        self.stamp = np.zeros(ncells, np.int64)
        self._tick = 0
        self.budget = self.list_budget(sc, self.options)
        self._demanded = np.zeros(ncells, bool)  # cells ever built (memory_bytes: their lists' bytes, capped)
        self._demanded_bytes = 0
        self.evictions = 0
        self.fresh_compactions = 0  # evictions compacted into fresh buffers (a reader held the lists)
        self.rebuilt = 0  # cells built again after an eviction freed them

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

    def _candidate_range(self, blo, bhi):
        """Per axis the first and last bucket (origin cell) whose centres may lie within the search
        reach R of boxes [blo, bhi] (k, 3): the bucket formula of :meth:`_cell_of_points` applied to
        blo - R and bhi + R, so (the formula being monotone) every centre within R is in range."""
        first = np.clip(np.floor((blo - self.reach - self.lo) / self.width).astype(np.int64), 0, self.cells - 1)
        last = np.clip(np.floor((bhi + self.reach - self.lo) / self.width).astype(np.int64), 0, self.cells - 1)
        return first, last

    def _candidates(self, blo, bhi):
        """(box, sphere) pairs: every sphere whose centre's bucket lies in the boxes' candidate range
        (:meth:`_candidate_range`), per box in bucket order; a superset of the spheres with lb <= H."""
        first, last = self._candidate_range(blo, bhi)
        span = last - first + 1
        cnt = span.prod(axis=1)
        box = np.repeat(np.arange(blo.shape[0]), cnt)
        local = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        sy, sz = span[box, 1], span[box, 2]
        bi = first[box, 0] + local // (sy * sz)
        bj = first[box, 1] + (local // sz) % sy
        bk = first[box, 2] + local % sz
        bucket = (bi * self.cells[1] + bj) * self.cells[2] + bk
        start = self.bstart[bucket]
        size = self.bstart[bucket + 1] - start
        pair_box = np.repeat(box, size)
        at = np.repeat(start - (np.cumsum(size) - size), size) + np.arange(int(size.sum()))
        return pair_box, self.border[at].astype(np.int64)

    # -- lazy construction -----------------------------------------------------------------------
    def _build_cells(self, oc: np.ndarray):
        """The hypercube lists of origin cells ``oc`` (unique, none built), all their 6 M^2 direction
        cells at once, in one vectorised pass: (offsets (k, D + 1) into entries, entries, their lb keys).

        The candidates (:meth:`_candidates`) with lb <= H (:func:`_box_lb`) enter a direction cell's
        list when the beam test passes (:func:`beam_passes`: the cap of directions from the cell's
        bounding ball meets the direction cell's bounding cone, and either holds it whole
        (:func:`beam_deep`) or meets a quarter's cone and a sixteenth's in that quarter).  Lists
        are sorted by (lb key, index), the key quantised to ``q`` = H / LB_STEPS (:meth:`_store`
        appends them).  Only + - * / sqrt, floor and comparisons on the precomputed cone tables: the
        compiled build (core/jit/ray_classification.py) makes the same lists bit for bit."""
        sc, D = self.scene, self.D
        blo, bhi = self._cell_boxes(oc)
        m, rb = _bounding_ball(blo, bhi)
        k, sph = self._candidates(blo, bhi)
        key, _ = _box_lb(self.cx[sph], self.cy[sph], self.cz[sph], sc.radii[sph], blo[k], bhi[k], self.tol, self.q)
        near = key * self.q - self.tol <= self.H  # lb <= H
        k, sph, key = k[near], sph[near], key[near].astype(np.int64)
        wx, wy, wz = self.cx[sph] - m[k, 0], self.cy[sph] - m[k, 1], self.cz[sph] - m[k, 2]  # local
        dist = np.sqrt((wx * wx + wy * wy) + wz * wz)
        reach = sc.radii[sph] + rb[k] + self.tol  # tol: the kernel's rounding may grow a sphere
        with np.errstate(divide="ignore", invalid="ignore"):
            sa = np.where(dist > reach, reach / np.where(dist > 0, dist, 1.0), 1.0)  # sin alpha
        ca = np.sqrt(np.maximum(1.0 - sa * sa, 0.0))
        overlap = dist <= reach
        cell_a, cell_c, cell_s, quad_a, quad_c, quad_s, sub_a, sub_c, sub_s = self.cones
        prs, dcs = [], []
        step = max(1, (1 << 20) // D)  # (pair, direction cell) combinations per pass
        for p0 in range(0, sph.size, step):
            pr = np.repeat(np.arange(p0, min(p0 + step, sph.size)), D)
            dc = np.tile(np.arange(D), pr.size // D)
            keep = overlap[pr] | beam_passes(cell_a[dc], cell_c[dc], cell_s[dc], wx[pr], wy[pr], wz[pr],
                                             dist[pr], sa[pr], ca[pr])
            pr, dc = pr[keep], dc[keep]
            member = overlap[pr] | beam_deep(cell_a[dc], cell_c[dc], cell_s[dc], wx[pr], wy[pr], wz[pr],
                                             dist[pr], sa[pr], ca[pr])
            todo = np.flatnonzero(~member)  # the cell's cone passed: a quarter's cone and one of its sixteenths' too
            for qd in range(4):
                c, p = dc[todo], pr[todo]
                cand = todo[beam_passes(quad_a[c, qd], quad_c[c, qd], quad_s[c, qd], wx[p], wy[p], wz[p],
                                        dist[p], sa[p], ca[p])]
                for j in range(4):
                    c, p = dc[cand], pr[cand]
                    ok = beam_passes(sub_a[c, qd, j], sub_c[c, qd, j], sub_s[c, qd, j], wx[p], wy[p], wz[p],
                                     dist[p], sa[p], ca[p])
                    member[cand[ok]] = True
                    cand = cand[~ok]
                todo = todo[~member[todo]]
            prs.append(pr[member])
            dcs.append(dc[member])
        pr = np.concatenate(prs) if prs else np.zeros(0, np.int64)
        dc = np.concatenate(dcs) if dcs else np.zeros(0, np.int64)
        hc = k[pr] * D + dc  # local hypercube id: row of the new cell, direction cell
        order = np.lexsort((sph[pr], key[pr], hc))
        entries, hc, keys = sph[pr][order], hc[order], key[pr][order].astype(np.uint16)
        offsets = np.zeros((oc.size, D + 1), np.int64)
        offsets[:, 1:] = np.cumsum(np.bincount(hc, minlength=oc.size * D).reshape(oc.size, D), axis=1)
        start = np.r_[0, np.cumsum(offsets[:, -1])[:-1]]
        return offsets + start[:, None], entries, keys

    def _compiled_cones(self):
        """The cone tables as the compiled build reads them: the cell's and the quarters' as
        :func:`_direction_tables` makes them, the sixteenths' as one (D, 5, 16) table (the axes' x,
        y, z, the cos and the sin per sixteenth, in rows: one straight loop over 16 columns); the same
        numbers, made once."""
        if self._jit_cones is None:
            cell_a, cell_c, cell_s, quad_a, quad_c, quad_s, sub_a, sub_c, sub_s = self.cones
            D = cell_c.shape[0]
            sub_t = np.concatenate([sub_a.reshape(D, 16, 3), sub_c.reshape(D, 16, 1), sub_s.reshape(D, 16, 1)], axis=2)
            cell_t = np.concatenate([cell_a.T, cell_c[None], cell_s[None]], axis=0)
            self._jit_cones = (np.ascontiguousarray(cell_t), quad_a, quad_c, quad_s,
                               np.ascontiguousarray(sub_t.transpose(0, 2, 1)))
        return self._jit_cones

    def _build_cells_numba(self, oc: np.ndarray, out=None):
        """:meth:`_build_cells` compiled, parallel over origin cells, in three passes (the near
        candidates' count; their order and a mask of direction cells per candidate; the entries): the
        same lists, bit for bit.  ``out`` (a callable (offsets, total) -> (entries, keys, base)): the
        entries are written straight into its arrays from ``base`` and the offsets shifted by it (the
        store's buffers, :meth:`_room`); else new arrays from 0 are returned."""
        jit, D = self._kernels(), self.D
        oc = np.ascontiguousarray(oc, dtype=np.int64)
        geo = (self.lo, self.width, self.cells.astype(np.int64), self.pad, self.reach, self.cx, self.cy, self.cz,
               np.ascontiguousarray(self.scene.radii, dtype=np.float64), self.bstart, self.border, self.tol, self.q, self.H)
        nnear = np.zeros(oc.size, np.int64)
        jit_runtime.parallel_for(jit.near_counts, oc.size, oc, *geo, nnear, grain=64)
        near_off = np.r_[0, np.cumsum(nnear)].astype(np.int64)
        W = (D + 63) // 64
        near, mask = np.empty(int(near_off[-1]), np.int64), np.zeros(int(near_off[-1]) * W, np.uint64)
        # the candidates' sphere ids in int32 whatever the pool's dtype (scratch, freed with the round):
        # one compiled ``classify`` for every scene (uint16 below 65,536 spheres was a second signature,
        # 1.1-1.7 CPU-s of compile in a process meeting both sizes)
        near_sph, near_key = np.empty(near.size, np.int32), np.empty(near.size, np.uint16)
        counts = np.zeros((oc.size, D), np.int64)
        jit_runtime.parallel_for(jit.classify, oc.size, oc, *geo, *self._compiled_cones(), near_off, near, near_sph, near_key,
                                 mask, counts, grain=BUILD_GRAIN)
        del near
        offsets = np.zeros((oc.size, D + 1), np.int64)
        offsets[:, 1:] = np.cumsum(counts, axis=1)
        start = np.r_[0, np.cumsum(offsets[:, -1])[:-1]]
        offsets += start[:, None]
        total = int(offsets[-1, -1]) if oc.size else 0
        if out is None:
            entries, keys, base = np.empty(total, self.pool.dtype), np.empty(total, np.uint16), 0
        else:
            entries, keys, base = out(offsets, total)
            offsets += base
        jit_runtime.parallel_for(jit.fill, oc.size, near_off, near_sph, near_key, mask, offsets, entries, keys,
                                 grain=BUILD_GRAIN)
        return offsets, entries, keys

    def _store(self, oc, offsets, entries, keys, keep) -> None:
        """Append the lists of new origin cells ``oc`` (``offsets`` (k, D + 1) into ``entries``)."""
        pool, ks, base = self._room(oc, offsets, entries.size, keep)
        pool[base:base + entries.size], ks[base:base + entries.size] = entries, keys
        self._commit(oc, offsets + base)

    def _room(self, oc, offsets, total, keep):
        """Room for ``total`` new entries and the offsets of cells ``oc``, first freeing least recently
        used cells (not in ``keep``) if the lists would pass the budget: (pool buffer, keys buffer,
        where the new entries go).  The buffers have spare capacity (grown by doubling), so an append
        copies nothing."""
        row, old_off, pool, old_keys = self._lists
        new = total * (pool.itemsize + 2) + offsets.nbytes
        held = pool.nbytes + old_keys.nbytes + old_off.nbytes
        del row, old_off, pool, old_keys  # no views of ours while _evict asks whether a reader holds one
        if held + new > self.budget:
            self._evict(held + new - int(EVICT_TO * self.budget), keep)
        pool, off = self._lists[2], self._lists[1]
        self._grow(pool.size + total, off.shape[0] + oc.size)
        return self._pool_buf, self._keys_buf, pool.size

    def _buffers(self):
        """The buffers an eviction compacts into (pool, keys, offsets): the lists' own, moved in place,
        when no reader holds them; else fresh ones of the same capacity, and a reader keeps its old
        lists intact (untouched room of a fresh buffer costs no memory, the move touches its pages
        once).  A reader holds the ``_lists`` tuple, its views (unpacked) or views of those (slices,
        whose base is the buffer): ``sys.getrefcount`` of each against our own references (the
        tuple's attribute, the tuple's items, the buffers' attributes and the views' bases).  Readers
        take ``_lists`` under ``_lock``, which the caller holds, so none starts meanwhile."""
        lists = self._lists
        # no loops here: a loop's tuple and variable would hold references too
        free = (sys.getrefcount(lists) <= 2 + _ARG  # the attribute, the local
                and sys.getrefcount(lists[1]) <= 1 + _ARG and sys.getrefcount(lists[2]) <= 1 + _ARG
                and sys.getrefcount(lists[3]) <= 1 + _ARG  # the tuple (a view that is the buffer fails)
                and sys.getrefcount(self._off_buf) <= 2 + _ARG  # the attribute, the view's base
                and sys.getrefcount(self._pool_buf) <= 2 + _ARG and sys.getrefcount(self._keys_buf) <= 2 + _ARG)
        del lists
        if free:
            return self._pool_buf, self._keys_buf, self._off_buf
        self.fresh_compactions += 1
        return (np.empty_like(self._pool_buf), np.empty_like(self._keys_buf), np.empty_like(self._off_buf))

    def _grow(self, entries: int, rows: int) -> None:
        """Buffers with room for ``entries`` list entries and ``rows`` offset rows (doubling; the old
        buffers stay as they are for readers holding them)."""
        row, off, pool, keys = self._lists
        if entries > self._pool_buf.size:  # at first the budget's worth: untouched room costs no memory
            # ... but never more than the memory limit, nor than lists holding every sphere could need
            # (a budget far above either is refused by no estimate, and was allocated whole)
            room = min(self.budget, memory.limit(self.options["max_memory"])) // (pool.itemsize + 2) + 1
            room = min(room, self.stamp.size * self.D * max(self.scene.n, 1))
            cap = max(entries, 2 * self._pool_buf.size, room)
            self._pool_buf, self._keys_buf = np.empty(cap, pool.dtype), np.empty(cap, np.uint16)
            self._pool_buf[:pool.size], self._keys_buf[:pool.size] = pool, keys
        if rows > self._off_buf.shape[0]:  # rows <= origin cells between evictions
            cap = min(max(rows, 2 * self._off_buf.shape[0], 16), max(rows, self.row.size))
            self._off_buf = np.empty((cap, self.D + 1), np.int64)
            self._off_buf[:off.shape[0]] = off

    def _commit(self, oc, offsets) -> None:
        """Publish the cells ``oc``, whose lists (``offsets`` (k, D + 1), positions in the buffers) are
        written: one swap of the tuple, so readers see a cell only with its lists."""
        row, old_off, pool, old_keys = self._lists
        rows = old_off.shape[0]
        size = int(offsets[-1, -1]) if oc.size else pool.size
        self._off_buf[rows:rows + oc.size] = offsets
        row = row.copy()
        row[oc] = rows + np.arange(oc.size, dtype=np.int32)
        self._lists = (row, self._off_buf[:rows + oc.size], self._pool_buf[:size], self._keys_buf[:size])
        fresh = ~self._demanded[oc]  # first builds only: a cell freed and built again counts once
        self.rebuilt += int(oc.size - np.count_nonzero(fresh))
        self._demanded[oc] = True
        per_cell = (offsets[:, -1] - offsets[:, 0]) * (pool.itemsize + 2) + offsets.shape[1] * 8
        self._demanded_bytes += int(per_cell[fresh].sum())

    def _evict(self, free: int, keep) -> None:
        """Drop the least recently used origin cells (oldest ``stamp`` first, then cell id; never those in
        ``keep``) until ``free`` bytes are freed, and compact the lists: the kept cells' segments move
        down in pool order (:meth:`_buffers`: in place unless a reader holds the lists; NumPy slices per
        run of adjacent kept cells, both backends), with no index over the entries."""
        row, offsets, pool, keys = self._lists
        built = np.flatnonzero(row >= 0)
        cand = built[~np.isin(built, keep)]
        r = row[cand]
        size = (offsets[r, -1] - offsets[r, 0]) * (pool.itemsize + 2) + offsets.shape[1] * 8
        order = np.lexsort((cand, self.stamp[cand]))
        drop = cand[order[:int(np.searchsorted(np.cumsum(size[order]), free)) + 1]]
        self.evictions += 1
        live = np.setdiff1d(built, drop)
        r = np.sort(row[live])  # the kept rows in the pool's order
        first, length = offsets[r, 0], offsets[r, -1] - offsets[r, 0]
        to = np.cumsum(length) - length
        new_off = offsets[r] - (first - to)[:, None]  # a copy: safe to write into the offsets' buffer
        new_row = np.full(row.size, -1, np.int32)
        inv = np.full(offsets.shape[0], -1, np.int64)
        inv[r] = np.arange(r.size)
        new_row[live] = inv[row[live]]
        total = int(length.sum())
        del row, offsets, pool, keys
        out_pool, out_keys, out_off = self._buffers()
        src_pool, src_keys = self._pool_buf, self._keys_buf
        inplace = out_pool is src_pool  # then the cells before the first freed one stay where they are
        # one slice per run of cells adjacent in the pool: a run's move is one memmove (overlap-safe),
        # 3x faster than an element loop (the compiled ``compact`` of issue 13's fifth pass: 30 ms a call
        # in Table 5's M = 5 rows, and 0.65 CPU-s of compile on a structure's first eviction)
        if r.size:
            brk = np.flatnonzero(first[1:] != first[:-1] + length[:-1]) + 1
            for g0, g1 in zip(np.r_[0, brk].tolist(), np.r_[brk, r.size].tolist()):
                f, t, e = int(first[g0]), int(to[g0]), int(to[g1 - 1] + length[g1 - 1])
                if f != t or not inplace:
                    out_pool[t:e], out_keys[t:e] = src_pool[f:f + e - t], src_keys[f:f + e - t]
        out_off[:r.size] = new_off
        self._pool_buf, self._keys_buf, self._off_buf = out_pool, out_keys, out_off
        self._lists = (new_row, out_off[:r.size], out_pool[:total], out_keys[:total])

    def _resident(self, oc: np.ndarray, keep=None):
        """(row, offsets, pool) with origin cells ``oc`` built (in groups of BUILD_GROUP cells, each one
        vectorised pass), stamped as used now; ``keep`` (default ``oc``) is never evicted meanwhile."""
        with self._lock:
            self._tick += 1
            self.stamp[oc] = self._tick
            row = self._lists[0]
            new = np.unique(oc[row[oc] < 0])
            keep = np.unique(oc) if keep is None else keep
            group = new.size if self.backend == "numba" else BUILD_GROUP  # compiled: no big temporaries
            for g in range(0, new.size, max(group, 1)):
                part = new[g:g + group]
                if self.backend == "numba":  # written straight into the buffers
                    self._commit(part, self._build_cells_numba(
                        part, lambda off, total: self._room(part, off, total, keep))[0])
                else:
                    self._store(part, *self._build_cells(part), keep)
            return self._lists

    def hypercube_count(self) -> int:
        """Hypercubes built so far (6 M^2 per origin cell built)."""
        return int(self.offsets.shape[0] * self.D)

    def _structure_arrays(self):
        return [self.row, self.offsets, self.pool, self.keys, self.cx, self.cy, self.cz, self.stamp, self._demanded,
                self.border, self.bstart]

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
        seen = None  # mailbox: ray * n + sphere of the previous leg's lists, sorted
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
            self._scan(rays, idx, s, oc, first, end, pool, keys, best_t, best_i, tests, leg, seen)
            # every sphere hit at t <= s + H is found: continue the others from s + H (inside the box)
            s_next = s + self.H * (1.0 - 1e-9)
            go = (best_t[idx] > s + self.H * (1.0 - 1e-9)) & (s_next <= t1)
            if self.options["mailbox"]:
                cnt = end[go] - first[go]
                at = np.repeat(first[go] - (np.cumsum(cnt) - cnt), cnt) + np.arange(int(cnt.sum()))
                seen = np.sort(np.repeat(idx[go], cnt) * sc.n + pool[at])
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
        orig = np.ascontiguousarray(rays.origins, dtype=np.float64)
        d = np.ascontiguousarray(rays.directions, dtype=np.float64)
        grow = self.pad if dt == np.float32 else 0.0  # float32: the padded box (see the grid)
        s, t1, dc = np.empty(m), np.empty(m), np.empty(m, np.int64)
        far, inbox = np.empty(m, bool), np.empty(m, bool)
        world_at = 2.0 * (float(np.max(np.abs(self.ref))) + self.scale) if dt == np.float32 else 0.0  # frame.far_rays
        jit_runtime.parallel_for(jit.first_legs, m, orig, self.ref, d, self.lo - grow, self.hi + grow, self.pad,
                                 self.M, frame.FAR * self.scale, world_at, far, s, t1, dc, inbox, grain=1 << 14)
        self._brute(rays, far, best_t, best_i, tests)
        need = np.empty(m, np.int64)
        # the exact test's raw rays and spheres: float64 ones, or float32 copies (one kernel signature
        # serves both dtypes; the unused arrays are empty)
        single = dt == np.float32
        none32, none64 = np.empty((0, 3), np.float32), np.empty((0, 4))
        raw = ((none64,) + (np.ascontiguousarray(rays.origins, dtype=dt), np.ascontiguousarray(rays.directions, dtype=dt),
                            self._spheres(dt), True) if single else
               (self._spheres(dt), none32, none32, none64.astype(np.float32), False))
        own = rays.origin_sphere.astype(np.int64, copy=False)
        act = np.flatnonzero(inbox)
        cells = self.cells.astype(np.int64)
        mailbox = bool(self.options["mailbox"])
        prev = np.full(m, -1, np.int64)  # each ray's last origin cell (the mailbox's list)
        while act.size:
            with self._lock:
                self._tick += 1
                tick, (row, offsets, pool, keys) = self._tick, self._lists
            jit_runtime.parallel_for(jit.legs, act.size, act, orig, self.ref, d, *raw, own, dc, s, t1, row, offsets,
                                     pool, keys, self.stamp, tick, self.lo, self.hi, self.width, cells, self.tol,
                                     self.q, self.H, best_t, best_i, tests, steps, need, mailbox, prev,
                                     grain=max(LEG_GRAIN, sc.n // 64))
            act = act[need[act] >= 0]
            del row, offsets, pool, keys  # the old lists are not kept alive through the next build
            if act.size:  # the cells named, in id order (a count per cell: no sort of the rays)
                named = np.flatnonzero(np.bincount(need[act], minlength=self.row.size))[:self._cells_per_round()]
                keep = None
                if mailbox:  # the waiting rays' previous cells stay built (their mailbox); flags, not a sort
                    flag = np.zeros(self.row.size, bool)
                    flag[named] = True
                    last = prev[act]
                    flag[last[last >= 0]] = True
                    keep = np.flatnonzero(flag)
                self._resident(named, keep=keep)
        return Hits(best_t, best_i, tests, steps)

    def _spheres(self, dt):
        """The raw spheres (x, y, z, r) (n, 4) in the kernel's dtype, one row per sphere (one cache line
        per test), made once per dtype."""
        cache = self.__dict__.setdefault("_packed", {})
        if dt not in cache:
            cache[dt] = np.ascontiguousarray(np.column_stack([self.scene.centres, self.scene.radii]), dtype=dt)
        return cache[dt]

    def _cells_per_round(self) -> int:
        """How many new origin cells one round builds: half the budget over the mean bytes of a cell's
        lists so far (before any: the estimate's entries per list, :meth:`_entries_per_list`)."""
        row, offsets, pool, keys = self._lists
        built = offsets.shape[0]
        per = ((pool.nbytes + keys.nbytes + offsets.nbytes) / built if built else
               self.D * (8 + (pool.itemsize + 2) * self._entries_per_list(self.scene, self.options)))
        return max(1, int(0.5 * self.budget / max(per, 1.0)))

    def _far_rays(self, rays, best_t, best_i, tests, record=None):
        """Local origins o, directions d and the mask of rays beyond the pad's cover, which are answered
        here by the brute force (their N_I: n)."""
        o, d = rays.origins - self.ref, rays.directions  # local
        far = frame.far_rays(o, self.scale, ref=self.ref, dtype=self.dtype)
        self._brute(rays, far, best_t, best_i, tests, record)
        return o, d, far

    def _brute(self, rays, far, best_t, best_i, tests, record=None) -> None:
        """The rays ``far`` (mask) answered by the brute force, their N_I n."""
        sc, d = self.scene, rays.directions
        if far.any():  # beyond the pad's cover: the brute force
            ids = np.flatnonzero(far)
            tests[ids] = frame.brute_force(rays.origins, d, rays.origin_sphere, sc.centres, sc.radii, self.ref,
                                           self.dtype, ids, best_t, best_i)
            if record is not None:
                record.append(("scene", np.delete(np.arange(sc.n), rays.origin_sphere[0]) if rays.origin_sphere[0] >= 0
                               else np.arange(sc.n)))

    def _first_legs(self, rays, best_t, best_i, tests, record=None):
        """Where the rays' first legs start: (local origins o, directions d, ids of the rays in the box,
        their leg starts s, box exits t1, direction cells dc); rays beyond the pad's cover are answered
        here by the brute force (:meth:`_far_rays`).  The numba backend's twin: jit ``first_legs``."""
        o, d, far = self._far_rays(rays, best_t, best_i, tests, record)
        grow = self.pad if self.dtype == np.float32 else 0.0  # float32: the padded box (see the grid)
        t0, t1, inbox = clip(o, d, self.lo - grow, self.hi + grow)
        inbox &= ~far
        idx = np.flatnonzero(inbox)
        s = np.where(t0[idx] > 0, np.maximum(t0[idx] - self.pad, 0.0), 0.0)  # leg starts
        t1 = t1[idx]
        dc = cell_of(d[idx], self.M)[0]
        return o, d, idx, s, t1, dc

    def _scan(self, rays, idx, s, oc, first, end, pool, keys, best_t, best_i, tests, leg=None, seen=None) -> None:
        """Rays idx walk their lists [first, end) in chunks of doubling size: entries with
        s + lb <= best hit are tested, a ray retires once its chunk's last lb exceeds its best hit;
        entries in ``seen`` (ray * n + sphere, sorted: the mailbox) are neither tested nor counted."""
        sc, cen, rad = self.scene, self.scene.centres, self.scene.radii
        off = s * (1.0 - 1e-12)
        act = np.flatnonzero(end > first)
        pos = first[act]
        C = 16
        while act.size:
            for part in range(0, act.size, max(1, CHUNK_PAIRS // C)):
                sub = act[part:part + max(1, CHUNK_PAIRS // C)]
                keep = self._chunk(rays, idx[sub], off[sub], pos[part:part + sub.size], end[sub], C, pool, keys,
                                   best_t, best_i, tests, leg, seen)
                act[part:part + sub.size] = np.where(keep, sub, -1)
            pos = pos + C
            live = act >= 0
            act, pos = act[live], pos[live]
            C = min(2 * C, 256)

    def _chunk(self, rays, ray, off, pos, end, C, pool, keys, best_t, best_i, tests, leg=None, seen=None):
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
        if seen is not None and seen.size:  # the mailbox: on the previous leg's list (tested then, or unable to win)
            key = ray[:, None] * sc.n + sph
            at = np.minimum(np.searchsorted(seen, key), seen.size - 1)
            go &= seen[at] != key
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
