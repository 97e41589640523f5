"""The uniform grid compiled (section 5.2): per ray the 3DDDA of Amanatides and Woo (1987), pbrt style.

Per ray, as :meth:`..algorithms.grid.Grid._intersect` does for a working set, operation for operation
(the same bits): clip to the box (the box grown by the pad if only that is met), enter the cell of the
entry point, then per cell count N_I (the list, less the mailbox's ``skips``, less the ambiguous
entries a walk back along the path finds listed earlier, less the ray's own sphere), test the list
(the float32 line filter, then :func:`.sphere.pair_hit` on the raw coordinates), and step the exit
axis (nearest next plane, ties x before y before z) unless the best hit lies in the cell
(t_best <= t_exit) or the ray leaves the grid.  Rays whose origin is beyond the pad's cover are
flagged ``far`` (the caller answers them by the brute force).  Lengths in the scene's unit.

The build with the numba backend: :func:`list_entries` (the NumPy build's lists by a counting sort).
Layout (made once per structure by the caller, :func:`cell_records`, :func:`sphere_rows` and the build's
ambiguity bits, or :func:`entry_masks` on a NumPy-built structure):
one record per cell (list start and stop, the mailbox's six counts with the ambiguity flag), so a cell
visit reads one record; the spheres' (x, y, z, r) in list order, so a cell's spheres are contiguous
and the exact test needs no gather (the NumPy path's float32 line filter only saves NumPy gathers: a
conservative filter keeps every hit, so testing every entry exactly gives the same best hit, and N_I
is counted from the lists either way); per entry a bit per direction marking the ambiguous entries.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..geometry.slab import GAMMA3
from .prefetch import prefetch, prefetch_rows
from .slab import slab
from .sphere import closer, pair_hit

CHUNK = 1024  # rays per work item of runtime.parallel_for (one path buffer each), at least ...
CHUNK_MAX = 8192  # ... and at most: each chunk returns to Python (the GIL, the next call), which cost
# about 10 % of the CPU time at 1024 rays a chunk on a loaded machine (docs/algorithms/grid.md)
CHUNKS_PER_THREAD = 8  # chunks per thread at least (so a late thread leaves little for the others)
AHEAD = 2  # cells the prefetching scout runs ahead of the walk (at most 6: the path ring holds 8 cells)


def chunk(m: int, threads: int) -> int:
    """Rays per work item for a batch of ``m`` rays on ``threads`` threads: m / (CHUNKS_PER_THREAD
    threads), within [CHUNK, CHUNK_MAX] (the answers do not depend on it: each ray is walked alone)."""
    return max(CHUNK, min(CHUNK_MAX, m // (CHUNKS_PER_THREAD * max(1, threads))))


@njit(cache=True, error_model="numpy")
def slab_clip(ox, oy, oz, dx, dy, dz, lo, hi):
    """(t0, hit) of :func:`..geometry.slab.clip` for one ray (t_min = 0, exit widened by 2 gamma(3))."""
    near = -np.inf
    far = np.inf
    for a in range(3):
        o = ox if a == 0 else (oy if a == 1 else oz)
        d = dx if a == 0 else (dy if a == 1 else dz)
        n_a, f_a = slab(o, d, lo[a], hi[a])
        near = n_a if n_a >= near else near
        far = f_a if f_a <= far else far
    t0 = near if near >= 0.0 else 0.0
    if far - far == 0.0:  # finite
        far = far + abs(far) * (2.0 * GAMMA3)
    return t0, t0 <= far


@njit(cache=True, error_model="numpy")
def meets(s, i, j, k, c, r, planes, poff, pad):
    """Arvo's test of :meth:`..algorithms.grid.Grid.meets`: padded sphere ``s`` meets cell (i, j, k)."""
    dist2 = 0.0
    for a in range(3):
        idx = i if a == 0 else (j if a == 1 else k)
        lo_p = planes[poff[a] + idx]
        hi_p = planes[poff[a] + idx + 1]
        x = c[s, a]
        g = lo_p - x
        h = x - hi_p
        g = g if g >= h else h
        g = g if g >= 0.0 else 0.0
        dist2 += g * g
    rp = r[s] + pad
    return dist2 <= rp * rp


@njit(cache=True, error_model="numpy")
def index_box(s, c, r, pad, lo, width, cells, planes, poff, box):
    """``box`` = (lo_i, lo_j, lo_k, hi_i, hi_j, hi_k): :meth:`..algorithms.grid.Grid._sphere_boxes` of sphere s."""
    rp = r[s] + pad
    for a in range(3):
        top = cells[a] - 1
        x = c[s, a]
        lo_f = np.floor((x - rp - lo[a]) / width[a])
        hi_f = np.floor((x + rp - lo[a]) / width[a])
        lo_f = 0.0 if lo_f < 0.0 else (float(top) if lo_f > top else lo_f)
        hi_f = 0.0 if hi_f < 0.0 else (float(top) if hi_f > top else hi_f)
        lo_i, hi_i = int(lo_f), int(hi_f)
        if lo_i > 0 and x - rp <= planes[poff[a] + lo_i]:
            lo_i -= 1
        if hi_i < top and x + rp >= planes[poff[a] + hi_i + 1]:
            hi_i += 1
        box[a], box[3 + a] = lo_i, hi_i


@njit(cache=True, error_model="numpy")
def in_box(i, j, k, boxes, s):
    return (boxes[0, s] <= i <= boxes[3, s] and boxes[1, s] <= j <= boxes[4, s]
            and boxes[2, s] <= k <= boxes[5, s])


@njit(cache=True, error_model="numpy")
def enter(q, o, d, ref, far_lim, world_lim, lo, hi, lo_pad, hi_pad, width, cells):
    """(status, t_cur, ox, oy, oz, dx, dy, dz, i, j, k) of ray q: status 0 misses the (padded) box,
    1 is far (brute force), 2 enters at t_cur in cell (i, j, k); (ox, oy, oz) its local origin,
    (dx, dy, dz) its direction (-0.0 made +0.0)."""
    ox, oy, oz = o[q, 0] - ref[0], o[q, 1] - ref[1], o[q, 2] - ref[2]
    dx, dy, dz = d[q, 0] + 0.0, d[q, 1] + 0.0, d[q, 2] + 0.0
    big = max(max(max(0.0, abs(ox)), abs(oy)), abs(oz))
    wbig = max(max(max(0.0, abs(ox + ref[0])), abs(oy + ref[1])), abs(oz + ref[2]))
    if big > far_lim or (world_lim > 0.0 and wbig > world_lim):
        return 1, 0.0, ox, oy, oz, dx, dy, dz, 0, 0, 0
    t_cur, hit = slab_clip(ox, oy, oz, dx, dy, dz, lo, hi)
    if not hit:  # only the box grown by the pad: enter there
        t_cur, hit = slab_clip(ox, oy, oz, dx, dy, dz, lo_pad, hi_pad)
        if not hit:
            return 0, 0.0, ox, oy, oz, dx, dy, dz, 0, 0, 0
    i = cell_index(ox + t_cur * dx, lo[0], width[0], cells[0])
    j = cell_index(oy + t_cur * dy, lo[1], width[1], cells[1])
    k = cell_index(oz + t_cur * dz, lo[2], width[2], cells[2])
    return 2, t_cur, ox, oy, oz, dx, dy, dz, i, j, k


@njit(inline="always", cache=True, error_model="numpy")
def cell_index(x, lo, width, cells):
    """The cell of coordinate x along one axis (floor((x - lo) / width), clamped to the grid)."""
    v = np.floor((x - lo) / width)
    top = cells - 1
    v = 0.0 if v < 0.0 else (float(top) if v > top else v)
    return int(v)


@njit(cache=True, error_model="numpy")
def list_entries(fill, c, r, pad, lo, width, cells, planes, poff, exact, mailbox, boxes, counts, skips, amb, cursor,
                 lists, entry, mask):
    """The lists of :meth:`..algorithms.grid.Grid._build_lists`, compiled: a counting sort in two calls,
    spheres in index order (so a cell lists them in index order, as the NumPy build's stable sort).

    ``fill`` False: each sphere's index box B_s into ``boxes`` (6, n) (:func:`index_box`) and the
    entries per cell into ``counts`` (int64, zeroed by the caller).  ``fill`` True: entry p =
    ``cursor[cell]`` (then incremented; the offsets) gets its sphere in ``lists`` and its filter copy
    in ``entry`` (4, entries) float32 (centre less the cell's lower corner, r^2) and, with ``mailbox``,
    per (6 cell + direction) the skipped entries go into ``skips`` and (exact criterion) the ambiguous
    ones into ``amb`` (int64, zeroed by the caller) and the entry's ambiguity bits into ``mask`` (those
    of :func:`entry_masks`): the neighbour tests once per entry, in the second call only.  Arvo's test per axis as ``_chunk_entries`` (the same floats in the same order:
    (g_x^2 + g_y^2) + g_z^2 <= (r + pad)^2), so the lists are the NumPy build's bit for bit."""
    n = c.shape[0]
    n1, n2 = cells[1], cells[2]
    box = np.empty(6, np.int64)
    span = 1
    for s in range(n):
        if not fill:
            index_box(s, c, r, pad, lo, width, cells, planes, poff, box)
            for a in range(6):
                boxes[a, s] = box[a]
        for a in range(3):
            span = max(span, boxes[3 + a, s] - boxes[a, s] + 1)
    g2 = np.empty((3, span), np.float64)  # per axis the squared distance to each slab of B_s
    tv, mv = np.empty(3, np.int64), np.empty(3, np.int64)  # an entry's place in B_s per axis, B_s's spans
    for s in range(n):
        rp = r[s] + pad
        rp2 = rp * rp
        l0, l1, l2 = boxes[0, s], boxes[1, s], boxes[2, s]
        m0, m1, m2 = boxes[3, s] - l0 + 1, boxes[4, s] - l1 + 1, boxes[5, s] - l2 + 1
        mv[0], mv[1], mv[2] = m0, m1, m2
        for a in range(3):
            x = c[s, a]
            for t in range(boxes[3 + a, s] - boxes[a, s] + 1):
                idx = poff[a] + boxes[a, s] + t
                g = planes[idx] - x
                h = x - planes[idx + 1]
                g = g if g >= h else h
                g = g if g >= 0.0 else 0.0
                g2[a, t] = g * g
        for t0 in range(m0):
            for t1 in range(m1):
                d01 = g2[0, t0] + g2[1, t1]
                for t2 in range(m2):
                    if exact and not d01 + g2[2, t2] <= rp2:
                        continue
                    cell = ((l0 + t0) * n1 + l1 + t1) * n2 + l2 + t2
                    if not fill:
                        counts[cell] += 1
                        continue
                    p = cursor[cell]
                    cursor[cell] = p + 1
                    lists[p] = s
                    entry[0, p] = c[s, 0] - planes[poff[0] + l0 + t0]
                    entry[1, p] = c[s, 1] - planes[poff[1] + l1 + t1]
                    entry[2, p] = c[s, 2] - planes[poff[2] + l2 + t2]
                    entry[3, p] = r[s] * r[s]
                    if not mailbox:
                        continue
                    # neighbour k = 2a (lower on axis a) or 2a + 1 (upper) inside B_s: a skip when it
                    # lists the sphere (weak: always), else (exact) ambiguous, and then the entry's bit k
                    bits = 0
                    tv[0], tv[1], tv[2] = t0, t1, t2
                    for k in range(6):
                        a = k >> 1
                        ta = tv[a]
                        if ta == (mv[a] - 1 if k & 1 else 0):
                            continue
                        tv[a] = ta + (1 if k & 1 else -1)
                        on = not exact or g2[0, tv[0]] + g2[1, tv[1]] + g2[2, tv[2]] <= rp2
                        tv[a] = ta
                        if on:
                            skips[6 * cell + k] += 1
                        else:
                            amb[6 * cell + k] += 1
                            bits |= 1 << k
                    if exact:
                        mask[p] = bits


@njit(cache=True)
def sphere_rows(lists, centres, radii, sph):
    """``sph[p]`` = (x, y, z, r) of the sphere of entry p (the kernel's copy of the list's spheres)."""
    for p in range(lists.shape[0]):
        s = lists[p]
        sph[p, 0], sph[p, 1], sph[p, 2], sph[p, 3] = centres[s, 0], centres[s, 1], centres[s, 2], radii[s]


@njit(cache=True)
def cell_records(offsets, skips, ambiguous, mailbox, resolve, rec):
    """``rec`` (cells, 8): list start, list stop and per neighbour direction k (0..5) the mailbox's
    skips * 2 + (ambiguous entries > 0) of the cell (zero without the mailbox)."""
    for f in range(rec.shape[0]):
        rec[f, 0], rec[f, 1] = offsets[f], offsets[f + 1]
        for k in range(6):
            v = 0
            if mailbox:
                v = 2 * np.int64(skips[6 * f + k])
                if resolve and ambiguous[6 * f + k] > 0:
                    v += 1
            rec[f, 2 + k] = v


@njit(cache=True, error_model="numpy")
def entry_masks(offsets, lists, cells, boxes, c, r, planes, poff, pad, mask):
    """``mask[p]`` bit k: entry p's sphere s has the neighbour of p's cell in direction k (k = 2a: the
    lower neighbour on axis a, 2a + 1: the upper) inside its index box but does not meet it, the
    condition under which the walk resolves the entry by looking back along the path."""
    n0, n1, n2 = cells[0], cells[1], cells[2]
    for i in range(n0):
        for j in range(n1):
            for k in range(n2):
                f = (i * n1 + j) * n2 + k
                for p in range(offsets[f], offsets[f + 1]):
                    s = lists[p]
                    bits = 0
                    for came in range(6):
                        ax, dv = came // 2, (-1 if came % 2 == 0 else 1)
                        pi, pj, pk = i + (dv if ax == 0 else 0), j + (dv if ax == 1 else 0), k + (dv if ax == 2 else 0)
                        if pi < 0 or pj < 0 or pk < 0 or pi >= n0 or pj >= n1 or pk >= n2:
                            continue
                        if in_box(pi, pj, pk, boxes, s) and not meets(s, pi, pj, pk, c, r, planes, poff, pad):
                            bits |= 1 << came
                    mask[p] = bits


@njit(inline="always", cache=True, error_model="numpy")
def scout_step(ci, cj, ck, cnx, cny, cnz, sx, sy, sz, ux, uy, uz, bx, by, bz, ox, oy, oz, dx, dy, dz, planes, p0, p1,
               p2, n0, n1, n2):
    """One DDA step (the walk's exit rule: the nearest next plane, ties x before y before z): the
    next cell's indices and plane distances, its flat id (-1: outside the grid), the exit parameter
    of the cell left and the mailbox direction of the step."""
    if cnx <= cny and cnx <= cnz:
        t_exit, came = cnx, bx
        ci += sx
        cnx = (planes[p0 + ci + ux] - ox) / dx if 0 <= ci < n0 else np.inf
    elif cny <= cnz:
        t_exit, came = cny, by
        cj += sy
        cny = (planes[p1 + cj + uy] - oy) / dy if 0 <= cj < n1 else np.inf
    else:
        t_exit, came = cnz, bz
        ck += sz
        cnz = (planes[p2 + ck + uz] - oz) / dz if 0 <= ck < n2 else np.inf
    flat = (ci * n1 + cj) * n2 + ck if (0 <= ci < n0 and 0 <= cj < n1 and 0 <= ck < n2) else -1
    return ci, cj, ck, cnx, cny, cnz, flat, t_exit, came


@njit(nogil=True, cache=True, error_model="numpy")
def intersect(q0, q1, o, d_k, o_s, d_s, own, ref, far_lim, world_lim, lo, hi, lo_pad, hi_pad, width, cells, planes,
              poff, rec, lists, sph, sph_s, amb_mask, boxes, mailbox, exact, resolve, c_loc, r, pad, single,
              best_t, best_i, tests, steps, far):
    """First hits, N_I and steps of rays q0..q1-1 of (o, d_k) (m, 3) [float64, world; ``d_k`` with -0.0
    made +0.0], one after the other (the walk's state in scalars; chunks of rays on threads:
    ``runtime.parallel_for``, which writes only the chunk's items of the outputs).  ``o_s``/``d_s``
    and ``sph_s`` the same in float32 for ``single`` (one compiled signature serves both dtypes),
    ``own`` (m,) the sphere each ray leaves (-1: none).  The grid: box ``lo``/``hi`` (and grown by the
    pad), ``width``, ``cells`` per axis, flat ``planes`` (axis a from ``poff[a]``), the cell records
    ``rec`` (:func:`cell_records`), the list's sphere ids ``lists`` and their (x, y, z, r) ``sph``
    (entries, 4) [world], the ambiguity bits ``amb_mask`` (:func:`entry_masks`) and (``resolve``:
    exact criterion with the mailbox) the index ``boxes`` (6, n); ``c_loc`` the local centres, ``r``
    the radii [float64].  ``world_lim`` > 0: the float32 far rule; ``far[q]`` set for rays the
    caller answers by the brute force."""
    n0, n1, n2 = cells[0], cells[1], cells[2]
    p0, p1, p2 = poff[0], poff[1], poff[2]
    hist = np.empty((n0 + n1 + n2 + 1, 3), np.int64)  # the cells visited (exact mailbox's walk back)
    obox = np.empty(6, np.int64)
    # the path: cell r of the ray in slot r & 7 (the scout writes up to AHEAD + 1 cells ahead of the walk)
    p_flat = np.empty(8, np.int64)
    p_ijk = np.empty((8, 3), np.int64)
    p_exit = np.empty(8, np.float64)
    p_came = np.empty(8, np.int64)
    # the next ray is entered one ray ahead, its first cell's record prefetched (and its spheres
    # after the current ray's first cell): a ray's first cell is otherwise two dependent cache misses
    nxt = (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0)
    if q0 < q1:
        nxt = enter(q0, o, d_k, ref, far_lim, world_lim, lo, hi, lo_pad, hi_pad, width, cells)
    for q in range(q0, q1):
        status, t_cur, ox, oy, oz, dx, dy, dz, i, j, k = nxt
        nflat = -1
        if q + 1 < q1:
            nxt = enter(q + 1, o, d_k, ref, far_lim, world_lim, lo, hi, lo_pad, hi_pad, width, cells)
            if nxt[0] == 2:
                nflat = (nxt[8] * n1 + nxt[9]) * n2 + nxt[10]
                prefetch(rec, nflat)
        if status == 1:
            far[q] = True
        if status != 2:
            continue
        sx = (1 if dx > 0 else 0) - (1 if dx < 0 else 0)
        sy = (1 if dy > 0 else 0) - (1 if dy < 0 else 0)
        sz = (1 if dz > 0 else 0) - (1 if dz < 0 else 0)
        ux, uy, uz = (1 if dx > 0 else 0), (1 if dy > 0 else 0), (1 if dz > 0 else 0)
        # the mailbox direction of a step per axis (2a: from the lower neighbour, 2a + 1: the upper)
        bx, by, bz = (1 if dx < 0 else 0), 2 + (1 if dy < 0 else 0), 4 + (1 if dz < 0 else 0)
        tnx = (planes[p0 + i + ux] - ox) / dx if dx != 0 else np.inf
        tny = (planes[p1 + j + uy] - oy) / dy if dy != 0 else np.inf
        tnz = (planes[p2 + k + uz] - oz) / dz if dz != 0 else np.inf
        # the scout: the DDA run AHEAD cells ahead of the walk (whatever the hits), writing the path
        # (cell, exit parameter, mailbox direction) the walk follows and prefetching the records of the
        # cells it reaches and the spheres of the one behind it (a cell costs a few dependent memory
        # reads otherwise); the walk stops at the same cell, the scout at most AHEAD + 1 cells later
        ci, cj, ck, cnx, cny, cnz = i, j, k, tnx, tny, tnz
        p_flat[0] = (i * n1 + j) * n2 + k
        p_ijk[0, 0], p_ijk[0, 1], p_ijk[0, 2] = i, j, k
        head = 0
        scout = p_flat[0]
        for _ in range(AHEAD):
            if scout >= 0:
                ci, cj, ck, cnx, cny, cnz, scout, t_exit, came = scout_step(
                    ci, cj, ck, cnx, cny, cnz, sx, sy, sz, ux, uy, uz, bx, by, bz, ox, oy, oz, dx, dy, dz, planes,
                    p0, p1, p2, n0, n1, n2)
                p_exit[head & 7] = t_exit
                head += 1
                h8 = head & 7
                p_flat[h8], p_came[h8] = scout, came
                p_ijk[h8, 0], p_ijk[h8, 1], p_ijk[h8, 2] = ci, cj, ck
                if scout >= 0:
                    prefetch(rec, scout)
        s_own = own[q]
        if s_own >= 0:
            index_box(s_own, c_loc, r, pad, lo, width, cells, planes, poff, obox)
        own_seen = False
        okx, oky, okz = o[q, 0], o[q, 1], o[q, 2]
        dkx, dky, dkz = d_k[q, 0], d_k[q, 1], d_k[q, 2]
        if single:
            o32x, o32y, o32z = o_s[q, 0], o_s[q, 1], o_s[q, 2]
            d32x, d32y, d32z = d_s[q, 0], d_s[q, 1], d_s[q, 2]
        else:
            o32x = o32y = o32z = d32x = d32y = d32z = np.float32(0.0)
        bt, bi = np.inf, -1
        n_i = 0
        came = 0
        cur = 0
        while True:
            slot = cur & 7
            flat = p_flat[slot]
            i, j, k = p_ijk[slot, 0], p_ijk[slot, 1], p_ijk[slot, 2]
            start = rec[flat, 0]
            stop = rec[flat, 1]
            n_i += stop - start
            if cur > 0:
                came = p_came[slot]
                v = rec[flat, 2 + came]
                n_i -= v >> 1
                if v & 1:  # ambiguous entries (exact mailbox): look back along the path
                    bit = 1 << came
                    for p in range(start, stop):
                        if amb_mask[p] & bit:
                            s = lists[p]
                            for h in range(cur - 2, -1, -1):  # walk back while inside B_s
                                hi_, hj_, hk_ = hist[h, 0], hist[h, 1], hist[h, 2]
                                if not in_box(hi_, hj_, hk_, boxes, s):
                                    break
                                if meets(s, hi_, hj_, hk_, c_loc, r, planes, poff, pad):
                                    n_i -= 1
                                    break
            if s_own >= 0:
                on = (obox[0] <= i <= obox[3] and obox[1] <= j <= obox[4] and obox[2] <= k <= obox[5])
                if on and exact:
                    on = meets(s_own, i, j, k, c_loc, r, planes, poff, pad)
                if on:
                    if not (mailbox and own_seen):
                        n_i -= 1
                    own_seen = True
            if resolve:
                hist[cur, 0], hist[cur, 1], hist[cur, 2] = i, j, k
            if scout >= 0:  # the spheres of the scout's cell (its record prefetched a cell ago), then on
                if single:
                    prefetch_rows(sph_s, rec[scout, 0], 4)
                else:
                    prefetch_rows(sph, rec[scout, 0], 2)
                ci, cj, ck, cnx, cny, cnz, scout, t_exit, came = scout_step(
                    ci, cj, ck, cnx, cny, cnz, sx, sy, sz, ux, uy, uz, bx, by, bz, ox, oy, oz, dx, dy, dz, planes,
                    p0, p1, p2, n0, n1, n2)
                p_exit[head & 7] = t_exit
                head += 1
                h8 = head & 7
                p_flat[h8], p_came[h8] = scout, came
                p_ijk[h8, 0], p_ijk[h8, 1], p_ijk[h8, 2] = ci, cj, ck
                if scout >= 0:
                    prefetch(rec, scout)
            if nflat >= 0 and cur == 0:  # the next ray's first spheres
                if single:
                    prefetch_rows(sph_s, rec[nflat, 0], 4)
                else:
                    prefetch_rows(sph, rec[nflat, 0], 2)
            for p in range(start, stop):
                if single:
                    t = pair_hit(o32x, o32y, o32z, d32x, d32y, d32z, sph_s[p, 0], sph_s[p, 1], sph_s[p, 2], sph_s[p, 3])
                else:
                    t = pair_hit(okx, oky, okz, dkx, dky, dkz, sph[p, 0], sph[p, 1], sph[p, 2], sph[p, 3])
                if t <= bt and t < np.inf:  # a candidate: now its id (the own sphere is never a hit)
                    s = lists[p]
                    if s != s_own and closer(t, s, bt, bi):
                        bt, bi = t, s
            # the exit (the scout's step): stop if the best hit lies in this cell or the ray leaves the grid
            if not bt > p_exit[slot]:
                break
            if p_flat[(cur + 1) & 7] < 0:
                break
            cur += 1
        best_t[q], best_i[q], tests[q], steps[q] = bt, bi, n_i, cur + 1
