"""The unbounded Poisson field's draws compiled (model/unbounded.py): Philox4x64-10, cell counts, centres.

Integer arithmetic throughout (uint64, wrapping), the uniforms and centres with the NumPy path's
operations in its order, so every count and centre has the same bits (tests/core/test_unbounded.py).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

_M0, _M1 = np.uint64(0xD2E7470EE14C6C93), np.uint64(0xCA5A826395121157)
_W0, _W1 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBB67AE8584CAA73B)
_LO32, _S32, _S11 = np.uint64(0xFFFFFFFF), np.uint64(32), np.uint64(11)
_TWO53 = 2.0**-53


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


@njit(inline="always", cache=True)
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


@njit(parallel=True, cache=True)
def philox4x64(c0, c1, c2, c3, k0, k1, out):
    """out (4, n) = Philox4x64-10 of counters (c0[i], c1[i], c2[i], c3[i]) under key (k0, k1)."""
    for i in prange(c0.size):
        out[0, i], out[1, i], out[2, i], out[3, i] = philox(c0[i], c1[i], c2[i], c3[i], k0, k1)


@njit(inline="always", cache=True)
def _cell_count(x, y, z, k0, k1, cdf):
    w = philox(np.uint64(x), np.uint64(y), np.uint64(z >> 2), np.uint64(0), k0, k1)
    lane = z & 3
    return _count(w[0] if lane == 0 else (w[1] if lane == 1 else (w[2] if lane == 2 else w[3])), cdf)


@njit(parallel=True, cache=True)
def counts(cells, k0, k1, cdf, out):
    """Centres in each cell (K, 3) int64: word z mod 4 of counter (x, y, z div 4, 0), through the table."""
    for i in prange(cells.shape[0]):
        out[i] = _cell_count(cells[i, 0], cells[i, 1], cells[i, 2], k0, k1, cdf)


@njit(parallel=True, cache=True)
def centres(cells, n, start, k0, k1, b, out):
    """Centre q of cell i is words 3q..3q+2 of counters (x, y, z, 1), (x, y, z, 2), ...: (cell + u) b."""
    for i in prange(cells.shape[0]):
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


@njit(parallel=True, cache=True)
def run_counts(ix, iy, zlo, zhi, k0, k1, cdf, out):
    """Centres in the z-runs of cells (ix, iy, zlo..zhi) (0 when zlo > zhi): four cells per counter."""
    for i in prange(ix.size):
        total = 0
        if zhi[i] >= zlo[i]:
            for q in range(zlo[i] >> 2, (zhi[i] >> 2) + 1):
                w = philox(np.uint64(ix[i]), np.uint64(iy[i]), np.uint64(q), np.uint64(0), k0, k1)
                for lane in range(4):
                    z = 4 * q + lane
                    if zlo[i] <= z <= zhi[i]:
                        total += _count(w[lane], cdf)
        out[i] = total
