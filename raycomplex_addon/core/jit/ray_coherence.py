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
