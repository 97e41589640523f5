"""Ray classification compiled (Arvo and Kirk 1987; section 4): the list build and the legs of
:mod:`..algorithms.ray_classification`, parallel over origin cells (build) and rays (legs).

Build (``near_counts``, ``classify``, ``fill``): per origin cell the near candidates from the sphere
buckets, sorted by (lb key, index), one bit per (direction cell, candidate) on the list, then the
entries; the criterion of ``_build_cells`` operation for operation (+ - * / sqrt, floor, comparisons
on NumPy's cone tables), so the lists are NumPy's bit for bit.  Legs (``first_legs``, ``legs``): per
leg a ray finds its origin cell at p = o + s d (clipped to the box), walks the hypercube list (origin
cell, direction cell) in the NumPy code's chunks (16, 32, ... 256 entries; the entries with s + lb <=
the best hit tested, lb from the stored key; N_I the entries with lb <= the chunk's final best), then
continues at s + H while its best hit lies beyond the leg; both backends return the same hits and
count the same N_I.  A ray whose origin cell is not built yet stops and reports the cell (``need``):
the caller builds it and runs the kernel again on the waiting rays, which resume where they stopped.
Every kernel is a serial ``nogil`` function over a chunk [c0, c1) of its items (origin cells or rays),
run on several threads by :func:`.runtime.parallel_for`; a kernel writes only its chunk's items.
Lengths in the scene's unit (local coordinates for cells and bounds, raw ones for the exact test).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..geometry.slab import GAMMA3
from .slab import slab
from .prefetch import prefetch
from .sphere import closer, pair_hit, row3


@njit(inline="always", cache=True)
def _bucket(x, lo, width, n):
    """:meth:`..algorithms.ray_classification.RayClassification._cell_of_points` on one axis."""
    return min(max(np.int64(np.floor((x - lo) / width)), 0), n - 1)


@njit(inline="always", cache=True)
def _beam(ax, ay, az, cos_d, sin_d, wx, wy, wz, dist, sa, ca):
    """:func:`..algorithms.ray_classification.beam_passes` for one (sphere, cone) pair."""
    cosb = (ax * wx + ay * wy) + az * wz
    thr = ca * cos_d - sa * sin_d
    return cosb >= dist * (thr - 1e-9)


@njit(inline="always", cache=True)
def _deep(ax, ay, az, cos_d, sin_d, wx, wy, wz, dist, sa, ca):
    """:func:`..algorithms.ray_classification.beam_deep` for one (sphere, cone) pair."""
    cosb = (ax * wx + ay * wy) + az * wz
    return sa >= sin_d and cosb >= dist * ((ca * cos_d + sa * sin_d) + 1e-9)


@njit(inline="always", cache=True)
def _cell_box(cell, lo, width, cells, pad):
    """Padded box (lo x, y, z, hi x, y, z) of one origin cell (``_cell_boxes``)."""
    ny, nz = cells[1], cells[2]
    ci, cj, ck = cell // (ny * nz), (cell // nz) % ny, cell % nz
    blx = lo[0] + np.float64(ci) * width[0] - pad
    bly = lo[1] + np.float64(cj) * width[1] - pad
    blz = lo[2] + np.float64(ck) * width[2] - pad
    return blx, bly, blz, blx + width[0] + 2 * pad, bly + width[1] + 2 * pad, blz + width[2] + 2 * pad


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _near(cell, lo, width, cells, pad, reach, cx, cy, cz, r, bstart, border, tol, q, H, out):
    """The candidates of one origin cell with lb <= H (``_candidates``, ``_box_lb``), written to
    ``out`` as key * n + index (``out`` empty: counted only; else exactly as long as their number);
    returns their number."""
    nx, ny, nz = cells[0], cells[1], cells[2]
    blx, bly, blz, bhx, bhy, bhz = _cell_box(cell, lo, width, cells, pad)
    i0, i1 = _bucket(blx - reach, lo[0], width[0], nx), _bucket(bhx + reach, lo[0], width[0], nx)
    j0, j1 = _bucket(bly - reach, lo[1], width[1], ny), _bucket(bhy + reach, lo[1], width[1], ny)
    k0, k1 = _bucket(blz - reach, lo[2], width[2], nz), _bucket(bhz + reach, lo[2], width[2], nz)
    big = np.int64(cx.shape[0])
    nk = 0
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            b = (i * ny + j) * nz
            for e in range(bstart[b + k0], bstart[b + k1 + 1]):
                s = np.int64(border[e])
                sx, sy, sz = cx[s], cy[s], cz[s]
                g = max(max(blx - sx, sx - bhx), 0.0)
                d2 = g * g
                g = max(max(bly - sy, sy - bhy), 0.0)
                d2 += g * g
                g = max(max(blz - sz, sz - bhz), 0.0)
                d2 += g * g
                key = min(np.floor(max(np.sqrt(d2) - r[s], 0.0) / q), 65535.0)
                # no branch on the test (a quarter of the candidates pass, at random): every candidate
                # is written at the next free place, which a candidate that passes takes; the last
                # place is taken by the last candidate that passes, so nothing after it is written
                if nk < out.shape[0]:
                    out[nk] = np.int64(key) * big + s
                nk += np.int64(key * q - tol <= H)
    return nk


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def near_counts(c0, c1, oc, lo, width, cells, pad, reach, cx, cy, cz, r, bstart, border, tol, q, H, nnear):
    """How many candidates of the origin cells oc[c0:c1] have lb <= H (the first pass of the build)."""
    none = np.empty(0, np.int64)
    for c in range(c0, c1):
        nnear[c] = _near(oc[c], lo, width, cells, pad, reach, cx, cy, cz, r, bstart, border, tol, q, H, none)


@njit(inline="always", cache=True)
def _lowest_bit(w):
    """The index of the lowest set bit of the uint64 ``w`` (w != 0): de Bruijn's multiply and table."""
    low = w & (np.uint64(0) - w)
    return _DEBRUIJN[(low * np.uint64(0x03F79D71B4CB0A89)) >> np.uint64(58)]


_DEBRUIJN = np.zeros(64, np.int64)
for _i in range(64):
    _DEBRUIJN[((1 << _i) * 0x03F79D71B4CB0A89 % (1 << 64)) >> 58] = _i


@njit(inline="always", cache=True)
def _refined(dc, quad_a, quad_c, quad_s, sub_t, wx, wy, wz, dist, sa, ca):
    """Whether one quarter's cone of direction cell dc and one of that quarter's sixteenths' pass the beam
    test: the sixteenths first, all 16 in one straight loop over the table's columns (no branch per
    cone), then the quarter of the lowest passing sixteenth, the next quarter with one only if it
    fails (the same tests, operands and order of operations as ``_build_cells``, so the same bits; a
    sixteenth passes without its quarter for 3e-5 of the pairs, so the first quarter tested nearly
    always decides: one branch that is taken at random, f = 0, against two or three)."""
    f = 0
    row = sub_t[dc]
    for t in range(16):
        f |= np.int64(_beam(row[0, t], row[1, t], row[2, t], row[3, t], row[4, t], wx, wy, wz, dist, sa, ca)) << t
    while f != 0:
        qd = _lowest_bit(np.uint64(f)) >> 2
        if _beam(quad_a[dc, qd, 0], quad_a[dc, qd, 1], quad_a[dc, qd, 2], quad_c[dc, qd], quad_s[dc, qd],
                 wx, wy, wz, dist, sa, ca):
            return True
        f &= ~(15 << (4 * qd))
    return False


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _sift(a, i, n):
    """Move a[i] down the max-heap a[:n] to its place."""
    x = a[i]
    while True:
        j = 2 * i + 1
        if j >= n:
            break
        if j + 1 < n and a[j + 1] > a[j]:
            j += 1
        if not a[j] > x:
            break
        a[i] = a[j]
        i = j
    a[i] = x


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _heapsort(a):
    """Sort the int64 array ``a`` in place, ascending (heap sort: numba's ``ndarray.sort``, a generic
    quicksort, cost 0.8 CPU-s of compile; the values here are distinct, so any sort gives one order)."""
    n = a.shape[0]
    for i in range(n // 2 - 1, -1, -1):
        _sift(a, i, n)
    for end in range(n - 1, 0, -1):
        a[0], a[end] = a[end], a[0]
        _sift(a, np.int64(0), end)


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def classify(c0, c1, oc, lo, width, cells, pad, reach, cx, cy, cz, r, bstart, border, tol, q, H,
             cell_t, quad_a, quad_c, quad_s, sub_t, near_off, near, near_sph, near_key, mask, counts):
    """The build's second pass, for the origin cells oc[c0:c1], one at a time: its near candidates sorted by
    (key, index) (``near``: key * n + index, scratch) into ``near_sph`` and ``near_key`` from
    near_off[c]; per candidate e a mask of W = ceil(D / 64) words (from mask[(near_off[c] + e) W]),
    bit dc set when the candidate is on direction cell dc's list (the balls overlap, or the cell's cone
    passes the beam test and the cap holds the cone whole (:func:`_deep`) or one quarter's cone and one
    of that quarter's sixteenths' pass too, as ``_build_cells``), and counts[c, dc] the list's length.
    ``cell_t`` (5, D): the cells' cone axes x, y, z, cos and sin in rows, so that the beam and deep
    tests of one candidate run over all direction cells in one straight loop (a branch per pair, 30 %
    taken, cost more than the test); then only the set bits are visited (refinement, counts)."""
    D = cell_t.shape[1]
    W = (D + 63) // 64
    passes = np.empty(W * 64, np.uint64)  # entries 0 .. D - 1 written before they are read
    deep = np.empty(W * 64, np.uint64)
    for c in range(c0, c1):
        blx, bly, blz, bhx, bhy, bhz = _cell_box(oc[c], lo, width, cells, pad)
        ex, ey, ez = bhx - blx, bhy - bly, bhz - blz  # _bounding_ball
        rb = np.sqrt((ex * ex + ey * ey) + ez * ez) / 2 * (1 + 1e-12)
        mx, my, mz = (blx + bhx) / 2, (bly + bhy) / 2, (blz + bhz) / 2
        n0, n1 = near_off[c], near_off[c + 1]
        nk = n1 - n0
        mine = near[n0:n1]
        _near(oc[c], lo, width, cells, pad, reach, cx, cy, cz, r, bstart, border, tol, q, H, mine)
        _heapsort(mine)  # (key, index), all distinct: the one order whatever the sort
        big = np.int64(cx.shape[0])
        for e in range(nk):
            s = mine[e] % big
            near_sph[n0 + e], near_key[n0 + e] = s, mine[e] // big
            wx, wy, wz = cx[s] - mx, cy[s] - my, cz[s] - mz
            dist = np.sqrt((wx * wx + wy * wy) + wz * wz)
            rc = r[s] + rb + tol
            sa = rc / dist if dist > rc else 1.0
            ca = np.sqrt(max(1.0 - sa * sa, 0.0))
            base = (n0 + e) * W
            if dist <= rc:  # the balls overlap: on every list
                for dc in range(D):
                    mask[base + (dc >> 6)] |= np.uint64(1) << np.uint64(dc & 63)
                    counts[c, dc] += 1
                continue
            for dc in range(D):  # _beam and _deep, without a branch
                cosb = (cell_t[0, dc] * wx + cell_t[1, dc] * wy) + cell_t[2, dc] * wz
                cd, sd = cell_t[3, dc], cell_t[4, dc]
                passes[dc] = np.uint64(cosb >= dist * ((ca * cd - sa * sd) - 1e-9))
                deep[dc] = np.uint64((sa >= sd) & (cosb >= dist * ((ca * cd + sa * sd) + 1e-9)))
            for wd in range(W):
                pw, dw = np.uint64(0), np.uint64(0)
                for b in range(min(64, D - 64 * wd)):
                    pw |= passes[64 * wd + b] << np.uint64(b)
                    dw |= deep[64 * wd + b] << np.uint64(b)
                ok = pw & dw
                todo = pw & ~dw
                while todo != 0:
                    low = _lowest_bit(todo)
                    todo &= todo - np.uint64(1)
                    if _refined(64 * wd + low, quad_a, quad_c, quad_s, sub_t, wx, wy, wz, dist, sa, ca):
                        ok |= np.uint64(1) << np.uint64(low)
                mask[base + wd] |= ok
                while ok != 0:
                    counts[c, 64 * wd + _lowest_bit(ok)] += 1
                    ok &= ok - np.uint64(1)


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def fill(c0, c1, near_off, near_sph, near_key, mask, offsets, entries, keys):
    """The build's last pass for the origin cells c0..c1-1: each list's entries and keys, candidate by candidate ((key, index)
    order) through the set bits of its mask, each appended at its list's cursor (from offsets[c, dc])."""
    D = offsets.shape[1] - 1
    W = (D + 63) // 64
    for c in range(c0, c1):
        at = offsets[c, :D].copy()
        for e in range(near_off[c], near_off[c + 1]):
            s, k = near_sph[e], near_key[e]
            for wd in range(W):
                w = mask[e * W + wd]
                while w != 0:
                    dc = wd * 64 + _lowest_bit(w)
                    w &= w - np.uint64(1)
                    entries[at[dc]] = s
                    keys[at[dc]] = k
                    at[dc] += 1


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def first_legs(k0, k1, orig, ref, d, lo, hi, pad, M, far_at, world_at, far, s, t1, dc, inbox):
    """``RayClassification._first_legs`` (rays k0..k1-1) without the brute force, from the raw origins ``orig`` (local:
    orig - ref): far[k] when the ray is beyond the pad's cover (:func:`..geometry.frame.far_rays`: the
    local origin's largest |coordinate| above ``far_at``, or, ``world_at`` > 0 (float32), the world
    origin's above ``world_at``), left to the caller's brute force; for the others the box clip
    (:func:`..geometry.slab.clip`, t >= 0, exit widened by 2 gamma(3)) against [lo, hi], the first
    leg's start s = max(t0 - pad, 0) (0 for t0 <= 0), the exit t1 and the direction cell
    (:func:`..geometry.direction_cube.cell_of` on the M x M cube), the same operations."""
    half = M / 2.0
    for k in range(k0, k1):
        inbox[k] = False
        ox, oy, oz = orig[k, 0] - ref[0], orig[k, 1] - ref[1], orig[k, 2] - ref[2]
        fk = max(max(max(abs(ox), abs(oy)), abs(oz)), 0.0) > far_at
        if world_at > 0.0:
            fk = fk or max(max(max(abs(ox + ref[0]), abs(oy + ref[1])), abs(oz + ref[2])), 0.0) > world_at
        far[k] = fk
        if fk:
            continue
        near, fa = slab(ox, d[k, 0], lo[0], hi[0])
        n_a, f_a = slab(oy, d[k, 1], lo[1], hi[1])
        near, fa = max(near, n_a), min(fa, f_a)
        n_a, f_a = slab(oz, d[k, 2], lo[2], hi[2])
        near, fa = max(near, n_a), min(fa, f_a)
        t0 = max(near, 0.0)
        if fa - fa == 0.0:  # finite
            fa = fa + abs(fa) * (2.0 * GAMMA3)
        if not t0 <= fa:
            continue
        inbox[k] = True
        s[k] = max(t0 - pad, 0.0) if t0 > 0 else 0.0
        t1[k] = fa
        x, y, z = d[k, 0], d[k, 1], d[k, 2]
        ax, ay, az = abs(x), abs(y), abs(z)
        is_x = ax >= ay and ax >= az  # the lowest axis among ties (face_uv)
        is_z = (not is_x) and az > ay
        axis = 0 if is_x else (2 if is_z else 1)
        big = ax if is_x else (az if is_z else ay)
        neg = (x if is_x else (z if is_z else y)) < 0
        u = (y if is_x else x) / big
        v = (y if is_z else z) / big
        iu = min(max(np.int64(np.floor((u + 1.0) * half)), 0), M - 1)
        iv = min(max(np.int64(np.floor((v + 1.0) * half)), 0), M - 1)
        dc[k] = ((axis + 3 * neg) * M + iu) * M + iv


@njit(inline="always", cache=True)
def _disc(ox, oy, oz, dx, dy, dz, cx, cy, cz, r):
    """The discriminant of :func:`.sphere.pair_hit`, its operations: pair_hit is inf unless it is >= 0."""
    fx, fy, fz = ox - cx, oy - cy, oz - cz
    b = -(fx * dx + fy * dy + fz * dz)
    lx, ly, lz = fx + b * dx, fy + b * dy, fz + b * dz
    return r * r - (lx * lx + ly * ly + lz * lz)


@njit(inline="always", cache=True)
def _disc4(ox, oy, oz, dx, dy, dz, sp, s0, s1, s2, s3):
    """Whether any of spheres s0..s3 (rows of ``sp``) has a discriminant >= 0 (:func:`_disc`): one branch
    for four entries."""
    g0 = _disc(ox, oy, oz, dx, dy, dz, sp[s0, 0], sp[s0, 1], sp[s0, 2], sp[s0, 3])
    g1 = _disc(ox, oy, oz, dx, dy, dz, sp[s1, 0], sp[s1, 1], sp[s1, 2], sp[s1, 3])
    g2 = _disc(ox, oy, oz, dx, dy, dz, sp[s2, 0], sp[s2, 1], sp[s2, 2], sp[s2, 3])
    g3 = _disc(ox, oy, oz, dx, dy, dz, sp[s3, 0], sp[s3, 1], sp[s3, 2], sp[s3, 3])
    return (g0 >= 0) | (g1 >= 0) | (g2 >= 0) | (g3 >= 0)


@njit(inline="always", cache=True)
def _guess(k, orig, ref, d, s, lo, width, cells, row):
    """The row of ray k's origin cell at s[k], about (multiplying by 1 / width: a cache hint only)."""
    sk = s[k]
    return _guess_at(orig[k, 0] - ref[0] + sk * d[k, 0], orig[k, 1] - ref[1] + sk * d[k, 1],
                     orig[k, 2] - ref[2] + sk * d[k, 2], lo, width, cells, row)


@njit(inline="always", cache=True)
def _guess_at(x, y, z, lo, width, cells, row):
    """The row of the origin cell about (x, y, z) (local; a cache hint only)."""
    nx, ny, nz = cells[0], cells[1], cells[2]
    i = min(max(np.int64((x - lo[0]) * (1.0 / width[0])), 0), nx - 1)
    j = min(max(np.int64((y - lo[1]) * (1.0 / width[1])), 0), ny - 1)
    l = min(max(np.int64((z - lo[2]) * (1.0 / width[2])), 0), nz - 1)
    return row[(i * ny + j) * nz + l]


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def legs(a0, a1, act, orig, ref, d, sp, o_s, d_s, sp_s, single, own, dc, s, t1, row, offsets, pool, keys, stamp,
         tick, lo, hi, width, cells, tol, q, H, best_t, best_i, tests, steps, need, mailbox, prev):
    """Run rays act[a0:a1] from their leg start s (m,) until done (need = -1) or at an unbuilt origin cell
    (need = its id).  orig (m, 3) the raw origins (local: orig - ref) and d (m, 3) the directions,
    float64 (cells, bounds, and the raw rays of the float64 test); ``sp`` (n, 4) the raw spheres (x, y, z,
    r) in float64, or, ``single``, o_s/d_s the raw rays and sp_s the raw spheres in float32 (one
    compiled signature serves both dtypes: the unused arrays are empty); own (m,) origin sphere; dc (m,) direction cell; t1 (m,) box exit;
    row/offsets/pool/keys the built lists and their lb keys (lb = key q - tol, non-decreasing along a
    list); stamp (cells,) set to ``tick`` for every cell used (the eviction order).  Per chunk the
    entries with lb <= the best hit are tested (lb being a lower bound of t, an entry past the current
    best cannot win, so the walk may stop there, or test a few entries beyond it, as the NumPy code's
    full chunk, and find nothing closer), four at a time: their discriminants first, the exact test
    only when one of them is >= 0 (and only of the entries not marked: see below); counted when lb <=
    the chunk's final best.

    With ``mailbox`` an entry on the ray's previous leg's list is neither tested nor counted (testing
    it again changes nothing: it was tested then, or could not win).  The chunk's own ``mark`` (n
    stamps) holds, per sphere, the number of the last leg whose list held it (a number no other leg of
    the chunk uses): a leg writes its number while it counts its entries, and the rest of its list when
    the ray goes on, so the next leg reads the previous list's marks without walking it again; a ray
    resuming after a wait marks its previous leg's list (origin cell prev[k], kept built by the caller)
    first.  Updates s, best_t, best_i, tests, steps, prev in place."""
    nx, ny, nz = cells[0], cells[1], cells[2]
    step = H * (1.0 - 1e-9)
    mark = np.empty(max(sp.shape[0], sp_s.shape[0]) if mailbox else 0, np.int32)
    for e in range(mark.size):  # np.zeros by a loop: its code costs compile time
        mark[e] = 0
    serial = 0
    flat = offsets.reshape(offsets.size)
    D1 = offsets.shape[1]
    for a in range(a0, a1):
        k = act[a]
        # the scout (cache hints only, no value depends on them): the offsets of the list of ray a + 2's
        # first leg, and the head of ray a + 1's list (its offsets hinted one ray ago)
        if a + 2 < a1:
            g = _guess(act[a + 2], orig, ref, d, s, lo, width, cells, row)
            if g >= 0:
                prefetch(flat, g * D1 + dc[act[a + 2]])
        if a + 1 < a1:
            g = _guess(act[a + 1], orig, ref, d, s, lo, width, cells, row)
            if g >= 0:
                h = flat[g * D1 + dc[act[a + 1]]]
                prefetch(pool, h)
                prefetch(keys, h)
        need[k] = -1
        ox, oy, oz = orig[k, 0] - ref[0], orig[k, 1] - ref[1], orig[k, 2] - ref[2]
        dx, dy, dz = d[k, 0], d[k, 1], d[k, 2]
        fx, fy, fz = row3(o_s, k, single)
        gx, gy, gz = row3(d_s, k, single)
        rx, ry, rz = orig[k, 0], orig[k, 1], orig[k, 2]
        mine = own[k]
        dck = dc[k]
        sk = s[k]
        bt, bi = best_t[k], best_i[k]
        nt, ns = tests[k], steps[k]
        last = prev[k]  # the origin cell of the ray's previous leg (-1: none)
        cur = -1  # the previous leg's number in ``mark`` (-1: no previous leg)
        if mailbox and last >= 0:  # resumed after a wait: this chunk has not seen its previous list
            serial += 1
            cur = serial
            pr = row[last]
            for e in range(offsets[pr, dck], offsets[pr, dck + 1]):
                mark[pool[e]] = cur
        while True:
            px = min(max(ox + sk * dx, lo[0]), hi[0])
            py = min(max(oy + sk * dy, lo[1]), hi[1])
            pz = min(max(oz + sk * dz, lo[2]), hi[2])
            i = min(max(np.int64(np.floor((px - lo[0]) / width[0])), 0), nx - 1)
            j = min(max(np.int64(np.floor((py - lo[1]) / width[1])), 0), ny - 1)
            l = min(max(np.int64(np.floor((pz - lo[2]) / width[2])), 0), nz - 1)
            oc = (i * ny + j) * nz + l
            rw = row[oc]
            if rw < 0:
                need[k] = oc
                break
            serial += 1
            here = serial  # this leg's number in ``mark``
            # the scout for the next leg (a hint): its list's offsets now, its head after the first chunk
            nxt = _guess_at(ox + (sk + step) * dx, oy + (sk + step) * dy, oz + (sk + step) * dz, lo, width, cells, row)
            if nxt >= 0:
                prefetch(flat, nxt * D1 + dck)
            if stamp[oc] != tick:  # written once a round: the threads do not share the line for nothing
                stamp[oc] = tick
            ns += 1
            off = sk * (1.0 - 1e-12)
            pos, end = offsets[rw, dck], offsets[rw, dck + 1]
            done = pos  # the entries before ``done`` carry this leg's mark
            C = 16
            while pos < end:
                stop = min(pos + C, end)
                e = pos
                while e < stop:
                    if (keys[e] * q - tol) + off > bt:  # the build's _box_lb for this cell
                        break
                    w = 4 if e + 4 <= stop else 1  # four entries, or a list's tail one at a time
                    hit = True
                    if w == 4:
                        s0, s1, s2, s3 = pool[e], pool[e + 1], pool[e + 2], pool[e + 3]
                        if single:
                            hit = _disc4(fx, fy, fz, gx, gy, gz, sp_s, s0, s1, s2, s3)
                        else:
                            hit = _disc4(rx, ry, rz, dx, dy, dz, sp, s0, s1, s2, s3)
                    if hit:  # one exact test site per dtype (each inlined copy costs compile time)
                        for u in range(e, e + w):
                            sph = pool[u]
                            if sph != mine and (cur < 0 or mark[sph] != cur):
                                if single:
                                    t = pair_hit(fx, fy, fz, gx, gy, gz, sp_s[sph, 0], sp_s[sph, 1], sp_s[sph, 2],
                                                 sp_s[sph, 3])
                                else:
                                    t = pair_hit(rx, ry, rz, dx, dy, dz, sp[sph, 0], sp[sph, 1], sp[sph, 2], sp[sph, 3])
                                if closer(t, sph, bt, bi):
                                    bt, bi = t, sph
                    e += w
                if nxt >= 0 and bt > sk + step:  # the ray may go on: hint the next list's head
                    h = flat[nxt * D1 + dck]
                    prefetch(pool, h)
                    prefetch(keys, h)
                    nxt = -1
                e = pos
                while e < stop:  # N_I: the entries with lb <= the new best (a prefix), marked as this leg's
                    if (keys[e] * q - tol) + off > bt:
                        break
                    sph = pool[e]
                    if sph != mine and (cur < 0 or mark[sph] != cur):
                        nt += 1
                    if mailbox:
                        mark[sph] = here
                    e += 1
                done = e
                # the chunk's last column (an entry past the list's end only when the list ends here)
                if not (pos + C < end and (keys[pos + C - 1] * q - tol) + off <= bt):
                    break
                pos += C
                C = min(2 * C, 256)
            last = oc
            s_next = sk + step
            if not (bt > sk + step and s_next <= t1[k]):
                break
            if mailbox:  # the ray goes on: the rest of this list is the next leg's mailbox too
                for e in range(done, offsets[rw, dck + 1]):
                    mark[pool[e]] = here
                cur = here
            sk = s_next
        s[k], best_t[k], best_i[k], tests[k], steps[k], prev[k] = sk, bt, bi, nt, ns, last

