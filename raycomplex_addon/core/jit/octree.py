"""The octree compiled: per ray, Revelles' parametric traversal front to back (section 5.2; Revelles,
Urena and Lastra 2000), rays in parallel chunks (``runtime.parallel_for``).

The same traversal as :meth:`..algorithms.octree.Octree._run`, one ray at a time instead of in lock
step, operation for operation in float64, so every node, N_I and step agrees: clip to the root
(:func:`..geometry.slab.clip`); start at the dense top's node (``Octree._start``); descend to the
leaf holding the ray at t_cur (first_node: child bit = mid-plane parameter t_m <= t_cur, XOR d < 0;
a zero component takes the origin's side); test the leaf's list less the own sphere and, with the
mailbox, the spheres tested before; stop when the best hit lies in the leaf (t_best <= t_exit) or the
ray leaves the root, else go to the neighbour through the exit face (new_node: pop to the level of
the highest bit where the coordinate on the exit axis changes, then descend).  A per-ray stack of
the ancestors (pbrt's todo stack) makes the pop one read; the next leaf's list is prefetched and the
float32 pre-filter is left out (why, and figures: docs/algorithms/octree.md, "Compiled backend").
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .prefetch import prefetch
from .slab import slab as _slab
from .sphere import closer, pair_hit, row3


@njit(inline="always", cache=True)
def _past(o, inv, zero, neg, plane, tc):
    """Whether the ray at t_cur lies on the upper side of ``plane`` (Revelles' first_node rule)."""
    if zero:
        return o > plane
    return ((plane - o) * inv <= tc) != neg


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _top_index(o, d, inv, zero, neg, tc, c, h, side, sc):
    """``Octree._start`` on one axis: the number of depth-D0 planes the ray at t_cur is past (the
    predicate is monotone over them), from the entry point's estimate, corrected until it agrees."""
    est = np.floor((o + tc * d - (c - h)) / (2.0 * h) * side)
    i = np.int64(0) if not np.isfinite(est) else np.int64(min(max(est, 0.0), side - 1.0))
    while True:
        if i >= 1 and not _past(o, inv, zero, neg, c + h * (i * sc - 1.0), tc):
            i -= 1
        elif i + 1 <= side - 1 and _past(o, inv, zero, neg, c + h * ((i + 1) * sc - 1.0), tc):
            i += 1
        else:
            return i


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _descend(node, level, i, j, l, tc, ox, oy, oz, ix, iy, iz, zx, zy, zz, gx, gy, gz, cen, half, scale, first_child, anc):
    """From ``node`` (integer coordinates i, j, l at ``level``) down to the leaf holding the ray at
    t_cur; the nodes entered go on the ancestor stack.  (leaf, level, i, j, l, internal nodes entered)."""
    entered = np.int64(0)
    fc = np.int64(first_child[node])
    while fc >= 0:
        s = scale[level + 1]
        i2, j2, l2 = 2 * i + 1, 2 * j + 1, 2 * l + 1
        bx = _past(ox, ix, zx, gx, cen[0] + half[0] * (i2 * s - 1.0), tc)
        by = _past(oy, iy, zy, gy, cen[1] + half[1] * (j2 * s - 1.0), tc)
        bz = _past(oz, iz, zz, gz, cen[2] + half[2] * (l2 * s - 1.0), tc)
        i, j, l = i2 - 1 + bx, j2 - 1 + by, l2 - 1 + bz
        node = fc + bx + 2 * by + 4 * bz
        level += 1
        anc[level] = node
        entered += 1
        fc = np.int64(first_child[node])
    return node, level, i, j, l, entered


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def intersect(lo, hi, o_world, d_world, c_ex, r_ex, o_s, d_s, c_s, r_s, single, own, ref, far_limit, world_limit, check_world,
              root_lo, root_hi, gamma2, cen, half, scale, first_child, parent, depth, offsets, spheres, top, top_depth,
              mailbox, n, t_out, i_out, tests_out, leaves_out, internal_out, far_out):
    """First hits of rays lo .. hi - 1 (``o_world``, ``d_world``: float64 world origins, unit directions)
    in the octree: one chunk of ``runtime.parallel_for``.

    The exact test's inputs: the world rays and ``c_ex``, ``r_ex`` (float64), or, ``single``, ``o_s``,
    ``d_s``, ``c_s``, ``r_s`` in float32 (one compiled signature serves both dtypes; the unused arrays
    are empty: a second specialisation of this kernel cost more compile than both tests in one); ``own`` the sphere a
    ray leaves (-1: none); ``ref`` the local origin; a ray with max |o - ref| > ``far_limit`` (or, with
    ``check_world``, max |o| > ``world_limit``) is flagged in ``far_out`` and left to the brute force.
    ``root_lo``/``root_hi`` the root box (local), ``gamma2`` = 2 gamma(3) (the slab test's widening),
    planes cen + half (i scale[level] - 1), and the tree as the NumPy build made it (``first_child``,
    ``parent``, ``depth``, CSR ``offsets``/``spheres``, the dense ``top`` of depth ``top_depth``).
    The chunk has its own mailbox of n stamps and its own ancestor stack, so results do not depend on
    the chunks or the thread count.  Writes t [unit], sphere (-1: miss), N_I, leaves and internal
    nodes entered per ray."""
    # the chunk's scratch: the mailbox, stamp[s] = the last ray that tested sphere s, and the
    # ancestor stack, anc[level] = the node entered at that level (levels 0 .. MAX_DEPTH_LIMIT = 40)
    stamp = np.empty(n if mailbox else 1, np.int64)
    for q in range(stamp.size):  # np.full by a loop: np.full's code costs compile time
        stamp[q] = -1
    anc = np.empty(64, np.int64)
    for k in range(lo, hi):
        t_out[k], i_out[k], tests_out[k], leaves_out[k], internal_out[k], far_out[k] = np.inf, -1, 0, 0, 0, False
        ox, oy, oz = o_world[k, 0] - ref[0], o_world[k, 1] - ref[1], o_world[k, 2] - ref[2]
        # beyond the margin's cover (frame.far_rays): left to the brute force
        if max(abs(ox), abs(oy), abs(oz)) > far_limit or (
                check_world and max(abs(ox + ref[0]), abs(oy + ref[1]), abs(oz + ref[2])) > world_limit):
            far_out[k] = True
            continue
        dx, dy, dz = d_world[k, 0], d_world[k, 1], d_world[k, 2]
        # enter the root (slab.clip with t_min = 0, the exit widened by 2 gamma(3) |t1|)
        nx, fx = _slab(ox, dx, root_lo[0], root_hi[0])
        ny, fy = _slab(oy, dy, root_lo[1], root_hi[1])
        nz, fz = _slab(oz, dz, root_lo[2], root_hi[2])
        tc = max(max(max(nx, ny), nz), 0.0)
        t1 = min(min(fx, fy), fz)
        if np.isfinite(t1):
            t1 = t1 + abs(t1) * gamma2
        if not tc <= t1:
            continue
        # 1/d; a zero (or subnormal: 1/d overflows) component is parallel to that axis's planes
        ix = 1.0 / dx if dx != 0 else np.inf
        iy = 1.0 / dy if dy != 0 else np.inf
        iz = 1.0 / dz if dz != 0 else np.inf
        zx, zy, zz = not np.isfinite(ix), not np.isfinite(iy), not np.isfinite(iz)
        gx, gy, gz = dx < 0, dy < 0, dz < 0  # -0.0 is not negative
        ex, ey, ez, vx, vy, vz = o_world[k, 0], o_world[k, 1], o_world[k, 2], dx, dy, dz
        sx, sy, sz = row3(o_s, k, single)
        wx, wy, wz = row3(d_s, k, single)
        me = own[k]
        best_t, best_i = np.inf, np.int64(-1)
        node, level, i, j, l = np.int64(0), np.int64(0), np.int64(0), np.int64(0), np.int64(0)
        if top_depth > 0:  # the dense top: the node the descent reaches at depth <= D0, its ancestors stacked
            side = np.int64(1) << top_depth
            sc = scale[top_depth]
            i = _top_index(ox, dx, ix, zx, gx, tc, cen[0], half[0], side, sc)
            j = _top_index(oy, dy, iy, zy, gy, tc, cen[1], half[1], side, sc)
            l = _top_index(oz, dz, iz, zz, gz, tc, cen[2], half[2], side, sc)
            node = np.int64(top[(i * side + j) * side + l])
            level = np.int64(depth[node])
            i, j, l = i >> (top_depth - level), j >> (top_depth - level), l >> (top_depth - level)
            a = node
            for lv in range(level, -1, -1):
                anc[lv] = a
                a = np.int64(parent[a])
        anc[level] = node
        ninner = level  # the ancestors entered on the way down
        node, level, i, j, l, e = _descend(node, level, i, j, l, tc, ox, oy, oz, ix, iy, iz, zx, zy, zz, gx, gy, gz,
                                           cen, half, scale, first_child, anc)
        ntest, nleaf, ninner = np.int64(0), np.int64(0), ninner + e
        while True:
            # the leaf's exit: the smallest parameter of its far faces (Revelles' new_node)
            s = scale[level]
            tx = np.inf if zx else (cen[0] + half[0] * ((i + (not gx)) * s - 1.0) - ox) * ix
            ty = np.inf if zy else (cen[1] + half[1] * ((j + (not gy)) * s - 1.0) - oy) * iy
            tz = np.inf if zz else (cen[2] + half[2] * ((l + (not gz)) * s - 1.0) - oz) * iz
            t_exit = min(min(tx, ty), tz)
            nleaf += 1
            if tx == t_exit:
                axis, cur, step = 0, i, (-1 if gx else 1)
            elif ty == t_exit:
                axis, cur, step = 1, j, (-1 if gy else 1)
            else:
                axis, cur, step = 2, l, (-1 if gz else 1)
            nxt = cur + step
            inside = nxt >= 0 and nxt < (np.int64(1) << level)
            if inside:  # the next leaf now, so that its list is on its way while this one is tested
                diff, up = cur ^ nxt, np.int64(0)
                while diff > 1:  # pop to the level of the highest bit where cur and nxt differ
                    diff >>= 1
                    up += 1
                ni, nj, nl = i >> up, j >> up, l >> up
                if axis == 0:
                    ni = nxt >> up
                elif axis == 1:
                    nj = nxt >> up
                else:
                    nl = nxt >> up
                nlev = level - up
                nnode = anc[nlev] + (step << axis)
                anc[nlev] = nnode
                nnode, nlev, ni, nj, nl, e = _descend(nnode, nlev, ni, nj, nl, t_exit, ox, oy, oz, ix, iy, iz, zx, zy, zz,
                                                      gx, gy, gz, cen, half, scale, first_child, anc)
                prefetch(spheres, np.int64(offsets[nnode]))
            for p in range(offsets[node], offsets[node + 1]):
                sph = np.int64(spheres[p])
                if sph == me:
                    continue
                if mailbox:
                    if stamp[sph] == k:
                        continue
                    stamp[sph] = k
                ntest += 1
                if single:
                    t = pair_hit(sx, sy, sz, wx, wy, wz, c_s[sph, 0], c_s[sph, 1], c_s[sph, 2], r_s[sph])
                else:
                    t = pair_hit(ex, ey, ez, vx, vy, vz, c_ex[sph, 0], c_ex[sph, 1], c_ex[sph, 2], r_ex[sph])
                if closer(t, sph, best_t, best_i):
                    best_t, best_i = t, sph
            # stop when the best hit lies in this leaf, or the ray leaves the root
            if not best_t > t_exit or not inside:
                break
            node, level, i, j, l = nnode, nlev, ni, nj, nl
            ninner += e
        t_out[k], i_out[k], tests_out[k], leaves_out[k], internal_out[k] = best_t, best_i, ntest, nleaf, ninner
