"""The unbounded Poisson field's draws compiled (model/unbounded.py): Philox4x64-10, cell counts, centres.

Integer arithmetic throughout (uint64, wrapping), the uniforms and centres with the NumPy path's
operations in its order, so every count and centre has the same bits (tests/core/test_unbounded.py).
Each kernel is serial over items lo .. hi - 1 (cells, runs or rays), run in chunks on several threads
by ``runtime.parallel_for`` (model/unbounded._parallel); an item's result depends on it alone.
"""
from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from .sphere import closer, held, pair_hit

_M0, _M1 = np.uint64(0xD2E7470EE14C6C93), np.uint64(0xCA5A826395121157)
_W0, _W1 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBB67AE8584CAA73B)
_S11 = np.uint64(11)
_TWO53 = 2.0**-53
_COORD_BITS, _RANK_BITS, _COORD_LIMIT = 18, 9, 1 << 17  # model/unbounded.py's sphere id layout


@intrinsic
def _mulhi(typingctx, a, m):
    """The high 64 bits of the 128-bit a * m (uint64): LLVM's i128 product, one machine multiply where
    there is one (model/unbounded._mulhilo builds the same bits from 32-bit halves)."""
    def codegen(context, builder, signature, args):
        i128 = ir.IntType(128)
        p = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
        return builder.trunc(builder.lshr(p, ir.Constant(i128, 64)), ir.IntType(64))
    return types.uint64(types.uint64, types.uint64), codegen


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)  # not inlined at numba's level: one body for its nine call sites keeps the compile short
def philox(x0, x1, x2, x3, k0, k1):
    """Philox4x64-10 of one counter under key (k0, k1) (all uint64): four words."""
    for _ in range(10):
        lo0, hi0 = x0 * _M0, _mulhi(x0, _M0)
        lo1, hi1 = x2 * _M1, _mulhi(x2, _M1)
        x0, x1, x2, x3 = hi1 ^ x1 ^ k0, lo1, hi0 ^ x3 ^ k1, lo0
        k0 += _W0
        k1 += _W1
    return x0, x1, x2, x3


@njit(inline="always", cache=True)
def _count(w, cdf):
    """Poisson count of one word: searchsorted(cdf, uniform(w), side="right")."""
    u = np.float64(w >> _S11) * _TWO53
    k = 0
    while k < cdf.size and cdf[k] <= u:
        k += 1
    return k


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def philox4x64(lo, hi, c0, c1, c2, c3, k0, k1, out):
    """out (4, n) = Philox4x64-10 of counters (c0[i], c1[i], c2[i], c3[i]) under key (k0, k1)."""
    for i in range(lo, hi):
        out[0, i], out[1, i], out[2, i], out[3, i] = philox(c0[i], c1[i], c2[i], c3[i], k0, k1)


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _cell_count(x, y, z, k0, k1, cdf):
    w = philox(np.uint64(x), np.uint64(y), np.uint64(z >> 2), np.uint64(0), k0, k1)
    lane = z & 3
    return _count(w[0] if lane == 0 else (w[1] if lane == 1 else (w[2] if lane == 2 else w[3])), cdf)


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def counts(lo, hi, cells, k0, k1, cdf, out):
    """Centres in each cell (K, 3) int64: word z mod 4 of counter (x, y, z div 4, 0), through the table."""
    for i in range(lo, hi):
        out[i] = _cell_count(cells[i, 0], cells[i, 1], cells[i, 2], k0, k1, cdf)


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _decode(ix, iy, iz, n, b, k0, k1p, out, row):
    """The n centres of field cell (ix, iy, iz) into out[row + q, 0:3]: centre q is words 3q..3q+2 of
    counters (x, y, z, 1), (x, y, z, 2), ..., each (cell + u) b (model/unbounded.PoissonField.spheres)."""
    for q in range((3 * n + 3) // 4):
        w = philox(np.uint64(ix), np.uint64(iy), np.uint64(iz), np.uint64(q + 1), k0, k1p)
        for lane in range(4):
            f = 4 * q + lane
            if f < 3 * n:
                c = f // 3
                a = f - 3 * c
                g = ix if a == 0 else (iy if a == 1 else iz)
                out[row + c, a] = (np.float64(g) + np.float64(w[lane] >> _S11) * _TWO53) * b


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def centres(lo, hi, cells, n, start, k0, k1, b, out):
    """Centre q of cell i is words 3q..3q+2 of counters (x, y, z, 1), (x, y, z, 2), ...: (cell + u) b."""
    for i in range(lo, hi):
        _decode(cells[i, 0], cells[i, 1], cells[i, 2], n[i], b, k0, k1, out, start[i])


SLOTS = 64  # a ray's cache of drawn field cells: slot (x mod 4, y mod 4, z mod 4) (see _drawn)


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _drawn(ix, iy, iz, ray, b, k0, k1c, k1p, cdf, keys, pool):
    """Slot h of field cell (ix, iy, iz) in one ray's cache of the cells it has drawn: keys[h] = (x, y, z,
    ray, count), pool[h * cap + q] = (centre q, -1: not yet listed for the ray), cap = pool rows / SLOTS.
    Drawn on a miss: a cell's centres are a function of the seed and the cell, so a kept one is the one a
    draw would give.  A walk's cells are a window sliding one way per axis, so a window of up to 4 cells a
    side never evicts a cell the ray needs again; keys[SLOTS, 0] = ray when it did (the mailbox's marks
    in the pool are then incomplete)."""
    h = ((ix & 3) << 4) | ((iy & 3) << 2) | (iz & 3)
    if keys[h, 3] != ray or keys[h, 0] != ix or keys[h, 1] != iy or keys[h, 2] != iz:
        if keys[h, 3] == ray:
            keys[SLOTS, 0] = ray
        n = _cell_count(ix, iy, iz, k0, k1c, cdf)
        row = h * (pool.shape[0] // SLOTS)
        _decode(ix, iy, iz, n, b, k0, k1p, pool, row)
        for q in range(n):
            pool[row + q, 3] = -1.0
        keys[h, 0], keys[h, 1], keys[h, 2], keys[h, 3], keys[h, 4] = ix, iy, iz, ray, n
    return h


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _ray_cache(cdf):
    """A chunk's cache of drawn cells (keys, pool) for _drawn, every slot free (ray -1)."""
    keys = np.empty((SLOTS + 1, 5), np.int64)
    for h in range(SLOTS + 1):  # a loop, not np.full: its implementation is a compile of its own
        keys[h, 0], keys[h, 3] = -1, -1
    return keys, np.empty((SLOTS * max(cdf.size, 1), 4))


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _t(pool, j, f32, o, d, k, r):
    """t of ray k on the sphere of pool row j (in float32 when f32)."""
    if f32:
        return pair_hit(np.float32(o[k, 0]), np.float32(o[k, 1]), np.float32(o[k, 2]), np.float32(d[k, 0]),
                        np.float32(d[k, 1]), np.float32(d[k, 2]), np.float32(pool[j, 0]), np.float32(pool[j, 1]),
                        np.float32(pool[j, 2]), np.float32(r))
    return pair_hit(o[k, 0], o[k, 1], o[k, 2], d[k, 0], d[k, 1], d[k, 2], pool[j, 0], pool[j, 1], pool[j, 2], r)


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _run(ix, iy, zlo, zhi, k0, k1, cdf):
    """Centres in the cells (ix, iy, zlo..zhi) (0 when zlo > zhi): four cells per counter."""
    total = 0
    for q in range(zlo >> 2, (zhi >> 2) + 1):
        w = philox(np.uint64(ix), np.uint64(iy), np.uint64(q), np.uint64(0), k0, k1)
        for lane in range(4):
            if zlo <= 4 * q + lane <= zhi:
                total += _count(w[lane], cdf)
    return total


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def run_counts(lo, hi, ix, iy, zlo, zhi, k0, k1, cdf, out):
    """Centres in the z-runs of cells (ix, iy, zlo..zhi) (0 when zlo > zhi)."""
    for i in range(lo, hi):
        out[i] = _run(ix[i], iy[i], zlo[i], zhi[i], k0, k1, cdf) if zhi[i] >= zlo[i] else 0


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _near(ix, iy, iz, e0, e1, e2, ts, dh, r, b, k0, k1c, k1p, cdf, scratch):
    """Centres of cell (ix, iy, iz) with |c - eye| - r <= t* or |c - eye| <= d_hit (as _shell_rows);
    ``scratch`` (>= the cell's count, >= 3) holds them."""
    n = _cell_count(ix, iy, iz, k0, k1c, cdf)
    _decode(ix, iy, iz, n, b, k0, k1p, scratch, np.int64(0))  # not a literal 0: one signature of _decode
    found = 0
    for q in range(n):
        dx, dy, dz = scratch[q, 0] - e0, scratch[q, 1] - e1, scratch[q, 2] - e2
        dist = np.sqrt(dx * dx + dy * dy + dz * dz)  # numpy's row sum: ((x + y) + z)
        if dist - r <= ts or dist <= dh:
            found += 1
    return found


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def shell_counts(k_lo, k_hi, eyes, t_star, d_hit, t_in, t_out, lo, hi, b, r, k0, k1c, k1p, cdf, out):
    """measure/unbounded._shell_rows for every ray at once: per column (ix, iy) of the eye's disc, the
    cells wholly inside the shell by their counts, those on its surface by their centres; the same
    operations, so the same count."""
    scratch = np.empty((max(cdf.size, 1), 4))  # the chunk's: a surface cell's centres
    for k in range(k_lo, k_hi):
        e0, e1, e2 = eyes[k, 0], eyes[k, 1], eyes[k, 2]
        tout2, tin2 = t_out[k] ** 2, t_in[k] ** 2
        total = 0
        for ix in range(lo[k, 0], hi[k, 0] + 1):
            gx0, gx1 = ix * b - e0, (ix + 1) * b - e0
            for iy in range(lo[k, 1], hi[k, 1] + 1):
                gy0, gy1 = iy * b - e1, (iy + 1) * b - e1
                dmin = max(0.0, max(gx0, -gx1)) ** 2 + max(0.0, max(gy0, -gy1)) ** 2
                if not dmin <= tout2:
                    continue
                dmax = max(gx0 * gx0, gx1 * gx1) + max(gy0 * gy0, gy1 * gy1)
                h = np.sqrt(tout2 - dmin)
                zlo, zhi = np.int64(np.floor((e2 - h) / b)), np.int64(np.floor((e2 + h) / b))
                ilo, ihi = np.int64(0), np.int64(-1)
                if tin2 > dmax:
                    hin = np.sqrt(max(tin2 - dmax, 0.0))
                    ilo, ihi = np.int64(np.ceil((e2 - hin) / b)), np.int64(np.floor((e2 + hin) / b)) - 1
                if ilo <= ihi:  # the inside run's counts
                    total += _run(ix, iy, ilo, ihi, k0, k1c, cdf)
                for iz in range(zlo, zhi + 1):  # the surface: the touching run less the inside run
                    if ilo <= iz <= ihi:
                        continue
                    total += _near(ix, iy, iz, e0, e1, e2, t_star[k], d_hit[k], r, b, k0, k1c, k1p, cdf, scratch)
        out[k] = total


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def free(lo, hi, p, reach, b, r, k0, k1c, k1p, cdf, out):
    """model/unbounded.PoissonField.free per point: no centre with |c - p|^2 <= r^2 ((x + y) + z, numpy's
    row sum) among the field cells that the cube of half-side reach[i] around point i meets."""
    scratch = np.empty((max(cdf.size, 1), 4))  # the chunk's: a cell's centres
    for i in range(lo, hi):
        ok = True
        for ix in range(np.int64(np.floor((p[i, 0] - reach[i]) / b)), np.int64(np.floor((p[i, 0] + reach[i]) / b)) + 1):
            for iy in range(np.int64(np.floor((p[i, 1] - reach[i]) / b)), np.int64(np.floor((p[i, 1] + reach[i]) / b)) + 1):
                for iz in range(np.int64(np.floor((p[i, 2] - reach[i]) / b)),
                                np.int64(np.floor((p[i, 2] + reach[i]) / b)) + 1):
                    if ok:
                        n = _cell_count(ix, iy, iz, k0, k1c, cdf)
                        _decode(ix, iy, iz, n, b, k0, k1p, scratch, np.int64(0))
                        for q in range(n):
                            dx, dy, dz = scratch[q, 0] - p[i, 0], scratch[q, 1] - p[i, 1], scratch[q, 2] - p[i, 2]
                            if (dx * dx + dy * dy) + dz * dz <= r * r:
                                ok = False
        out[i] = ok


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def first_hits(k_lo, k_hi, o, d, b, r, horizon, k0, k1c, k1p, cdf, f32, t_out, i_out, n_out):
    """measure/unbounded.first_hits per ray: steps of one field cell along the ray, every sphere of the
    cells within r of the step tested (counted), the nearest kept (smaller t, then lower id), until the
    best hit lies within the walked part or the horizon is reached; a hit beyond the horizon is a miss.
    Consecutive steps share most cells: each is drawn once a ray (_drawn)."""
    lo = np.empty(3, np.int64)  # the chunk's scratch
    hi = np.empty(3, np.int64)
    keys, pool = _ray_cache(cdf)
    cap = pool.shape[0] // SLOTS
    for k in range(k_lo, k_hi):
        best_t, best_i, tested, t0 = np.inf, np.int64(-1), 0, 0.0
        while True:
            t1 = min(t0 + b, horizon)
            for a in range(3):
                p0, p1 = o[k, a] + t0 * d[k, a], o[k, a] + t1 * d[k, a]
                lo[a] = np.int64(np.floor((min(p0, p1) - r) / b))
                hi[a] = np.int64(np.floor((max(p0, p1) + r) / b))
            for ix in range(lo[0], hi[0] + 1):
                for iy in range(lo[1], hi[1] + 1):
                    for iz in range(lo[2], hi[2] + 1):
                        h = _drawn(ix, iy, iz, k, b, k0, k1c, k1p, cdf, keys, pool)
                        base = ((((ix + _COORD_LIMIT) << _COORD_BITS | (iy + _COORD_LIMIT)) << _COORD_BITS
                                 | (iz + _COORD_LIMIT)) << _RANK_BITS)
                        for q in range(keys[h, 4]):
                            t = _t(pool, h * cap + q, f32, o, d, k, r)
                            tested += 1
                            if closer(t, base | q, best_t, best_i):
                                best_t, best_i = t, base | q
            t0 = t1
            if not (best_t > t1 and t1 < horizon):
                break
        if best_t > horizon:
            best_t, best_i = np.inf, np.int64(-1)
        t_out[k], i_out[k], n_out[k] = best_t, best_i, tested


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _test_cell(gx, gy, gz, a, b, r, weak, f32, k0, k1c, k1p, cdf, o, d, k, keys, pool, best, seen, n_seen):
    """One grid cell's list on the field (measure/unbounded._grid_lists: the field cells within its padded
    box, the exact or weak criterion), each listed sphere tested: (best t, best id, listed, new, seen, n_seen)
    with ``new`` the listed spheres not yet in ``seen`` (the mailbox's count; ``seen`` None-like when n_seen < 0).
    Cells come from ray k's cache (_drawn), whose pool marks a listed sphere (column 3 = k): the mailbox
    searches ``seen`` only when the cache evicted one of the ray's cells."""
    best_t, best_i = best
    m = max(abs(gx), max(abs(gy), abs(gz)))
    pad = r + 2.0**-30 * (m * a + a + r)
    x0, x1, y0, y1, z0, z1 = gx * a, (gx + 1) * a, gy * a, (gy + 1) * a, gz * a, (gz + 1) * a
    listed, new = 0, 0
    cap = pool.shape[0] // SLOTS
    marks = keys[SLOTS, 0] != k  # the pool's marks hold every sphere the ray has listed
    for ix in range(np.int64(np.floor((x0 - pad) / b)), np.int64(np.floor((x1 + pad) / b)) + 1):
        for iy in range(np.int64(np.floor((y0 - pad) / b)), np.int64(np.floor((y1 + pad) / b)) + 1):
            for iz in range(np.int64(np.floor((z0 - pad) / b)), np.int64(np.floor((z1 + pad) / b)) + 1):
                h = _drawn(ix, iy, iz, k, b, k0, k1c, k1p, cdf, keys, pool)
                if marks and keys[SLOTS, 0] == k:  # this draw evicted a cell of the ray: search ``seen`` from now on
                    marks = False
                base = ((((ix + _COORD_LIMIT) << _COORD_BITS | (iy + _COORD_LIMIT)) << _COORD_BITS
                         | (iz + _COORD_LIMIT)) << _RANK_BITS)
                for q in range(keys[h, 4]):
                    j = h * cap + q
                    cx, cy, cz = pool[j, 0], pool[j, 1], pool[j, 2]
                    if weak:
                        keep = (cx >= x0 - pad and cx <= x1 + pad and cy >= y0 - pad and cy <= y1 + pad
                                and cz >= z0 - pad and cz <= z1 + pad)
                    else:
                        gap = max(0.0, max(x0 - cx, cx - x1))
                        s2 = 0.0 + gap * gap
                        gap = max(0.0, max(y0 - cy, cy - y1))
                        s2 += gap * gap
                        gap = max(0.0, max(z0 - cz, cz - z1))
                        s2 += gap * gap
                        keep = s2 <= pad * pad
                    if not keep:
                        continue
                    listed += 1
                    sid = base | q
                    if n_seen >= 0 and (pool[j, 3] != k if marks else not held(seen, n_seen, sid)):
                        pool[j, 3] = k
                        if n_seen == seen.size:
                            grown = np.empty(2 * seen.size, np.int64)
                            for jj in range(n_seen):  # a loop, not a slice copy: the slice's shape
                                grown[jj] = seen[jj]  # check pulls string formatting into the compile
                            seen = grown
                        seen[n_seen] = sid
                        n_seen += 1
                        new += 1
                    t = _t(pool, j, f32, o, d, k, r)
                    if closer(t, sid, best_t, best_i):
                        best_t, best_i = t, sid
    return best_t, best_i, listed, new, seen, n_seen


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def grid_walk(lo, hi, o, d, a, b, r, horizon, weak, mailbox, f32, k0, k1c, k1p, cdf, t_out, i_out, n_out, s_out):
    """measure/unbounded.grid per ray: the 3DDDA on the lattice of width a, each visited cell's list tested,
    until the best hit lies in the cell just left or the horizon; N_I the listed spheres (each once with the
    mailbox), steps the cells visited; a hit beyond the horizon is a miss.  Neighbouring grid cells share
    most field cells: each is drawn once a ray (_drawn)."""
    cell = np.empty(3, np.int64)  # the chunk's scratch
    step = np.empty(3, np.int64)
    tmax = np.empty(3)
    tdelta = np.empty(3)
    keys, pool = _ray_cache(cdf)
    seen = np.empty(64, np.int64)
    for k in range(lo, hi):
        for ax in range(3):
            cell[ax] = np.int64(np.floor(o[k, ax] / a))
            dd = d[k, ax]
            step[ax] = 1 if dd > 0 else (-1 if dd < 0 else 0)
            if dd > 0:
                tmax[ax] = ((cell[ax] + 1) * a - o[k, ax]) / dd
            elif dd < 0:
                tmax[ax] = (cell[ax] * a - o[k, ax]) / dd
            else:
                tmax[ax] = np.inf
            tdelta[ax] = a / abs(dd) if dd != 0 else np.inf
        best_t, best_i, total, steps = np.inf, np.int64(-1), 0, 0
        n_seen = 0 if mailbox else -1
        while True:
            best_t, best_i, listed, new, seen, n_seen = _test_cell(
                cell[0], cell[1], cell[2], a, b, r, weak, f32, k0, k1c, k1p, cdf, o, d, k, keys, pool,
                (best_t, best_i), seen, n_seen)
            steps += 1
            total += new if mailbox else listed
            t_exit = min(tmax[0], min(tmax[1], tmax[2]))
            if not (best_t > t_exit and t_exit < horizon):
                break
            ax = 0
            if tmax[1] < tmax[ax]:
                ax = 1
            if tmax[2] < tmax[ax]:
                ax = 2
            cell[ax] += step[ax]
            tmax[ax] += tdelta[ax]
        if best_t > horizon:
            best_t, best_i = np.inf, np.int64(-1)
        t_out[k], i_out[k], n_out[k], s_out[k] = best_t, best_i, total, steps
