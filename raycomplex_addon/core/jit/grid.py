"""The uniform grid compiled (section 5.2): per ray the 3DDDA of Amanatides and Woo (1987), pbrt style.

Per ray, as :meth:`..algorithms.grid.Grid._intersect` does for a working set, operation for operation
(the same bits): clip to the box (the box grown by the pad if only that is met), enter the cell of the
entry point, then per cell count N_I (the list, less the mailbox's ``skips``, less the ambiguous
entries a walk back along the path finds listed earlier, less the ray's own sphere), test the list
(the float32 line filter, then :func:`.sphere.pair_hit` on the raw coordinates), and step the exit
axis (nearest next plane, ties x before y before z) unless the best hit lies in the cell
(t_best <= t_exit) or the ray leaves the grid.  Rays whose origin is beyond the pad's cover are
flagged ``far`` (the caller answers them by the brute force).  Lengths in the scene's unit.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..geometry.slab import GAMMA3
from .slab import slab
from .sphere import closer, pair_hit

CHUNK = 1024  # rays per parallel work item (one path buffer each)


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
def enter(q, o, d, ref, far_lim, world_lim, lo, hi, lo_pad, hi_pad, width, cells, ol, dl, ijk):
    """(status, t_cur) of ray q: 0 misses the (padded) box, 1 is far (brute force), 2 enters at t_cur
    in cell ``ijk``; ``ol``/``dl`` get its local origin and direction (-0.0 made +0.0)."""
    big = 0.0
    wbig = 0.0
    for a in range(3):
        ol[a] = o[q, a] - ref[a]
        dl[a] = d[q, a] + 0.0
        big = max(big, abs(ol[a]))
        wbig = max(wbig, abs(ol[a] + ref[a]))
    if big > far_lim or (world_lim > 0.0 and wbig > world_lim):
        return 1, 0.0
    t_cur, hit = slab_clip(ol[0], ol[1], ol[2], dl[0], dl[1], dl[2], lo, hi)
    if not hit:  # only the box grown by the pad: enter there
        t_cur, hit = slab_clip(ol[0], ol[1], ol[2], dl[0], dl[1], dl[2], lo_pad, hi_pad)
        if not hit:
            return 0, 0.0
    for a in range(3):
        x = ol[a] + t_cur * dl[a]
        v = np.floor((x - lo[a]) / width[a])
        top = cells[a] - 1
        v = 0.0 if v < 0.0 else (float(top) if v > top else v)
        ijk[a] = int(v)
    return 2, t_cur


@njit(parallel=True, cache=True)
def intersect(o, d, o_k, d_k, o_s, d_s, own, ref, far_lim, world_lim, lo, hi, lo_pad, hi_pad, width, cells, planes, poff,
              offsets, lists, entry, neg_margin, skips, ambiguous, boxes, mailbox, exact, resolve,
              c_loc, r, pad, c_k, r_k, c_s, r_s, single, best_t, best_i, tests, steps, far):
    """First hits, N_I and steps of rays (o, d) (m, 3) [float64, world]; ``o_k``/``d_k`` and ``c_k``/``r_k``
    the rays and spheres for the float64 kernel (``d`` with -0.0 made +0.0), ``o_s``/``d_s``/``c_s``/``r_s``
    the same in float32 for ``single`` (one compiled signature serves both dtypes), ``own``
    (m,) the sphere each ray leaves (-1: none).  The grid: box ``lo``/``hi`` (and grown by the pad),
    ``width``, ``cells`` per axis, flat ``planes`` (axis a from ``poff[a]``), CSR ``offsets``/``lists``,
    the filter's ``entry`` (entries, 4) float32 (the structure's rows interleaved) and ``neg_margin`` (float32), the mailbox's ``skips`` and
    (``resolve``: exact criterion) ``ambiguous`` per 6 cell + direction and the index ``boxes`` (6, n);
    ``c_loc`` the local centres, ``r`` the radii [float64].  ``world_lim`` > 0: the float32 far rule.
    Rays in chunks of ``CHUNK``, chunks in parallel (the parallel loop is kept tiny: numba's parfor
    passes over a large body cost tens of seconds of compilation)."""
    m = o.shape[0]
    nchunk = (m + CHUNK - 1) // CHUNK
    for ch in prange(nchunk):
        walk(ch * CHUNK, min(m, (ch + 1) * CHUNK), o, d, o_k, d_k, o_s, d_s, own, ref, far_lim, world_lim, lo, hi, lo_pad,
             hi_pad, width, cells, planes, poff, offsets, lists, entry, neg_margin, skips, ambiguous, boxes, mailbox,
             exact, resolve, c_loc, r, pad, c_k, r_k, c_s, r_s, single, best_t, best_i, tests, steps, far)


@njit(cache=True, error_model="numpy")
def walk(q0, q1, o, d, o_k, d_k, o_s, d_s, own, ref, far_lim, world_lim, lo, hi, lo_pad, hi_pad, width, cells, planes, poff,
         offsets, lists, entry, neg_margin, skips, ambiguous, boxes, mailbox, exact, resolve,
         c_loc, r, pad, c_k, r_k, c_s, r_s, single, best_t, best_i, tests, steps, far):
    """Rays q0..q1-1 of :func:`intersect`, one after the other."""
    n1, n2 = cells[1], cells[2]
    hist = np.empty((cells[0] + n1 + n2 + 1, 3), np.int64)  # the cells visited (exact mailbox's walk back)
    obox = np.empty(6, np.int64)
    ijk = np.empty(3, np.int64)
    step = np.empty(3, np.int64)
    back = np.empty(3, np.int64)
    t_next = np.empty(3, np.float64)
    ol = np.empty(3, np.float64)
    dl = np.empty(3, np.float64)
    for q in range(q0, q1):
        status, t_cur = enter(q, o, d, ref, far_lim, world_lim, lo, hi, lo_pad, hi_pad, width, cells, ol, dl, ijk)
        if status == 1:
            far[q] = True
        if status != 2:
            continue
        ox, oy, oz, dx, dy, dz = ol[0], ol[1], ol[2], dl[0], dl[1], dl[2]
        s_own = own[q]
        for a in range(3):
            step[a] = (1 if dl[a] > 0 else 0) - (1 if dl[a] < 0 else 0)
            back[a] = (1 if dl[a] < 0 else 0) + 2 * a
            if dl[a] != 0:
                t_next[a] = (planes[poff[a] + ijk[a] + (1 if dl[a] > 0 else 0)] - ol[a]) / dl[a]
            else:
                t_next[a] = np.inf
        if s_own >= 0:
            index_box(s_own, c_loc, r, pad, lo, width, cells, planes, poff, obox)
        own_seen = False
        okx, oky, okz = o_k[q, 0], o_k[q, 1], o_k[q, 2]
        dkx, dky, dkz = d_k[q, 0], d_k[q, 1], d_k[q, 2]
        d32x, d32y, d32z = np.float32(dx), np.float32(dy), np.float32(dz)
        bt, bi = np.inf, -1
        n_i = 0
        came = 0
        cur = 0
        while True:
            i, j, k = ijk[0], ijk[1], ijk[2]
            flat = (i * n1 + j) * n2 + k
            start = offsets[flat]
            stop = offsets[flat + 1]
            n_i += stop - start
            if mailbox and cur > 0:
                key = flat * 6 + came
                n_i -= skips[key]
                if resolve and ambiguous[key] > 0:
                    # the previous cell: one step back along the axis of the last step
                    ax = came // 2
                    pi, pj, pk = i, j, k
                    dv = -1 if came % 2 == 0 else 1
                    if ax == 0:
                        pi += dv
                    elif ax == 1:
                        pj += dv
                    else:
                        pk += dv
                    for p in range(start, stop):
                        s = lists[p]
                        if in_box(pi, pj, pk, boxes, s) and not meets(s, pi, pj, pk, c_loc, r, planes, poff, pad):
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
            if stop > start:
                qx = np.float32(ox + t_cur * dx - planes[poff[0] + i])
                qy = np.float32(oy + t_cur * dy - planes[poff[1] + j])
                qz = np.float32(oz + t_cur * dz - planes[poff[2] + k])
                for p in range(start, stop):
                    fx = entry[p, 0] - qx
                    fy = entry[p, 1] - qy
                    fz = entry[p, 2] - qz
                    b = fx * d32x + fy * d32y
                    b = b + fz * d32z
                    disc = b * b + entry[p, 3]
                    disc = disc - fx * fx
                    disc = disc - fy * fy
                    disc = disc - fz * fz
                    if disc >= neg_margin:
                        s = lists[p]
                        if s != s_own:
                            if single:
                                t = pair_hit(o_s[q, 0], o_s[q, 1], o_s[q, 2], d_s[q, 0], d_s[q, 1], d_s[q, 2],
                                             c_s[s, 0], c_s[s, 1], c_s[s, 2], r_s[s])
                            else:
                                t = pair_hit(okx, oky, okz, dkx, dky, dkz, c_k[s, 0], c_k[s, 1], c_k[s, 2], r_k[s])
                            if closer(t, s, bt, bi):
                                bt, bi = t, s
            # the exit: the nearest next plane, ties x before y before z
            t0_, t1_, t2_ = t_next[0], t_next[1], t_next[2]
            if t0_ <= t1_ and t0_ <= t2_:
                ax = 0
            elif t1_ <= t2_:
                ax = 1
            else:
                ax = 2
            t_exit = min(min(t0_, t1_), t2_)
            go = bt > t_exit
            t_cur = t_exit
            came = back[ax]
            c_new = ijk[ax] + step[ax]
            if c_new < 0 or c_new >= cells[ax]:
                go = False
            if not go:
                break
            ijk[ax] = c_new
            t_next[ax] = (planes[poff[ax] + c_new + (1 if step[ax] > 0 else 0)] - ol[ax]) / dl[ax]
            cur += 1
        best_t[q], best_i[q], tests[q], steps[q] = bt, bi, n_i, cur + 1
