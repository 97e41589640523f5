"""The ray draws compiled (model/rays.py): the 'outside' model's inside test, and unit directions.

Every operation is the NumPy path's, in its order (no fastmath, so no fused multiply-adds): the same
bits (tests/core/test_rays.py).  The inside test walks a uniform grid of the spheres instead of a KD
tree; a point whose squared distance to a sphere lies within a relative 1e-12 of r^2 is left
*undecided* (state 2) for the KD tree to settle, so the answer is the tree's whatever its summation
order.  Each kernel is serial over items lo .. hi - 1: the inside test runs in chunks on the core's
threads (``runtime.parallel_for``), the others (a few ns an item) on the caller's thread.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .prefetch import prefetch

FREE, INSIDE, UNDECIDED = 0, 1, 2
MARGIN = 1e-12  # relative band around r^2 left to the tree: far above any rounding of a 3-term sum


@njit(inline="always", cache=True)
def _cell(x, lo, s, g):
    """Grid cell of coordinate x on an axis from lo in cells of width s, clamped to [0, g): monotone in x."""
    q = (x - lo) / s
    if q < 0.0:
        return 0
    if q >= g:
        return g - 1
    return np.int64(q)


@njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)  # not inlined: seven sites
def _cell_of(x, lo, s, g):
    return _cell(x, lo, s, g)


@njit(cache=True, error_model="numpy", no_cfunc_wrapper=True)
def sphere_grid(centres, radii, glo, s, g, pad):
    """The spheres on a grid of g[0] x g[1] x g[2] cells of width s [unit] from glo: (starts (cells + 1,),
    items (E,) int32, xyzr (n, 4)), cell c listing items[starts[c]:starts[c + 1]], the rows of xyzr
    (centre, radius) whose box grown by ``pad`` meets the cell.  xyzr holds the spheres sorted by the
    cell of their centre, so that a cell's list reads a few runs of memory (which sphere it is does
    not matter to an inside test); counting sorts throughout (loops only: short to compile)."""
    n = centres.shape[0]
    ncell = g[0] * g[1] * g[2]
    home = np.empty(n, np.int64)
    fill = np.zeros(ncell + 1, np.int64)
    for j in range(n):
        home[j] = (_cell_of(centres[j, 0], glo[0], s, g[0]) * g[1] + _cell_of(centres[j, 1], glo[1], s, g[1])) * g[2] \
            + _cell_of(centres[j, 2], glo[2], s, g[2])
        fill[home[j] + 1] += 1
    for c in range(ncell):
        fill[c + 1] += fill[c]
    xyzr = np.empty((n, 4))
    for j in range(n):
        k = fill[home[j]]
        fill[home[j]] = k + 1
        xyzr[k, 0], xyzr[k, 1], xyzr[k, 2], xyzr[k, 3] = centres[j, 0], centres[j, 1], centres[j, 2], radii[j]
    starts = np.zeros(ncell + 1, np.int64)
    items = np.empty(0, np.int32)
    for rep in range(2):  # count the entries of each cell, then place them
        if rep == 1:
            for c in range(ncell):
                starts[c + 1] += starts[c]
                fill[c] = starts[c]
            items = np.empty(starts[ncell], np.int32)
        for j in range(n):
            e = xyzr[j, 3] + pad
            for x in range(_cell_of(xyzr[j, 0] - e, glo[0], s, g[0]), _cell_of(xyzr[j, 0] + e, glo[0], s, g[0]) + 1):
                for y in range(_cell_of(xyzr[j, 1] - e, glo[1], s, g[1]), _cell_of(xyzr[j, 1] + e, glo[1], s, g[1]) + 1):
                    for z in range(_cell_of(xyzr[j, 2] - e, glo[2], s, g[2]), _cell_of(xyzr[j, 2] + e, glo[2], s, g[2]) + 1):
                        c = (x * g[1] + y) * g[2] + z
                        if rep == 0:
                            starts[c + 1] += 1
                        else:
                            items[fill[c]] = j
                            fill[c] += 1
    return starts, items, xyzr


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def outside_test(lo, hi, u, blo, span, glo, s, g, starts, items, xyzr, cand, state):
    """Candidates i: cand[i] = blo + span * u[i, 2:5] (model/rays._outside), and state[i] FREE, INSIDE
    (squared distance to some sphere clearly below r^2) or UNDECIDED (within MARGIN of some r^2).

    Memory-bound (a random cell per candidate): a first pass finds every candidate's cell and asks
    for its list's start, the second asks for the list 16 candidates ahead and for its first sphere
    8 ahead (2x at n = 10^5)."""
    cells = np.empty(hi - lo, np.int64)  # the chunk's scratch
    for i in range(lo, hi):
        px = blo[0] + span[0] * u[i, 2]
        py = blo[1] + span[1] * u[i, 3]
        pz = blo[2] + span[2] * u[i, 4]
        cand[i, 0], cand[i, 1], cand[i, 2] = px, py, pz
        c = (_cell(px, glo[0], s, g[0]) * g[1] + _cell(py, glo[1], s, g[1])) * g[2] + _cell(pz, glo[2], s, g[2])
        cells[i - lo] = c
        prefetch(starts, c)
    n = hi - lo
    for q in range(n):
        if q + 16 < n:
            prefetch(items, starts[cells[q + 16]])
        if q + 8 < n and starts[cells[q + 8]] < starts[cells[q + 8] + 1]:
            prefetch(xyzr, items[starts[cells[q + 8]]])
        i, c = lo + q, cells[q]
        px, py, pz = cand[i, 0], cand[i, 1], cand[i, 2]
        st = FREE
        for k in range(starts[c], starts[c + 1]):
            j = items[k]
            dx, dy, dz = px - xyzr[j, 0], py - xyzr[j, 1], pz - xyzr[j, 2]
            d2 = (dx * dx + dy * dy) + dz * dz
            r2 = xyzr[j, 3] * xyzr[j, 3]
            if d2 < r2 * (1.0 - MARGIN):
                st = INSIDE
                break
            if d2 <= r2 * (1.0 + MARGIN):
                st = UNDECIDED
        state[i] = st


@njit(inline="always", cache=True)
def _unit(x, y, z, out, i):
    """make_rays' normalisation of one direction: by its largest |component|, then by its length
    ((x x + y y) + z z, as geometry/kernel.dot3), -0.0 made +0.0."""
    big = max(abs(x), max(abs(y), abs(z)))
    x, y, z = x / big, y / big, z / big
    n = np.sqrt((x * x + y * y) + z * z)
    out[i, 0], out[i, 1], out[i, 2] = x / n + 0.0, y / n + 0.0, z / n + 0.0


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def unit_directions(lo, hi, u, cphi, sphi, out, blo, span, o):
    """out[i] = make_rays' normalisation of model/rays.unit_vectors' direction of uniforms u[i, 0:2]:
    z = 2 u[i, 0] - 1, s = sqrt(max(0, 1 - z z)), (s cos phi, s sin phi, z) (the cosines and sines from
    NumPy); with ``o`` non-empty also the volume model's origin o[i] = blo + span u[i, 2:5] (+ 0.0, as
    ray_block makes -0.0 +0.0), NumPy's operations in its order."""
    for i in range(lo, hi):
        z = 2.0 * u[i, 0] - 1.0
        s = np.sqrt(max(0.0, 1.0 - z * z))
        _unit(s * cphi[i], s * sphi[i], z, out, i)
        if o.shape[0]:
            for a in range(3):
                o[i, a] = (blo[a] + span[a] * u[i, 2 + a]) + 0.0


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def normalise(lo, hi, d, out):
    """out[i] = make_rays' normalisation of d[i] (non-zero, finite: directions drawn here)."""
    for i in range(lo, hi):
        _unit(d[i, 0], d[i, 1], d[i, 2], out, i)


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def accept(lo, hi, state, cand, u, have, k, o_out, du_out):
    """Append the FREE candidates lo..hi-1, in order, after the ``have`` accepted so far (at most k):
    the origin and the two direction uniforms u[i, 0:2]; returns the new count."""
    for i in range(lo, hi):
        if have >= k:
            break
        if state[i] == FREE:
            o_out[have, 0], o_out[have, 1], o_out[have, 2] = cand[i, 0], cand[i, 1], cand[i, 2]
            du_out[have, 0], du_out[have, 1] = u[i, 0], u[i, 1]
            have += 1
    return have
