"""The unbounded Poisson field's draws compiled (model/unbounded.py): Philox4x64-10, cell counts, centres.

Integer arithmetic throughout (uint64, wrapping), the uniforms and centres with the NumPy path's
operations in its order, so every count and centre has the same bits (tests/core/test_unbounded.py).
Each kernel is serial over items lo .. hi - 1 (cells, runs or rays), run in chunks on several threads
by ``runtime.parallel_for`` (model/unbounded._parallel); an item's result depends on it alone.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .sphere import closer, held, pair_hit

_M0, _M1 = np.uint64(0xD2E7470EE14C6C93), np.uint64(0xCA5A826395121157)
_W0, _W1 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBB67AE8584CAA73B)
_LO32, _S32, _S11 = np.uint64(0xFFFFFFFF), np.uint64(32), np.uint64(11)
_TWO53 = 2.0**-53
_COORD_BITS, _RANK_BITS, _COORD_LIMIT = 18, 9, 1 << 17  # model/unbounded.py's sphere id layout


@njit(inline="always", cache=True)
def _mulhi(a, m):
    """The high 64 bits of the 128-bit a * m, from 32-bit halves (as model/unbounded._mulhilo)."""
    a_lo, a_hi = a & _LO32, a >> _S32
    m_lo, m_hi = m & _LO32, m >> _S32
    hi = (a_lo * m_lo) >> _S32
    t1 = a_lo * m_hi
    hilo = a_hi * m_lo
    hi += hilo & _LO32
    hi += t1 & _LO32
    hi >>= _S32
    hi += hilo >> _S32
    hi += t1 >> _S32
    hi += a_hi * m_hi
    return hi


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


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def centres(lo, hi, cells, n, start, k0, k1, b, out):
    """Centre q of cell i is words 3q..3q+2 of counters (x, y, z, 1), (x, y, z, 2), ...: (cell + u) b."""
    for i in range(lo, hi):
        x, y, z = cells[i, 0], cells[i, 1], cells[i, 2]
        words = 3 * n[i]
        for q in range((words + 3) // 4):
            w = philox(np.uint64(x), np.uint64(y), np.uint64(z), np.uint64(q + 1), k0, k1)
            for lane in range(4):
                f = 4 * q + lane
                if f < words:
                    c = f // 3
                    a = f - 3 * c
                    u = np.float64(w[lane] >> _S11) * _TWO53
                    out[start[i] + c, a] = (np.float64(cells[i, a]) + u) * b


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def run_counts(lo, hi, ix, iy, zlo, zhi, k0, k1, cdf, out):
    """Centres in the z-runs of cells (ix, iy, zlo..zhi) (0 when zlo > zhi): four cells per counter."""
    for i in range(lo, hi):
        total = 0
        if zhi[i] >= zlo[i]:
            for q in range(zlo[i] >> 2, (zhi[i] >> 2) + 1):
                w = philox(np.uint64(ix[i]), np.uint64(iy[i]), np.uint64(q), np.uint64(0), k0, k1)
                for lane in range(4):
                    z = 4 * q + lane
                    if zlo[i] <= z <= zhi[i]:
                        total += _count(w[lane], cdf)
        out[i] = total


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _near(ix, iy, iz, e0, e1, e2, ts, dh, r, b, k0c, k0p, k1c, k1p, cdf):
    """Centres of cell (ix, iy, iz) with |c - eye| - r <= t* or |c - eye| <= d_hit (as _shell_rows)."""
    n = _cell_count(ix, iy, iz, k0c, k1c, cdf)
    words = 3 * n
    found = 0
    cx = cy = 0.0
    for q in range((words + 3) // 4):
        w = philox(np.uint64(ix), np.uint64(iy), np.uint64(iz), np.uint64(q + 1), k0p, k1p)
        for lane in range(4):
            f = 4 * q + lane
            if f < words:
                a = f - 3 * (f // 3)
                u = np.float64(w[lane] >> _S11) * _TWO53
                if a == 0:
                    cx = (np.float64(ix) + u) * b
                elif a == 1:
                    cy = (np.float64(iy) + u) * b
                else:
                    cz = (np.float64(iz) + u) * b
                    dx, dy, dz = cx - e0, cy - e1, cz - e2
                    dist = np.sqrt(dx * dx + dy * dy + dz * dz)  # numpy's row sum: ((x + y) + z)
                    if dist - r <= ts or dist <= dh:
                        found += 1
    return found


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def shell_counts(k_lo, k_hi, eyes, t_star, d_hit, t_in, t_out, lo, hi, b, r, k0, k1c, k1p, cdf, out):
    """measure/unbounded._shell_rows for every ray at once: per column (ix, iy) of the eye's disc, the
    cells wholly inside the shell by their counts, those on its surface by their centres; the same
    operations, so the same count."""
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
                if ilo <= ihi:
                    for q in range(ilo >> 2, (ihi >> 2) + 1):  # the inside run's counts, four cells per counter
                        w = philox(np.uint64(ix), np.uint64(iy), np.uint64(q), np.uint64(0), k0, k1c)
                        for lane in range(4):
                            if ilo <= 4 * q + lane <= ihi:
                                total += _count(w[lane], cdf)
                for iz in range(zlo, zhi + 1):  # the surface: the touching run less the inside run
                    if ilo <= iz <= ihi:
                        continue
                    total += _near(ix, iy, iz, e0, e1, e2, t_star[k], d_hit[k], r, b, k0, k0, k1c, k1p, cdf)
        out[k] = total


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def first_hits(k_lo, k_hi, o, d, b, r, horizon, k0, k1c, k1p, cdf, f32, t_out, i_out, n_out):
    """measure/unbounded.first_hits per ray: steps of one field cell along the ray, every sphere of the
    cells within r of the step tested (counted), the nearest kept (smaller t, then lower id), until the
    best hit lies within the walked part or the horizon is reached; a hit beyond the horizon is a miss."""
    lo = np.empty(3, np.int64)  # the chunk's scratch
    hi = np.empty(3, np.int64)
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
                        n = _cell_count(ix, iy, iz, k0, k1c, cdf)
                        base = ((((ix + _COORD_LIMIT) << _COORD_BITS | (iy + _COORD_LIMIT)) << _COORD_BITS
                                 | (iz + _COORD_LIMIT)) << _RANK_BITS)
                        cx = cy = 0.0
                        for q in range((3 * n + 3) // 4):
                            w = philox(np.uint64(ix), np.uint64(iy), np.uint64(iz), np.uint64(q + 1), k0, k1p)
                            for lane in range(4):
                                f = 4 * q + lane
                                if f < 3 * n:
                                    a = f - 3 * (f // 3)
                                    u = np.float64(w[lane] >> _S11) * _TWO53
                                    if a == 0:
                                        cx = (np.float64(ix) + u) * b
                                    elif a == 1:
                                        cy = (np.float64(iy) + u) * b
                                    else:
                                        cz = (np.float64(iz) + u) * b
                                        if f32:
                                            t = pair_hit(np.float32(o[k, 0]), np.float32(o[k, 1]), np.float32(o[k, 2]),
                                                         np.float32(d[k, 0]), np.float32(d[k, 1]), np.float32(d[k, 2]),
                                                         np.float32(cx), np.float32(cy), np.float32(cz), np.float32(r))
                                        else:
                                            t = pair_hit(o[k, 0], o[k, 1], o[k, 2], d[k, 0], d[k, 1], d[k, 2],
                                                         cx, cy, cz, r)
                                        tested += 1
                                        sid = base | (f // 3)
                                        if closer(t, sid, best_t, best_i):
                                            best_t, best_i = t, sid
            t0 = t1
            if not (best_t > t1 and t1 < horizon):
                break
        if best_t > horizon:
            best_t, best_i = np.inf, np.int64(-1)
        t_out[k], i_out[k], n_out[k] = best_t, best_i, tested


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _test_cell(gx, gy, gz, a, b, r, weak, f32, k0, k1c, k1p, cdf, ox, oy, oz, dx, dy, dz, best, seen, n_seen):
    """One grid cell's list on the field (measure/unbounded._grid_lists: the field cells within its padded
    box, the exact or weak criterion), each listed sphere tested: (best t, best id, listed, new, seen, n_seen)
    with ``new`` the listed spheres not yet in ``seen`` (the mailbox's count; ``seen`` None-like when n_seen < 0)."""
    best_t, best_i = best
    m = max(abs(gx), max(abs(gy), abs(gz)))
    pad = r + 2.0**-30 * (m * a + a + r)
    g = (gx, gy, gz)
    listed, new = 0, 0
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    blo = np.empty(3)
    bhi = np.empty(3)
    for ax in range(3):
        blo[ax], bhi[ax] = g[ax] * a, (g[ax] + 1) * a
        lo[ax] = np.int64(np.floor((blo[ax] - pad) / b))
        hi[ax] = np.int64(np.floor((bhi[ax] + pad) / b))
    c = np.empty(3)
    for ix in range(lo[0], hi[0] + 1):
        for iy in range(lo[1], hi[1] + 1):
            for iz in range(lo[2], hi[2] + 1):
                n = _cell_count(ix, iy, iz, k0, k1c, cdf)
                base = ((((ix + _COORD_LIMIT) << _COORD_BITS | (iy + _COORD_LIMIT)) << _COORD_BITS
                         | (iz + _COORD_LIMIT)) << _RANK_BITS)
                cell = (ix, iy, iz)
                for q in range((3 * n + 3) // 4):
                    w = philox(np.uint64(ix), np.uint64(iy), np.uint64(iz), np.uint64(q + 1), k0, k1p)
                    for lane in range(4):
                        f = 4 * q + lane
                        if f >= 3 * n:
                            continue
                        ax = f - 3 * (f // 3)
                        c[ax] = (np.float64(cell[ax]) + np.float64(w[lane] >> _S11) * _TWO53) * b
                        if ax < 2:
                            continue
                        if weak:
                            keep = True
                            for e in range(3):
                                if not (c[e] >= blo[e] - pad and c[e] <= bhi[e] + pad):
                                    keep = False
                        else:
                            s2 = 0.0
                            for e in range(3):
                                gap = max(0.0, max(blo[e] - c[e], c[e] - bhi[e]))
                                s2 += gap * gap
                            keep = s2 <= pad * pad
                        if not keep:
                            continue
                        listed += 1
                        sid = base | (f // 3)
                        if n_seen >= 0 and not held(seen, n_seen, sid):
                            if n_seen == seen.size:
                                grown = np.empty(2 * seen.size, np.int64)
                                for j in range(n_seen):  # a loop, not a slice copy: the slice's shape
                                    grown[j] = seen[j]  # check pulls string formatting into the compile
                                seen = grown
                            seen[n_seen] = sid
                            n_seen += 1
                            new += 1
                        if f32:
                            t = pair_hit(np.float32(ox), np.float32(oy), np.float32(oz), np.float32(dx),
                                         np.float32(dy), np.float32(dz), np.float32(c[0]), np.float32(c[1]),
                                         np.float32(c[2]), np.float32(r))
                        else:
                            t = pair_hit(ox, oy, oz, dx, dy, dz, c[0], c[1], c[2], r)
                        if closer(t, sid, best_t, best_i):
                            best_t, best_i = t, sid
    return best_t, best_i, listed, new, seen, n_seen


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def grid_walk(lo, hi, o, d, a, b, r, horizon, weak, mailbox, f32, k0, k1c, k1p, cdf, t_out, i_out, n_out, s_out):
    """measure/unbounded.grid per ray: the 3DDDA on the lattice of width a, each visited cell's list tested,
    until the best hit lies in the cell just left or the horizon; N_I the listed spheres (each once with the
    mailbox), steps the cells visited; a hit beyond the horizon is a miss."""
    cell = np.empty(3, np.int64)  # the chunk's scratch
    step = np.empty(3, np.int64)
    tmax = np.empty(3)
    tdelta = np.empty(3)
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
        seen = np.empty(64, np.int64)
        n_seen = 0 if mailbox else -1
        while True:
            best_t, best_i, listed, new, seen, n_seen = _test_cell(
                cell[0], cell[1], cell[2], a, b, r, weak, f32, k0, k1c, k1p, cdf, o[k, 0], o[k, 1], o[k, 2],
                d[k, 0], d[k, 1], d[k, 2], (best_t, best_i), seen, n_seen)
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
