"""Ray classification (Arvo and Kirk 1987, "Fast ray tracing by ray classification"; section 4 and
Table 5 of the paper: "r = 1, a in [1, 2] rho^(-1/3)", lists "built in a lazy evaluation fashion").

Ray space.  A ray is a point of 5D space: its origin (x, y, z) and its direction, a cell of the
direction cube (:mod:`direction_cube`: 6 faces of ``M`` x ``M`` cells, face coordinates (u, v)).
A hypercube is (origin cell, direction cell): the origin space is cut into cubes of width a by the
uniform grid's power-of-two rule (:func:`grid.pow2_cells`, a in [1, 2) rho^(-1/3), the header of
Table 5; the box holding every sphere whole), so there are cells x 6 M^2 fixed hypercubes.  The
rays of a hypercube sweep a beam {b + t d : b in the origin cell, d in the direction cell, t >= 0}.

Candidate lists.  A hypercube's list holds the spheres that can meet its beam within the horizon
H = ``horizon`` x a: lb_j <= H, lb_j = dist(c_j, origin cell) - r_j (Arvo's box distance, clamped at
0, rounded down to a multiple of q = H / 65000, minus a rounding margin tol), a lower bound of the
hit distance of every ray of the hypercube; sorted by lb (a 16-bit key, the multiple of q, taken
before tol is subtracted so it is never negative, even where tol spans many q: float32, tiny
radii; radix sort).  Lists are built
lazily ("lazy evaluation"), the first time a ray falls in a hypercube, for all 6 M^2 hypercubes of
its origin cell at once (they share the cell's neighbourhood query, and a block of 10^4 rays meets
nearly every cell, so per-hypercube builds would repeat that query for each direction cell); all
the cells a block of rays needs are built in one vectorised pass
(:meth:`RayClassification._build_cells`): one KD-tree ball query per origin cell (radius H + the
cell's half diagonal rb + the largest radius) gives the spheres near the cell; for each, the cap of
directions that can reach it from the cell's bounding ball (centre m, radius rb) is the ray
coherence theorem's cone, half-angle alpha = arcsin((r_j + rb) / |c_j - m|) about c_j - m (all
directions if the balls overlap); the direction cells it may meet are those of its (u, v) ranges on
each face (the longitude extent of a spherical cap about an axis, arcsin(sin alpha / sin theta));
the beam test keeps a cell if its bounding cone (axis a, half-angle delta,
:func:`direction_cube.cell_cones`) meets the cap, angle(a, c_j - m) <= alpha + delta (cosines,
margin 1e-9).  Every test is conservative (the randomized test in
tests/core/test_ray_classification.py checks it against brute force).

Query and sound truncation.  A ray starting in the box is classified at its origin; one starting
outside at s_0 = its entry distance minus the pad (a ray missing the box misses every sphere).  At
its "leg" start s (a point p = o + s d of the ray, within the pad of the cell it is put in) it walks
its hypercube's list in chunks, tests the entries with s + lb_j <= best hit, stops when the next one
starts beyond the best hit (ties tested).  Every sphere the ray hits at t in [s, s + H] is on the
list (its hit point is reached from p within H, so lb_j <= t - s <= H), so a best hit t* <= s + H
is final; otherwise the ray continues with a new leg at s + H (the next origin cell along the ray,
its tests added to N_I, ``steps`` = legs), until s passes the ray's exit from the box.  N_I per leg
is the sequential count: the list entries with s + lb_j <= t* (the owner sphere of a surface ray
is excluded and not counted).  Hit distances are always the kernel's (:func:`kernel.pair_hits`) from
the ray's own origin; a float64 line-distance pre-filter with a relative margin of 1e-10 plus tol
(above the two computations' rounding difference, float32 included) drops pairs whose line misses
the sphere before the kernel; dropped pairs still count as tests.  In float32 the pad is 16 eps32
of the scale and rays are clipped to the box grown by it (as in :mod:`grid`).

Memory (``memory_bytes``) grows with the built hypercubes: the lists ``pool`` (uint16 for
n < 65536, else int32), ``row`` (origin cell -> row of ``offsets``, int32, -1: not built),
``offsets`` (D + 1 list offsets per built origin cell, int64); plus the KD tree's points and index
and per-axis copies of the centres (kept for the lazy builds and the query's gathers).  Arvo and
Kirk's adaptive splitting of crowded hypercubes is not done: the hypercubes are fixed, as the
paper's "a in [1, 2] rho^(-1/3)" implies.

Cost.  Table 5's protocol tests ~100 spheres per ray (its N_I: 55.7 and 89.2 at n = 10k, 20k,
c = 5 %; ours 120 at 20k with M = 3, H = 2a): the cell-based lower bound is weak (a cell is 1.3 to
1.9 rho^(-1/3) wide, so every sphere near the cell has lb ~ 0) and rays continued past the
horizon re-test the spheres near their new cell.  At n = 20,000 the whole structure is ~18e6
entries, built in tens of seconds; the query costs ~0.1 us per (ray, entry) pair in NumPy.
Units: lengths in the scene's unit, angles in radians.
"""
from __future__ import annotations

import itertools
import math
import threading

import numpy as np

from .._optional import scipy_spatial
from ..accelerator import Accelerator, Hits, Option, register
from ..geometry.direction_cube import all_cells, cell_cones, cell_of
from .grid import F32_PAD, PAD, index_dtype, pow2_cells, stable_argsort
from ..geometry.kernel import pair_hits
from ..model.rays import Rays
from ..geometry.slab import clip

FACE_REACH = math.acos(1.0 / math.sqrt(3.0))  # [rad] largest angle from a face's axis to its directions
CHUNK_PAIRS = 1 << 19  # (ray, entry) pairs per query chunk
LB_STEPS = 65000  # lb quantum q = H / LB_STEPS
KEY_MAX = 0xFFFF  # sort keys 0 .. KEY_MAX: one 16-bit radix pass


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
        "M": Option(3, int, "direction cells per face side (6 M^2 direction cells per origin cell)"),
        "horizon": Option(2.0, float, "beam length H in origin-cell widths: lists hold the spheres with lb <= H"),
    }
    COMMON = {**Accelerator.COMMON, "block": Option(32768, int, "rays per block")}
    DEFAULT_ORIGINS = "volume"

    def _load_libraries(self) -> None:
        scipy_spatial("ray classification")

    def _build(self) -> None:
        M, h = self.options["M"], self.options["horizon"]
        if isinstance(M, bool) or not isinstance(M, (int, np.integer)) or M < 1:
            raise ValueError(f"ray_classification option M must be a positive integer, got M={M!r}")
        if isinstance(h, bool) or not isinstance(h, (int, float, np.integer, np.floating)) or not math.isfinite(h) or h <= 0:
            raise ValueError(f"ray_classification option horizon must be a finite number > 0, got horizon={h!r}")
        sc = self.scene
        lo, hi = sc.bounds
        if sc.n:
            lo = np.minimum(lo, (sc.centres - sc.radii[:, None]).min(0))
            hi = np.maximum(hi, (sc.centres + sc.radii[:, None]).max(0))
        extent = hi - lo
        scale = float(np.max(extent) + np.max(np.abs(np.concatenate([lo, hi]))))
        self.pad = PAD * scale
        if self.dtype == np.float32:  # the float32 kernel sees every coordinate rounded (eps32 |x|)
            self.pad = max(self.pad, F32_PAD * scale)
        hi = np.where(extent > 0, hi, lo + max(self.pad, 1e-300))
        extent = hi - lo
        self.lo, self.hi = lo.astype(float), hi.astype(float)
        self.cells = pow2_cells(extent, sc.n / float(np.prod(extent))) if sc.n else np.ones(3, np.int64)
        self.width = extent / self.cells
        self.M = int(M)
        self.D = 6 * self.M * self.M
        self.H = float(h) * float(self.width.max())
        self.tol = 64.0 * float(np.finfo(self.dtype).eps) * (1.0 + scale)
        self.q = self.H / LB_STEPS  # lb quantum: lists are sorted by lb rounded down to a multiple of q
        self.cx, self.cy, self.cz = (np.ascontiguousarray(sc.centres[:, k]) for k in range(3))
        self.rmax = float(sc.radii.max()) if sc.n else 0.0
        self.dir_axis, self.dir_delta = cell_cones(*all_cells(self.M), self.M)
        self.dir_cos, self.dir_sin = np.cos(self.dir_delta + 1e-9), np.sin(self.dir_delta + 1e-9)
        self._lock = threading.Lock()
        self._tree = None
        if sc.n:
            cKDTree = scipy_spatial("ray classification").cKDTree
            self._tree = cKDTree(sc.centres)
        # built origin cells: ``row`` per origin cell (-1: not built), per built cell the D + 1 list
        # offsets of its hypercubes into ``pool`` (the lists, sorted by (lb, index))
        self.row = np.full(int(np.prod(self.cells)), -1, np.int32)
        self.offsets = np.zeros((0, self.D + 1), np.int64)
        self.pool = np.zeros(0, index_dtype(max(sc.n - 1, 0)) if sc.n < 2**16 else np.int32)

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
        {angle(d, w) <= alpha}, alpha = arcsin(reach / dist) (everything if dist <= reach)."""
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
    def _build_cells(self, oc: np.ndarray) -> None:
        """Build the hypercube lists of origin cells ``oc`` (unique, none built), all their 6 M^2
        direction cells at once, in one vectorised pass, and append them (new arrays: readers keep
        their snapshots)."""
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
        w = sc.centres[sph] - m[k]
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
        entries, hc = sph[pr][order], hc[order]
        offsets = np.zeros((oc.size, D + 1), np.int64)
        offsets[:, 1:] = np.cumsum(np.bincount(hc, minlength=oc.size * D).reshape(oc.size, D), axis=1)
        rows = self.offsets.shape[0]
        start = np.r_[0, np.cumsum(offsets[:, -1])[:-1]] + self.pool.size
        self.offsets = np.concatenate([self.offsets, (offsets + start[:, None]).astype(self.offsets.dtype)])
        self.pool = np.concatenate([self.pool, entries.astype(self.pool.dtype)])
        row = self.row.copy()
        row[oc] = rows + np.arange(oc.size, dtype=np.int32)
        self.row = row  # set last: readers see the cells built only once their lists are in place

    def hypercube_count(self) -> int:
        """Hypercubes built so far (6 M^2 per origin cell built)."""
        return int(self.offsets.shape[0] * self.D)

    def _structure_arrays(self):
        arrays = [self.row, self.offsets, self.pool, self.cx, self.cy, self.cz]
        if self._tree is not None:
            arrays += [self._tree.data, self._tree.indices]
        return arrays

    def info(self) -> dict:
        out = super().info()
        out.update(hypercubes=self.hypercube_count(), candidates=int(self.pool.size), cells=self.cells.tolist(),
                   width=self.width.tolist(), H=self.H)
        return out

    # -- query -----------------------------------------------------------------------------------
    def _intersect(self, rays: Rays) -> Hits:
        m, sc = len(rays), self.scene
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests, steps = np.zeros(m, np.int64), np.zeros(m, np.int64)
        if not sc.n:
            return Hits(best_t, best_i, tests, steps)
        o, d = rays.origins, rays.directions
        grow = self.pad if self.dtype == np.float32 else 0.0  # float32: the padded box (see the grid)
        t0, t1, inbox = clip(o, d, self.lo - grow, self.hi + grow)
        idx = np.flatnonzero(inbox)
        s = np.where(t0[idx] > 0, np.maximum(t0[idx] - self.pad, 0.0), 0.0)  # leg starts
        t1 = t1[idx]
        dc = cell_of(d[idx], self.M)[0]
        while idx.size:
            p = np.clip(o[idx] + s[:, None] * d[idx], self.lo, self.hi)
            oc = self._cell_of_points(p)
            if np.any(self.row[oc] < 0):
                with self._lock:
                    new = np.unique(oc[self.row[oc] < 0])
                    if new.size:
                        self._build_cells(new)
            row, offsets, pool = self.row, self.offsets, self.pool
            r = row[oc]
            first, end = offsets[r, dc], offsets[r, dc + 1]
            steps[idx] += 1
            self._scan(rays, idx, s, oc, first, end, pool, best_t, best_i, tests)
            # every sphere hit at t <= s + H is found: continue the others from s + H (inside the box)
            s_next = s + self.H * (1.0 - 1e-9)
            go = (best_t[idx] > s + self.H * (1.0 - 1e-9)) & (s_next <= t1)
            idx, s, t1, dc = idx[go], s_next[go], t1[go], dc[go]
        return Hits(best_t, best_i, tests, steps)

    def _scan(self, rays, idx, s, oc, first, end, pool, best_t, best_i, tests) -> None:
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
                keep = self._chunk(rays, idx[sub], off[sub], oc[sub], pos[part:part + sub.size], end[sub], C, pool,
                                   best_t, best_i, tests)
                act[part:part + sub.size] = np.where(keep, sub, -1)
            pos = pos + C
            live = act >= 0
            act, pos = act[live], pos[live]
            C = min(2 * C, 256)

    def _chunk(self, rays, ray, off, oc, pos, end, C, pool, best_t, best_i, tests):
        """One chunk of C list entries for each ray ``ray``: (rays, C) arrays, one axis at a time."""
        sc = self.scene
        ent = pos[:, None] + np.arange(C)[None, :]
        valid = ent < end[:, None]
        sph = pool[np.minimum(ent, end[:, None] - 1)].astype(np.intp)
        cx, cy, cz, r = self.cx[sph], self.cy[sph], self.cz[sph], sc.radii[sph]
        blo, bhi = self._cell_boxes(oc)
        _, lb = _box_lb(cx, cy, cz, r, blo[:, None, :], bhi[:, None, :], self.tol, self.q)
        lb += off[:, None]
        bt = best_t[ray]
        go = valid & (lb <= bt[:, None]) & (sph != rays.origin_sphere[ray][:, None])
        o, d = rays.origins[ray], rays.directions[ray]
        fx, fy, fz = o[:, 0:1] - cx, o[:, 1:2] - cy, o[:, 2:3] - cz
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
        tests[ray] += np.count_nonzero(go & (lb <= bt[:, None]), axis=1)
        return (pos + C < end) & (lb[:, -1] <= bt)
