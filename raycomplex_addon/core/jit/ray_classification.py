"""Ray classification compiled (Arvo and Kirk 1987; section 4): the legs of
:mod:`..algorithms.ray_classification`, one ray per iteration of a ``prange`` loop.

Per leg a ray finds its origin cell at p = o + s d (clipped to the box), walks the hypercube list
(origin cell, direction cell) in the NumPy code's chunks (16, 32, ... 256 entries, each entry tested
when s + lb <= the best hit at the chunk's start, lb from the stored key), then continues
at s + H while its best hit lies beyond the leg.  Every comparison is the NumPy code's, operation for
operation, so both backends test the same pairs and count the same N_I.  A ray whose origin cell is
not built yet stops and reports the cell (``need``): the caller builds it (the lists are NumPy's) and
runs the kernel again on the waiting rays, which resume where they stopped.  Lengths in the
scene's unit (local coordinates for cells and bounds, raw ones for the exact test).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .sphere import closer, pair_hit


@njit(parallel=True, cache=True)
def legs(act, o_loc, d, o_k, d_k, c_k, r_k, cx, cy, cz, r, own, dc, s, t1, row, offsets, pool, keys, stamp, tick,
         lo, hi, width, cells, tol, q, H, prefilter, best_t, best_i, tests, steps, need):
    """Run rays ``act`` from their leg start s (m,) until done (need = -1) or at an unbuilt origin cell
    (need = its id).  o_loc/d (m, 3) float64 local origins and directions (cells, bounds, pre-filter);
    o_k/d_k/c_k/r_k the raw rays and spheres in the kernel's dtype; cx, cy, cz, r float64 local
    centres and radii; own (m,) origin sphere; dc (m,) direction cell; t1 (m,) box exit; row/offsets/
    pool/keys the built lists and their lb keys (lb = key q - tol); stamp (cells,) set to ``tick``
    for every cell used (the eviction order);
    ``prefilter``: the NumPy code's line pre-filter before the exact test (it only skips misses).
    Updates s, best_t, best_i, tests, steps in place."""
    nx, ny, nz = cells[0], cells[1], cells[2]
    step = H * (1.0 - 1e-9)
    for a in prange(act.shape[0]):
        k = act[a]
        need[k] = -1
        ox, oy, oz, dx, dy, dz = o_loc[k, 0], o_loc[k, 1], o_loc[k, 2], d[k, 0], d[k, 1], d[k, 2]
        sk = s[k]
        bt, bi = best_t[k], best_i[k]
        nt, ns = tests[k], steps[k]
        lbs = np.empty(256)  # the lower bounds of the current chunk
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
            stamp[oc] = tick
            ns += 1
            off = sk * (1.0 - 1e-12)
            pos, end = offsets[rw, dc[k]], offsets[rw, dc[k] + 1]
            C = 16
            while pos < end:
                start_t = bt
                stop = min(pos + C, end)
                for e in range(pos, stop):
                    sph = pool[e]
                    lb = (keys[e] * q - tol) + off  # the build's _box_lb for this cell
                    lbs[e - pos] = lb
                    if not (lb <= start_t and sph != own[k]):
                        continue
                    if prefilter:  # the line pre-filter of _chunk (float64, local coordinates)
                        sx, sy, sz, sr = cx[sph], cy[sph], cz[sph], r[sph]
                        fx, fy, fz = ox - sx, oy - sy, oz - sz
                        b = fx * dx
                        b += fy * dy
                        b += fz * dz
                        ff = fx * fx
                        ff += fy * fy
                        ff += fz * fz
                        rr = sr * sr
                        nf = np.sqrt(ff) + sr
                        if not (rr - ff + b * b >= -(1e-10 * (ff + rr) + 2.0 * tol * nf) and b <= sr + 1e-10 * nf + tol):
                            continue
                    t = pair_hit(o_k[k, 0], o_k[k, 1], o_k[k, 2], d_k[k, 0], d_k[k, 1], d_k[k, 2],
                                 c_k[sph, 0], c_k[sph, 1], c_k[sph, 2], r_k[sph])
                    if closer(t, sph, bt, bi):
                        bt, bi = t, sph
                for e in range(pos, stop):  # N_I: tested entries with lb <= the new best
                    if lbs[e - pos] <= bt and pool[e] != own[k]:
                        nt += 1
                # the chunk's last column (an entry past the list's end only when the list ends here)
                if not (pos + C < end and lbs[C - 1] <= bt):
                    break
                pos += C
                C = min(2 * C, 256)
            s_next = sk + step
            if not (bt > sk + step and s_next <= t1[k]):
                break
            sk = s_next
        s[k], best_t[k], best_i[k], tests[k], steps[k] = sk, bt, bi, nt, ns
