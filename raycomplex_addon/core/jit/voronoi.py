"""The Voronoi method compiled (Marton 1995; sections 4 and 5.3): the walk, rays in parallel, and the
cell-list build, spheres in parallel (serial ``nogil`` kernels over chunks, run on threads by
``runtime.parallel_for``).

Both follow :mod:`..algorithms.voronoi` operation for operation (same planes, same tie rules, same
order of every sum: :func:`..geometry.kernel.dot3`), so lists, sphere indices, t bits,
N_I and steps are those of the NumPy reference.  Each chunk (RAY_BLOCK rays, SPHERE_BLOCK spheres)
allocates its own scratch (mailbox stamps, BFS marks), so results never depend on the thread count.  ``error_model=
"numpy"``: a float division by zero gives inf or NaN as in NumPy (the NumPy walk divides the same way)
instead of a check and branch per division.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..geometry.slab import GAMMA3
from .prefetch import prefetch
from .slab import slab
from .sphere import closer, pair_hit

RAY_BLOCK = 4096  # rays per chunk (its own mailbox buffers)
MAILBOX = 48  # spheres a ray's mailbox scans before it spills to a stamp array of n int32
AHEAD = 12  # cache lines of the next cell's record asked for once its exit is known (a record: ~88 float64 at n = 10^5)
SPHERE_BLOCK = 64  # spheres per chunk of the build (one mark and one queue array of S int64 each)
CELL_BLOCK = 1024  # cells per chunk of the cell records' layout


@njit(inline="always", cache=True)
def _ahead(rec, rc):
    """Ask for the next cell's record rec[rc:] (AHEAD lines) at once, while this cell's list is tested:
    all its lines in flight together instead of a miss on its first line, then on the others."""
    last = rec.size - 1
    for q in range(AHEAD):
        prefetch(rec, min(rc + 8 * q, last))


@njit(inline="always", cache=True)
def _next_ray(k, origins, directions, t0, t1, mode, start, own, t_out, i_out, tests_out, steps_out):
    """Ask for ray k's rows of every per-ray array while this ray walks (hints only): rays go in the
    spatial order of their entry points, so ray k's rows are a memory miss each, which this overlaps
    with the walk instead of stalling the next ray's start."""
    prefetch(origins, k)
    prefetch(directions, k)
    prefetch(t0, k)
    prefetch(t1, k)
    prefetch(mode, k)
    prefetch(start, k)
    prefetch(own, k)
    prefetch(t_out, k)
    prefetch(i_out, k)
    prefetch(tests_out, k)
    prefetch(steps_out, k)


# -- the walk ------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def _brute(k, o, d, c, r, own, f32, best_t, best_i):
    """Every sphere but the ray's own (the brute force): the best (t, index) folded in.  ``o``, ``d``,
    ``c``, ``r`` float64; with ``f32`` each value is rounded to float32 first (as ``astype``) and the
    test runs in float32: one compiled signature for both dtypes."""
    ox, oy, oz, dx, dy, dz = o[k, 0], o[k, 1], o[k, 2], d[k, 0] + 0.0, d[k, 1] + 0.0, d[k, 2] + 0.0
    sx, sy, sz, ex, ey, ez = np.float32(ox), np.float32(oy), np.float32(oz), np.float32(dx), np.float32(dy), np.float32(dz)
    for j in range(c.shape[0]):
        if j == own:
            continue
        if f32:
            t = pair_hit(sx, sy, sz, ex, ey, ez, np.float32(c[j, 0]), np.float32(c[j, 1]), np.float32(c[j, 2]),
                         np.float32(r[j]))
        else:
            t = pair_hit(ox, oy, oz, dx, dy, dz, c[j, 0], c[j, 1], c[j, 2], r[j])
        if closer(t, j, best_t, best_i):
            best_t, best_i = t, j
    return best_t, best_i


# -- the cell records -----------------------------------------------------------------------------
HEAD = 4  # a cell record's header: its faces, its list entries, its site id, 0
FACE = 5  # a face: the walk plane n . x = h (n_x, n_y, n_z, h) and the neighbour's record offset, stored by component
ENTRY = 5  # a list entry: the sphere's x, y, z, r (float64, the scene's values), then its index


@njit(cache=True, error_model="numpy")
def _exit(rec, f0, nf, ox, oy, oz, dx, dy, dz, t_in, site, px, py, pz, tk):
    """First outward bisector crossing beyond t_in among the nf faces at rec[f0:], as ``Voronoi._exit``:
    (t, the next cell's record; -1 - k for a sentinel k).

    The faces are stored by component (n_x of every face, then n_y, n_z, h, the links), so the first
    loop reads five runs and has no branch: a face crossed inward (n . d <= 0) divides 1 by 0, inf, the
    NumPy walk's inf (a branch on the sign was mispredicted half the time); the t's go to ``tk``.  The
    zero-length-step rule (d . s must grow: no cycles) only where some t lies at or before t_in; then
    the first face attaining the minimum, as the NumPy walk's first tied entry (all inf: face 0)."""
    low = False
    f1, f2, f3 = f0 + nf, f0 + 2 * nf, f0 + 3 * nf
    for f in range(nf):
        nx, ny, nz = rec[f0 + f], rec[f1 + f], rec[f2 + f]
        nd = nx * dx + ny * dy + nz * dz
        num = rec[f3 + f] - (nx * ox + ny * oy + nz * oz)
        out = nd > 0
        t = (num if out else 1.0) / (nd if out else 0.0)  # = num / nd where out (error_model="numpy": no zero check)
        low |= t <= t_in
        tk[f] = t
    links = f0 + 4 * nf
    if low:  # a plane crossed at t_in or, by rounding, before it: a zero-length step only if d . s grows
        phi_i = px[site] * dx + py[site] * dy + pz[site] * dz
        for f in range(nf):
            if tk[f] <= t_in:
                link = np.int64(rec[links + f])
                k = np.int64(rec[link + 2]) if link >= 0 else -1 - link
                tk[f] = t_in if px[k] * dx + py[k] * dy + pz[k] * dz > phi_i else np.inf
    best, choice = np.inf, 0
    for f in range(nf):  # no t is NaN (finite rays and planes; n . d > 0 where divided by it)
        t = tk[f]
        if t < best:
            best, choice = t, f
    return best, np.int64(rec[links + choice])


@njit(nogil=True, cache=True, error_model="numpy")
def walk(lo, hi, order, origins, directions, ref, c, r, own, t0, t1, mode, start, roff, rec, faces_max,
         px, py, pz, cap, mailbox, stop, single, f32, t_out, i_out, tests_out, steps_out):
    """First hits by the Voronoi walk (``Voronoi._intersect``) of rays order[lo..hi-1], one ray at a
    time (chunks of RAY_BLOCK rays in parallel: ``runtime.parallel_for``).

    The structure is one float64 array ``rec`` of cell records (``Voronoi._kernel_structure``): per
    cell (site order) a header (HEAD), its faces (FACE each: the walk plane and the neighbour's record)
    and its list (ENTRY each: the sphere's coordinates and index), so a step reads one run of memory
    and the next cell's address comes with the plane it is left through; ``roff`` the record of each
    site, ``faces_max`` the most faces of a cell.  The walk runs in local coordinates, origins - ``ref``
    and directions + 0.0 (float64, as the NumPy walk forms them); the ray-sphere tests on the world
    ``origins``, ``directions`` and the scene's ``c``, ``r`` (the list entries hold copies), in float64
    or, ``f32``, on the same values rounded to float32 (as ``astype``): one compiled signature serves
    both dtypes.  ``mode``: 0 the ray misses the box, 1 it walks from site ``start`` over [t0, t1]
    (``stop`` 0 early: stop in the cell holding the best hit; 1 box: every cell to t1; 2 walk: on to
    the diagram's end), 2 the brute force (far origin).  ``single``: the one-cell fallback structure.
    Rays go in ``order`` (spatially sorted: neighbouring rays share cells in cache); each ray's answer
    depends on that ray only.  Outputs t, sphere index, N_I and cells visited per ray (every ray of
    ``order`` is written)."""
    n = c.shape[0]
    # the mailbox: each ray's tested spheres in a short buffer (scanned; in L1), and past MAILBOX of
    # them in ``stamp`` (the ray that last tested each sphere; allocated on first need)
    buf = np.empty(MAILBOX, np.int64)
    stamp = np.empty(0, np.int32)
    tk = np.empty(max(faces_max, 1), np.float64)
    for at in range(lo, hi):
        k = order[at]
        if at + 1 < hi:  # the next ray's inputs and outputs: rays in spatial order lie scattered in memory
            _next_ray(order[at + 1], origins, directions, t0, t1, mode, start, own, t_out, i_out, tests_out, steps_out)
        held, spilled = 0, False
        best_t, best_i, nt, ns = np.inf, np.int64(-1), np.int64(0), np.int64(0)
        mine = own[k]
        if mode[k] == 2:
            best_t, best_i = _brute(k, origins, directions, c, r, mine, f32, best_t, best_i)
            nt = n - (1 if mine >= 0 else 0)
        elif mode[k] == 1:
            hx, hy, hz = origins[k, 0], origins[k, 1], origins[k, 2]
            ex, ey, ez = directions[k, 0] + 0.0, directions[k, 1] + 0.0, directions[k, 2] + 0.0
            ox, oy, oz, dx, dy, dz = hx - ref[0], hy - ref[1], hz - ref[2], ex, ey, ez
            sx, sy, sz = np.float32(hx), np.float32(hy), np.float32(hz)  # the float32 test's ray (f32)
            vx, vy, vz = np.float32(ex), np.float32(ey), np.float32(ez)
            rc, t_cur = roff[start[k]], t0[k]
            while True:
                nf, nl = np.int64(rec[rc]), np.int64(rec[rc + 1])
                f0 = rc + HEAD
                t_exit, nxt = np.inf, np.int64(-1)
                if not single:  # the exit first: the next record's loads overlap the list's tests
                    t_exit, nxt = _exit(rec, f0, nf, ox, oy, oz, dx, dy, dz, t_cur, np.int64(rec[rc + 2]), px, py, pz, tk)
                    if nxt >= 0:  # a hint only: answers unchanged
                        _ahead(rec, nxt)
                l0 = f0 + FACE * nf
                for q in range(nl):
                    p = l0 + ENTRY * q
                    j = np.int64(rec[p + 4])
                    if j == mine:
                        continue
                    if mailbox:
                        if spilled:
                            if stamp[j] == k:
                                continue
                            stamp[j] = k
                        else:
                            seen = False
                            for q2 in range(held):
                                if buf[q2] == j:
                                    seen = True
                                    break
                            if seen:
                                continue
                            if held < MAILBOX:
                                buf[held] = j
                                held += 1
                            else:  # spill: from now on the stamps
                                if stamp.size == 0:
                                    stamp = np.empty(n, np.int32)
                                    for q2 in range(n):  # np.full by a loop: np.full's code costs compile time
                                        stamp[q2] = -1
                                for q2 in range(held):
                                    stamp[buf[q2]] = k
                                stamp[j] = k
                                spilled = True
                    nt += 1
                    if f32:
                        t = pair_hit(sx, sy, sz, vx, vy, vz, np.float32(rec[p]), np.float32(rec[p + 1]),
                                     np.float32(rec[p + 2]), np.float32(rec[p + 3]))
                    else:
                        t = pair_hit(hx, hy, hz, ex, ey, ez, rec[p], rec[p + 1], rec[p + 2], rec[p + 3])
                    if closer(t, j, best_t, best_i):
                        best_t, best_i = t, j
                ns += 1
                if single:
                    break
                if not (nxt >= 0 and (stop == 2 or (t_exit < t1[k] and (stop == 1 or best_t > t_exit)))):
                    break
                if ns >= cap:  # the step cap: the brute force keeps the answer exact
                    best_t, best_i = _brute(k, origins, directions, c, r, mine, f32, best_t, best_i)
                    nt += n - (1 if mine >= 0 else 0)
                    break
                rc, t_cur = nxt, t_exit
        t_out[k], i_out[k], tests_out[k], steps_out[k] = best_t, best_i, nt, ns


@njit(nogil=True, cache=True, error_model="numpy")
def cell_records(lo, hi, nbr_off, nbr, planes, list_off, lists, c_hit, r_hit, S, roff, rec):
    """Fill ``rec`` (float64) with the records of cells lo..hi-1 (chunks in parallel:
    ``runtime.parallel_for``; each cell writes only its own record), the cell records :func:`walk`
    reads, at offsets ``roff`` (S,): per cell its header (faces, list entries, site id, 0), its faces
    in neighbour order by component (n_x of each, n_y, n_z, h, then the neighbour's record, or -1 - k
    for a sentinel k), its list (x, y, z, r, sphere per entry) in list order."""
    for i in range(lo, hi):
        a, b, la, lb = nbr_off[i], nbr_off[i + 1], list_off[i], list_off[i + 1]
        r0, nf = roff[i], b - a
        rec[r0], rec[r0 + 1], rec[r0 + 2], rec[r0 + 3] = nf, lb - la, i, 0.0
        f0 = r0 + HEAD
        for e in range(a, b):
            f = f0 + e - a
            k = nbr[e]
            rec[f], rec[f + nf], rec[f + 2 * nf], rec[f + 3 * nf] = planes[e, 0], planes[e, 1], planes[e, 2], planes[e, 3]
            rec[f + 4 * nf] = roff[k] if k < S else -1 - k
        p = f0 + FACE * nf
        for e in range(la, lb):
            j = lists[e]
            rec[p], rec[p + 1], rec[p + 2], rec[p + 3], rec[p + 4] = c_hit[j, 0], c_hit[j, 1], c_hit[j, 2], r_hit[j], j
            p += ENTRY


# -- the start cells -----------------------------------------------------------------------------
@njit(inline="always", cache=True, error_model="numpy")
def _d2(x, y, z, pts, s):
    gx, gy, gz = x - pts[s, 0], y - pts[s, 1], z - pts[s, 2]
    return (gx * gx + gy * gy) + gz * gz


@njit(nogil=True, cache=True, error_model="numpy")
def locate(lo, hi, order, p, nbr_off, nbr, pts, S, tol, site):
    """The nearest site of each point p[k], k = order[lo..hi-1] (chunks in parallel:
    ``runtime.parallel_for``), or -1 where it is not clear-cut (the caller asks the KD-tree for those):
    a greedy descent through the Delaunay graph from the previous point's site to a site no neighbour
    of which is nearer p, kept only when every neighbour is farther by a clear margin (then it is THE
    nearest site, whatever the rounding of a KD-tree)."""
    a = np.int64(0)
    limit = 4 * S + 64
    for at in range(lo, hi):
        k = order[at]
        if at + 1 < hi:  # the next point's row and output (scattered: points in spatial order): hints
            prefetch(p, order[at + 1])
            prefetch(site, order[at + 1])
        x, y, z = p[k, 0], p[k, 1], p[k, 2]
        best = _d2(x, y, z, pts, a)
        for _ in range(limit):
            nxt, second = a, np.inf
            for e in range(nbr_off[a], nbr_off[a + 1]):
                v = _d2(x, y, z, pts, nbr[e])
                if v < second:
                    second, nxt = v, nbr[e]
            if second < best:
                a, best = nxt, second
                if a >= S:  # a vertex of the bounding simplex: no neighbour rows (nbr_off holds the sites')
                    break
                continue
            break
        if a < S and second > best + 1e-9 * second + tol:
            site[k] = a
        else:
            site[k] = -1
            a = np.int64(0) if a >= S else a


@njit(nogil=True, cache=True, error_model="numpy")
def prepare(lo, hi, origins, directions, ref, box_lo, box_hi, inv, far_limit, world_limit, t0, t1, mode, p0, code):
    """Rays lo..hi-1 (chunks in parallel: ``runtime.parallel_for``), what :meth:`..algorithms.voronoi.
    Voronoi._intersect` forms with NumPy before it walks, operation for operation: the clip of o =
    origins - ``ref``, d = directions + 0.0 to the box (:func:`..geometry.slab.clip`: t0, t1, the
    exit widened by 2 gamma(3)), the far rule (:func:`..geometry.frame.far_rays`: max |o| beyond
    ``far_limit``, or max |o + ref| beyond ``world_limit``), ``mode`` (2 far, 1 walks, 0 misses), the
    entry point p0 = o + t0 d and its 30-bit Morton code in the box lo + [0, 1/inv) (10 bits per
    axis; 2^30, past every code, for a ray that does not walk)."""
    for k in range(lo, hi):
        near, far = -np.inf, np.inf
        big, world = 0.0, 0.0
        for a in range(3):
            o = origins[k, a] - ref[a]
            n_a, f_a = slab(o, directions[k, a] + 0.0, box_lo[a], box_hi[a])
            near = n_a if n_a >= near else near
            far = f_a if f_a <= far else far
            big = max(big, abs(o))
            world = max(world, abs(o + ref[a]))
        ta = near if near >= 0.0 else 0.0
        if far - far == 0.0:  # finite
            far = far + abs(far) * (2.0 * GAMMA3)
        t0[k], t1[k] = ta, far
        m = 2 if (big > far_limit or world > world_limit) else (1 if ta <= far else 0)
        mode[k] = m
        c = np.int64(1 << 30)
        if m == 1:
            c = np.int64(0)
            for a in range(3):
                x = (origins[k, a] - ref[a]) + ta * (directions[k, a] + 0.0)
                p0[k, a] = x
                v = (x - box_lo[a]) * inv[a]
                q = min(max(np.int64(v * 1024.0) if v == v else 0, 0), 1023)
                for b in range(10):
                    c |= ((q >> b) & 1) << (3 * b + a)
        code[k] = c


@njit(cache=True)
def ray_order(code, order):
    """``order``: the rays by ascending code, ties in index order (a stable LSD radix sort, two
    16-bit digits: the order of ``np.argsort(code, kind="stable")`` for codes below 2^32, in linear
    time).  Returns how many codes lie below 2^30 (the rays that walk: they come first)."""
    m = code.size
    tmp = np.empty(m, np.int64)
    cnt = np.empty(65537, np.int64)
    for digit in range(2):
        shift = 16 * digit
        for b in range(65537):
            cnt[b] = 0
        for i in range(m):
            cnt[((code[i] >> shift) & 0xFFFF) + 1] += 1
        for b in range(65536):
            cnt[b + 1] += cnt[b]
        if digit == 0:
            for i in range(m):
                key = code[i] & 0xFFFF
                tmp[cnt[key]] = i
                cnt[key] += 1
        else:
            for at in range(m):
                i = tmp[at]
                key = (code[i] >> 16) & 0xFFFF
                order[cnt[key]] = i
                cnt[key] += 1
    walking = 0
    for i in range(m):
        walking += code[i] < (1 << 30)
    return walking


# -- the cell lists ------------------------------------------------------------------------------
@njit(inline="always", cache=True, error_model="numpy")
def _weak(j, cell, c, rp, nbr_off, unit, w, eps):
    """No bisector plane of ``cell`` separates the padded sphere j from it (``Voronoi._weak``; with
    eps >= 0 OOPOV's published test passes a plane too: (sd - r) n_y^2 <= eps)."""
    for e in range(nbr_off[cell], nbr_off[cell + 1]):
        sd = (unit[e, 0] * c[j, 0] + unit[e, 1] * c[j, 1]) + unit[e, 2] * c[j, 2] - w[e]
        if sd > rp[j] and not (eps >= 0 and (sd - rp[j]) * (unit[e, 1] * unit[e, 1]) <= eps):
            return False
    return True


@njit(cache=True, error_model="numpy")
def _reach(j, c, rp, site_of, nbr_off, nbr, unit, w, points, S, eps, mark, queue):
    """The cells of sphere j's list under the weak test: its own cell, then a breadth-first search
    through weakly passing cells (``Voronoi._build_lists``).  Fills ``queue[:count]``; returns count."""
    home = site_of[j]
    mark[home] = j
    queue[0] = home
    head, count = 0, 1
    two = 2.0 * rp[j]
    lim = two * two * (1.0 + 1e-9)
    while head < count:
        x = queue[head]
        head += 1
        for e in range(nbr_off[x], nbr_off[x + 1]):
            k = nbr[e]
            if k >= S or mark[k] == j:
                continue
            if x == home and eps < 0:  # the first round: k within 2 (r + pad) of the sphere's own site
                gx, gy, gz = points[k, 0] - c[j, 0], points[k, 1] - c[j, 1], points[k, 2] - c[j, 2]
                if not (gx * gx + gy * gy) + gz * gz <= lim:
                    continue
            mark[k] = j
            if _weak(j, k, c, rp, nbr_off, unit, w, eps):
                queue[count] = k
                count += 1
    return count


@njit(nogil=True, cache=True, error_model="numpy")
def list_counts(lo, hi, c, rp, site_of, nbr_off, nbr, unit, w, points, S, eps, counts, used):
    """Spheres lo..hi-1 (chunks in parallel: ``runtime.parallel_for``): the number of weakly reached
    cells (``counts``); ``used`` marks every cell reached by some sphere other than its own (the cells
    the exact test needs edges of; chunks only ever set it True)."""
    mark = np.empty(S, np.int64)
    for q in range(S):  # np.full by a loop: np.full's code costs compile time
        mark[q] = -1
    queue = np.empty(S, np.int64)
    for j in range(lo, hi):
        cnt = _reach(j, c, rp, site_of, nbr_off, nbr, unit, w, points, S, eps, mark, queue)
        counts[j] = cnt
        for q in range(1, cnt):
            used[queue[q]] = True


@njit(inline="always", cache=True, error_model="numpy")
def _exact(j, cell, c, rp, pad, nbr_off, unit, w, edge_off, P, Q):
    """The exact test (``voronoi_cells.exact_meets``) for the pair (sphere j, cell), same operations."""
    cx, cy, cz, rj = c[j, 0], c[j, 1], c[j, 2], rp[j]
    a, b = nbr_off[cell], nbr_off[cell + 1]
    worst = -np.inf
    for e in range(a, b):
        sd = (unit[e, 0] * cx + unit[e, 1] * cy) + unit[e, 2] * cz - w[e]
        worst = max(worst, sd)
    if not worst <= rj:
        return False
    if worst <= pad:
        return True
    for e in range(a, b):  # faces: the centre's foot on a plane it violates by at most r
        sd = (unit[e, 0] * cx + unit[e, 1] * cy) + unit[e, 2] * cz - w[e]
        if sd > pad and sd <= rj:
            fx, fy, fz = cx - sd * unit[e, 0], cy - sd * unit[e, 1], cz - sd * unit[e, 2]
            inside = True  # max over the faces <= pad iff none exceeds it: stop at the first that does
            for f in range(a, b):  # (worst cases have cells of thousands of faces: O(F) per foot, not O(F^2))
                if (unit[f, 0] * fx + unit[f, 1] * fy) + unit[f, 2] * fz - w[f] > pad:
                    inside = False
                    break
            if inside:
                return True
    rr = rj * rj
    for e in range(edge_off[cell], edge_off[cell + 1]):  # edges: the first within r decides (min <= rr iff one is)
        ux, uy, uz = Q[e, 0] - P[e, 0], Q[e, 1] - P[e, 1], Q[e, 2] - P[e, 2]
        xx, xy, xz = cx - P[e, 0], cy - P[e, 1], cz - P[e, 2]
        uu = (ux * ux + uy * uy) + uz * uz
        s = ((xx * ux + xy * uy) + xz * uz) / uu if uu > 0 else 0.0
        s = min(max(s, 0.0), 1.0)
        gx, gy, gz = xx - s * ux, xy - s * uy, xz - s * uz
        if (gx * gx + gy * gy) + gz * gz <= rr:
            return True
    return False


@njit(nogil=True, cache=True, error_model="numpy")
def list_fill(lo, hi, base, off, c, rp, pad, site_of, nbr_off, nbr, unit, w, points, S, eps, exact, edge_off, P, Q,
              cells, keep):
    """Spheres base + lo..base + hi-1 (chunks in parallel: ``runtime.parallel_for``): their weakly
    reached cells into ``cells[off[j - base]:...]`` (as counted by :func:`list_counts`) and whether
    each stays on the list (own cell, or weak; with ``exact`` the exact test)."""
    mark = np.empty(S, np.int64)
    for q in range(S):
        mark[q] = -1
    queue = np.empty(S, np.int64)
    for j in range(base + lo, base + hi):
        cnt = _reach(j, c, rp, site_of, nbr_off, nbr, unit, w, points, S, eps, mark, queue)
        at = off[j - base]
        for q in range(cnt):
            cells[at + q] = queue[q]
            keep[at + q] = q == 0 or not exact or _exact(j, queue[q], c, rp, pad, nbr_off, unit, w, edge_off, P, Q)


@njit(cache=True, error_model="numpy")
def csr_by_cell(sph, cell, S):
    """Pairs (sphere, cell), spheres ascending, as cell lists: (offsets (S + 1,), spheres (int32))."""
    off = np.zeros(S + 1, np.int64)
    for p in range(cell.size):
        off[cell[p] + 1] += 1
    for i in range(S):
        off[i + 1] += off[i]
    at = np.empty(S, np.int64)
    for i in range(S):  # off[:-1].copy() by a loop: the slice's code costs compile time
        at[i] = off[i]
    out = np.empty(cell.size, np.int32)
    for p in range(cell.size):
        out[at[cell[p]]] = sph[p]
        at[cell[p]] += 1
    return off, out
