"""Ray coherence compiled (Ohta and Maekawa 1987; section 4): the queries of
:mod:`..algorithms.ray_coherence`, rays in parallel chunks (``runtime.parallel_for``).

A ray walks its list in lb order and tests every entry whose lower bound lb is at most its best hit
so far (ties tested), which is the sequential count the NumPy rounds reproduce: the same spheres
tested, the same N_I.  The lists and the cone tests come from the NumPy code (their arcsin and tan
are NumPy's; numba's libm differs from NumPy's SIMD loops in the last bit), so both backends walk
identical lists.  Lengths in the scene's unit.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .sphere import closer, pair_hit, row3


@njit(inline="always", cache=True)
def cube_cell(x, y, z, N):
    """:func:`..geometry.direction_cube.cell_of` of one float64 direction, operation for operation
    (the dominant axis, the lowest among ties; the face coordinates; floor, clipped to N - 1)."""
    ax, ay, az = abs(x), abs(y), abs(z)
    is_x = ax >= ay and ax >= az
    is_z = not is_x and az > ay
    if is_x:
        axis, big, lead, u, v = 0, ax, x, y, z
    elif is_z:
        axis, big, lead, u, v = 2, az, z, x, y
    else:
        axis, big, lead, u, v = 1, ay, y, x, z
    face = axis + (3 if lead < 0 else 0)
    half = N / 2.0
    iu = np.int64(np.floor((u / big + 1.0) * half))
    iv = np.int64(np.floor((v / big + 1.0) * half))
    iu = 0 if iu < 0 else (N - 1 if iu > N - 1 else iu)
    iv = 0 if iv < 0 else (N - 1 if iv > N - 1 else iv)
    return (face * N + iu) * N + iv


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def eye_rays(lo, hi, eye, d64, c, r, eye_s, d_s, c_s, r_s, single, own, N, offsets, lists, lb, t_out, i_out, tests_out):
    """The rays k with ``own[k] < 0`` among lo .. hi - 1 of a batch, from the eye (3,) with directions d (m, 3) (``d64``
    the float64 directions, whose direction-cube cell, N x N per face, picks the list): cell k's list is
    ``lists[offsets[k]:offsets[k + 1]]`` (sphere ids in lb order), ``lb`` (n,) float64 per sphere.
    Writes the first hit (t, sphere) and N_I (the entries tested) of those rays; the others are left
    as they are.  The cell is found here, not by a NumPy pass, and the batch is not copied.  The exact
    test in float64 (eye, d64, c, r) or, ``single``, in float32 (eye_s, d_s, c_s, r_s): one compiled
    signature serves both dtypes (the unused arrays are empty)."""
    ex, ey, ez = eye[0], eye[1], eye[2]
    fx, fy, fz = eye_s[0], eye_s[1], eye_s[2]
    for k in range(lo, hi):
        if own[k] >= 0:
            continue
        cell = cube_cell(d64[k, 0], d64[k, 1], d64[k, 2], N)
        dx, dy, dz = d64[k, 0], d64[k, 1], d64[k, 2]
        gx, gy, gz = row3(d_s, k, single)
        first, stop = offsets[cell], offsets[cell + 1]
        bt, bi = np.inf, -1
        pos = first
        while pos < stop:
            j = lists[pos]
            if pos > first and not lb[j] <= bt:  # the next entry cannot beat the best hit
                break
            if single:
                t = pair_hit(fx, fy, fz, gx, gy, gz, c_s[j, 0], c_s[j, 1], c_s[j, 2], r_s[j])
            else:
                t = pair_hit(ex, ey, ez, dx, dy, dz, c[j, 0], c[j, 1], c[j, 2], r[j])
            if closer(t, j, bt, bi):
                bt, bi = t, j
            pos += 1
        t_out[k], i_out[k], tests_out[k] = bt, bi, pos - first


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def sphere_rays(lo, hi, o, d, c, r, o_s, d_s, c_s, r_s, single, J, lb, member, t_out, i_out, tests_out):
    """Rays lo .. hi - 1 of (o, d) (m, 3) leaving a sphere whose row J (m, K) (sphere ids in lb order, -1 padding) has
    lower bounds ``lb`` (m, K, float64, inf for padding) and cone-test results ``member`` (m, K): the
    members are tested in the NumPy code's chunks of 8, 16, 32, ... entries, those with lb <= the best
    hit at the chunk's start (in float32 a hit can fall below a float64 lb, so the schedule matters);
    N_I counts the members with lb <= the final best hit (the NumPy rounds' count).  ``t_out``/``i_out`` hold the best hit so far and are updated.
    The exact test in float64 (o, d, c, r) or, ``single``, in float32 (o_s, d_s, c_s, r_s), as :func:`eye_rays`."""
    K = J.shape[1]
    for k in range(lo, hi):
        ox, oy, oz = row3(o, k, not single)
        dx, dy, dz = row3(d, k, not single)
        fx, fy, fz = row3(o_s, k, single)
        gx, gy, gz = row3(d_s, k, single)
        bt, bi = t_out[k], i_out[k]
        pos, size = 0, 8
        while pos < K:  # the NumPy rounds' chunks (8, 16, 32, ...): a chunk's entries see its start's best hit
            end = min(pos + size, K)
            start_t = bt
            for e in range(pos, end):
                if member[k, e] and lb[k, e] <= start_t:
                    j = J[k, e]
                    if single:
                        t = pair_hit(fx, fy, fz, gx, gy, gz, c_s[j, 0], c_s[j, 1], c_s[j, 2], r_s[j])
                    else:
                        t = pair_hit(ox, oy, oz, dx, dy, dz, c[j, 0], c[j, 1], c[j, 2], r[j])
                    if closer(t, j, bt, bi):
                        bt, bi = t, j
            pos, size = end, 2 * size
        count = 0
        for e in range(K):
            if member[k, e] and lb[k, e] <= bt:
                count += 1
        t_out[k], i_out[k], tests_out[k] = bt, bi, count


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def sphere_rows(lo, hi, c, cs, R, r, tol, rmax, K, bounded, lo3, h, g, ijk, start, order, slack, lists_out, horizon_out):
    """Rows order[lo .. hi - 1] (the spheres in cell order, so neighbours share the cache) of :meth:`..algorithms.ray_coherence.RayCoherence._build_sphere_lists`: sphere i's
    K nearest others by the key (d2, j), d2 = dx*dx + dy*dy + dz*dz of c_j - c_i, found in the cells
    (a uniform grid of cell width h from lo3, g cells per axis; centre k in cell ``ijk[k]``, the
    centres of cell m ``order[start[m]:start[m + 1]]``, ``cs`` = c[order]) ring by ring around i's cell, until the K-th
    key is nearer than any cell not visited (less ``slack`` for the rounding); then sorted by (lb, j),
    lb = max(sqrt(d2) - R_i - r_j, 0) - tol, into ``lists_out[i]``, and, if ``bounded``, the horizon."""
    gx, gy, gz = g[0], g[1], g[2]
    bd2 = np.empty(K)
    bj = np.empty(K, np.int64)
    lbv = np.empty(K)
    for at in range(lo, hi):
        i = order[at]
        px, py, pz = c[i, 0], c[i, 1], c[i, 2]
        ix, iy, iz = ijk[i, 0], ijk[i, 1], ijk[i, 2]
        cnt = 0
        ring = 0
        while True:
            x0, x1 = max(ix - ring, 0), min(ix + ring, gx - 1)
            y0, y1 = max(iy - ring, 0), min(iy + ring, gy - 1)
            z0, z1 = max(iz - ring, 0), min(iz + ring, gz - 1)
            for cx in range(x0, x1 + 1):
                ex = abs(cx - ix) == ring
                for cy in range(y0, y1 + 1):
                    ey = ex or abs(cy - iy) == ring
                    for cz in range(z0, z1 + 1):
                        if not (ey or abs(cz - iz) == ring):
                            continue  # inside the ring: visited before
                        m = (cx * gy + cy) * gz + cz
                        for p in range(start[m], start[m + 1]):
                            j = order[p]
                            if j == i:
                                continue
                            dx, dy, dz = cs[p, 0] - px, cs[p, 1] - py, cs[p, 2] - pz
                            d2 = dx * dx + dy * dy + dz * dz
                            if cnt == K and not (d2 < bd2[K - 1] or (d2 == bd2[K - 1] and j < bj[K - 1])):
                                continue
                            k = cnt if cnt < K else K - 1  # insert in key order (the K best so far, sorted)
                            while k > 0 and (bd2[k - 1] > d2 or (bd2[k - 1] == d2 and bj[k - 1] > j)):
                                bd2[k], bj[k] = bd2[k - 1], bj[k - 1]
                                k -= 1
                            bd2[k], bj[k] = d2, j
                            if cnt < K:
                                cnt += 1
            if ix - ring <= 0 and iy - ring <= 0 and iz - ring <= 0 and ix + ring >= gx - 1 and iy + ring >= gy - 1 and iz + ring >= gz - 1:
                break  # every cell visited
            if cnt == K:
                bound = np.inf  # the nearest a centre of a cell not visited can be
                if ix - ring > 0:
                    bound = min(bound, px - (lo3[0] + (ix - ring) * h))
                if ix + ring < gx - 1:
                    bound = min(bound, lo3[0] + (ix + ring + 1) * h - px)
                if iy - ring > 0:
                    bound = min(bound, py - (lo3[1] + (iy - ring) * h))
                if iy + ring < gy - 1:
                    bound = min(bound, lo3[1] + (iy + ring + 1) * h - py)
                if iz - ring > 0:
                    bound = min(bound, pz - (lo3[2] + (iz - ring) * h))
                if iz + ring < gz - 1:
                    bound = min(bound, lo3[2] + (iz + ring + 1) * h - pz)
                dk = np.sqrt(bd2[K - 1])
                if dk < bound - slack * (1.0 + bound):
                    break
            ring += 1
        for k in range(K):  # the row by (lb, j): an insertion sort, a few moves on a row in key order
            j = bj[k]
            v = max(np.sqrt(bd2[k]) - R[i] - r[j], 0.0) - tol
            q = k
            while q > 0 and (lbv[q - 1] > v or (lbv[q - 1] == v and lists_out[i, q - 1] > j)):
                lbv[q], lists_out[i, q] = lbv[q - 1], lists_out[i, q - 1]
                q -= 1
            lbv[q], lists_out[i, q] = v, j
        if bounded:
            far = np.sqrt(bd2[K - 1]) * (1 - 1e-12) - R[i] - rmax - 2.0 * tol
            horizon_out[i] = max(far, 0.0) - tol


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def cap_cells(lo, hi, narrow, unit, chord, axes, G, start, order, first, cel_out, count_out):
    """Candidate cells of the eye cube for spheres ``narrow[lo .. hi - 1]``: the cells whose axis
    (unit vectors bucketed in a G^3 grid of [-1, 1]^3, bucket m holding the cells
    ``order[start[m]:start[m + 1]]``, whose axes are ``axes[start[m]:start[m + 1]]``) is within ``chord[j]`` (with 1e-9 to spare) of the sphere's
    direction ``unit[j]``: the KD-tree ball query of the NumPy build, a superset of the cells the
    exact test keeps.  Counts into ``count_out[k]`` when ``first`` < 0, else writes the cells from
    ``cel_out[first[k]]`` on."""
    inv = G / 2.0
    for k in range(lo, hi):
        j = narrow[k]
        ux, uy, uz = unit[j, 0], unit[j, 1], unit[j, 2]
        rr = chord[j] * (1.0 + 1e-9)
        r2 = rr * rr
        span = rr + 1e-12  # the buckets of [u - rr, u + rr], with room for the rounding of the bounds
        x0, x1 = max(int(np.floor((ux - span + 1.0) * inv)), 0), min(int(np.floor((ux + span + 1.0) * inv)), G - 1)
        y0, y1 = max(int(np.floor((uy - span + 1.0) * inv)), 0), min(int(np.floor((uy + span + 1.0) * inv)), G - 1)
        z0, z1 = max(int(np.floor((uz - span + 1.0) * inv)), 0), min(int(np.floor((uz + span + 1.0) * inv)), G - 1)
        cnt = 0
        pos = first[k] if first.size else 0
        for cx in range(x0, x1 + 1):
            for cy in range(y0, y1 + 1):
                for cz in range(z0, z1 + 1):
                    m = (cx * G + cy) * G + cz
                    for p in range(start[m], start[m + 1]):
                        dx, dy, dz = axes[p, 0] - ux, axes[p, 1] - uy, axes[p, 2] - uz
                        if dx * dx + dy * dy + dz * dz <= r2:
                            if first.size:
                                cel_out[pos + cnt] = order[p]
                            cnt += 1
        count_out[k] = cnt
