"""Regular space partitioning (section 5.2; Fujimoto, Tanaka and Iwata 1986, "ARTS"): the uniform grid.

The box holding every sphere whole is cut into nx x ny x nz cells (option ``resolution``: ``pow2``,
the paper's rule a in [1, 2) rho^(-1/3) behind Table 3's sawtooth; ``proportional``; ``explicit``),
each listing the spheres meeting it (``cell_test``: ``exact``, Arvo's test, or ``weak``, the paper's
section 5.3 criterion) in one CSR array.  Rays are walked cell by cell by the 3DDDA of Amanatides and
Woo (1987), vectorised over a working set of rays; with ``backend="numba"`` the same walk runs compiled,
one ray at a time (core/jit/grid.py), with the same answers and counters bit for bit, and the same lists
are built compiled (a counting sort; the vectorised build stays the reference).

Invariants: answers bit-identical to the brute force (:func:`kernel.pair_hits` on the scene's own
coordinates; lists built with a radius padded by 2^-30 of the grid's scale); a ray stops only in the
cell holding its best hit (t_best <= t_exit); N_I (``tests``) counts every sphere of each visited
cell's list (each once per ray with ``mailbox``, exact and without per-ray memory), ``steps`` the cells
visited.  Lengths in the scene's unit, memory in bytes.  Design, mailbox proof, filter margins and
limits: docs/algorithms/grid.md.
Coordinates: box, planes, lists and traversal are local to ``ref`` (:mod:`geometry.frame`), so the pad and
N_I do not depend on where the scene sits; origins beyond ``frame.FAR`` scales get the brute force.
In float32 the pad is 2^-19 (16 eps32) of the scale and rays are clipped to the box grown by it (the
float32 kernel sees inputs rounded by up to eps32 |x|).
"""
from __future__ import annotations

import functools
import math
import mmap
from dataclasses import dataclass

import numpy as np

from ..accelerator import (Accelerator, Hits, Option, OptionError, Parser, Trace, choice, parse_bool, positive_float,
                           positive_int, register)
from ..geometry import frame
from ..geometry.kernel import line_disc, nearest, pair_hits
from ..geometry.slab import clip
from ..jit import runtime as jit_runtime
from ..model.rays import Rays
from ..traversal import RayState, WorkingSet


def _c_array(a, dtype) -> np.ndarray:
    """``a`` as a C-ordered, writeable array of ``dtype`` (a copy only where needed): the compiled
    kernel has one signature."""
    return np.require(a, dtype, ("C", "W"))

HUGE_PAGE = 1 << 21  # bytes: the transparent huge page of x86-64 and arm64 Linux
HUGE_FROM = 1 << 20  # bytes: arrays from this size get huge pages where the system offers them on request
# (NumPy madvises its own allocations only from 4 MB, and a huge page only covers a 2 MB-aligned range)


def _huge_buffer(nbytes: int) -> np.ndarray | None:
    """``nbytes`` bytes of anonymous memory the kernel is asked to back by transparent huge pages
    (``madvise(MADV_HUGEPAGE)``; Linux's default THP mode, ``madvise``, gives them only on request),
    starting on a huge-page boundary; None where the platform has no such request (then NumPy's).
    The compiled walk reads a cell's record and spheres at random over several MB: with 4 KB pages
    nearly every cell visit misses the TLB (a page walk), with 2 MB pages the whole layout fits it."""
    if not hasattr(mmap, "MADV_HUGEPAGE") or not hasattr(mmap, "MAP_ANONYMOUS"):
        return None
    size = -(-(nbytes + HUGE_PAGE) // HUGE_PAGE) * HUGE_PAGE
    try:
        m = mmap.mmap(-1, size, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        m.madvise(mmap.MADV_HUGEPAGE)
    except (OSError, ValueError):
        return None
    buf = np.frombuffer(m, np.uint8)  # keeps the map alive (its base)
    off = (-buf.ctypes.data) % HUGE_PAGE
    return buf[off:off + nbytes]


def _aligned_empty(shape, dtype, align: int = 64) -> np.ndarray:
    """An uninitialised C-ordered array starting on an ``align``-byte boundary (NumPy's large arrays
    start 16 bytes past one): a cell's 32-byte record then lies in one cache line, not two.  From
    ``HUGE_FROM`` bytes on huge pages where offered (:func:`_huge_buffer`; the same values, fewer TLB
    misses and page faults)."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape)) * dtype.itemsize
    if nbytes >= HUGE_FROM and (buf := _huge_buffer(nbytes)) is not None:
        return buf.view(dtype).reshape(shape)
    buf = np.empty(nbytes + align, np.uint8)
    off = (-buf.ctypes.data) % align
    return buf[off:off + nbytes].view(dtype).reshape(shape)


RESOLUTIONS = ("pow2", "proportional", "explicit")
CELL_TESTS = ("exact", "weak")
BUILD_CHUNK = 1 << 15  # spheres per build chunk (at most)
BUILD_ENTRIES = 1 << 20  # candidate entries per build chunk (about)
WORKING_SET = 1 << 15  # rays stepped together (the working set, refilled from the block)
PAD = 2.0**-30  # list padding, relative to the grid's local scale (frame.local_scale: box extent plus its distance from ref)


class Cells(Parser):
    """Explicit resolution: an int N (N^3 cells) or "nx,ny,nz" / a 3-sequence of ints in [1, 2^31 - 1]
    (the product is bounded by the memory limit, not here)."""

    allowed = "an integer N >= 1 or three integers nx,ny,nz >= 1 (at most 2^31 - 1 each)"
    MAX = 2**31 - 1

    def __call__(self, text):
        if text is None:
            return None
        if isinstance(text, str):
            parts = [p.strip() for p in text.split(",")]
            try:
                vals = [int(p) for p in parts]
            except ValueError:
                raise ValueError(self.allowed) from None
        elif isinstance(text, (int, np.integer)) and not isinstance(text, (bool, np.bool_)):
            vals = [int(text)]
        else:
            try:
                vals = [v if isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) else None
                        for v in text]
            except TypeError:
                raise ValueError(self.allowed) from None
            if None in vals:
                raise ValueError(self.allowed)
            vals = [int(v) for v in vals]
        if len(vals) == 1:
            vals = vals * 3
        if len(vals) != 3 or min(vals) < 1 or max(vals) > self.MAX:
            raise ValueError(f"{self.allowed} (out of range)")
        return tuple(vals)


parse_cells = Cells()


@dataclass(eq=False)
class GridRays(RayState):
    """The 3DDDA state of the active rays (one column per ray; (3, k) arrays are per axis x, y, z).

    ``ray`` block ids (ascending), ``o``/``d`` origin and direction (local coordinates), ``d32`` d in
    float32 (the filter), ``t_cur`` the entry parameter of the current cell, ``ijk``/``cell`` its index
    per axis and flat (x-major), ``t_next`` per axis the parameter of the next plane, ``step`` +-1 (0:
    parallel), ``back`` the mailbox direction of a step per axis (2a: from the lower neighbour, 2a + 1:
    the upper), ``came_from`` that of the last step, ``born`` the iteration the ray entered, ``tests``
    N_I so far; rays leaving a sphere also ``own`` (its index), ``own_seen`` (it was on a visited list)
    and ``own_lo``/``own_hi`` (its index box B_s)."""

    # fields parallel to octree.OctreeRays' (each traversal's own state; the shared rules are RayState's)
    ray: np.ndarray
    o: np.ndarray
    d: np.ndarray
    d32: np.ndarray
    t_cur: np.ndarray
    ijk: np.ndarray
    cell: np.ndarray
    t_next: np.ndarray
    step: np.ndarray
    back: np.ndarray
    came_from: np.ndarray
    born: np.ndarray
    tests: np.ndarray
    own: np.ndarray | None = None
    own_seen: np.ndarray | None = None
    own_lo: np.ndarray | None = None
    own_hi: np.ndarray | None = None


def index_dtype(limit: int, smallest=np.uint16):
    """The narrowest of uint8 (if ``smallest`` allows), uint16, int32, int64 holding 0..limit."""
    if smallest == np.uint8 and limit < 2**8:
        return np.uint8
    if limit < 2**16:
        return np.uint16
    if limit < 2**31:
        return np.int32
    return np.int64


def stable_argsort(keys: np.ndarray, limit: int) -> np.ndarray:
    """A stable argsort of non-negative integer keys < limit, by 16-bit radix passes (NumPy sorts
    16-bit keys with a linear radix sort when asked for a stable sort): O(len) for the build."""
    order = np.argsort((keys & 0xFFFF).astype(np.uint16), kind="stable")
    shift = 16
    while limit > (1 << shift):
        part = ((keys[order] >> shift) & 0xFFFF).astype(np.uint16)
        order = order[np.argsort(part, kind="stable")]
        shift += 16
    return order


def pow2_cells(extent: np.ndarray, rho: float) -> np.ndarray:
    """Per axis the largest power of two N with extent / N >= rho^(-1/3) (at least 1)."""
    a0 = rho ** (-1.0 / 3.0)
    ratio = extent / a0 * (1.0 + 1e-12)  # n = 8^k exactly: do not lose the power to rounding
    return np.array([1 << max(0, int(math.floor(math.log2(q)))) if q >= 1 else 1 for q in ratio], dtype=np.int64)


def proportional_cells(extent: np.ndarray, n: int, k: float) -> np.ndarray:
    """About k n cells: width a = (V / (k n))^(1/3), per axis max(1, round(extent / a))."""
    a = (float(np.prod(extent)) / (k * n)) ** (1.0 / 3.0)
    return np.maximum(1, np.rint(extent / a)).astype(np.int64)


@register
class Grid(frame.WorldBox, Accelerator):
    name = "grid"
    BACKENDS = ("numpy", "numba")
    OPTIONS = {
        "resolution": Option("pow2", choice(*RESOLUTIONS), "cells per axis: pow2 (the paper), proportional (k n cells), explicit (cells)"),
        # k n cells: the memory limit bounds it from above, 1e-9 keeps k n a count of cells
        "k": Option(1.0, positive_float(1e-9, 1e9), "cells per sphere of the proportional rule"),
        "cells": Option(None, parse_cells, "explicit resolution: N or nx,ny,nz (with --resolution explicit)"),
        "cell_test": Option("exact", choice(*CELL_TESTS), "sphere on a cell's list: exact (meets the cell) or weak (bounding boxes overlap)"),
        "mailbox": Option(True, parse_bool, "test a sphere at most once per ray"),
    }
    COMMON = {**Accelerator.COMMON, "block": Option(1 << 18, positive_int(), "rays per block")}
    MEMORY_OPTIONS = ("resolution", "k", "cells", "mailbox")

    @classmethod
    def check_options(cls, opt: dict) -> None:
        if opt["resolution"] == "explicit" and opt["cells"] is None:
            raise OptionError("grid option resolution='explicit' needs cells (N or nx,ny,nz), got cells=None")
        if opt["resolution"] != "explicit" and opt["cells"] is not None:
            raise OptionError(f"grid option cells={opt['cells']!r} needs resolution 'explicit', got resolution={opt['resolution']!r}")

    @classmethod
    def estimate_memory_bytes(cls, scene, opt) -> int:
        """Cells times (offsets, mailbox counts and the build's per-cell counts: 64 bytes with the
        mailbox, 16 without) plus entries times 240 (list index, float32 filter copy and the build's
        per-entry temporaries), an entry per cell a sphere's box can meet, floor(2 r / w) + 2 per
        axis (an upper bound)."""
        n = scene.n
        lo, hi = scene.bounds
        if n:
            lo = np.minimum(lo, (scene.centres - scene.radii[:, None]).min(axis=0))
            hi = np.maximum(hi, (scene.centres + scene.radii[:, None]).max(axis=0))
        extent = np.where(hi - lo > 0, hi - lo, 1e-300)
        if opt["resolution"] == "explicit":
            cells = [int(x) for x in opt["cells"]]
        elif n == 0:
            cells = [1, 1, 1]
        elif opt["resolution"] == "pow2":
            cells = [int(x) for x in pow2_cells(extent, n / float(np.prod(extent)))]
        else:
            a = (float(np.prod(extent)) / (opt["k"] * n)) ** (1.0 / 3.0)
            cells = [max(1, int(min(round(e / a), 2**62))) if math.isfinite(e / a) else 2**62 for e in extent]
        ncell = float(math.prod(cells))
        entries = 0.0
        if n:
            w = extent / np.asarray(cells, float)
            span = np.ones(n)
            for ax in range(3):
                span *= np.minimum(np.floor(2.0 * scene.radii / w[ax]) + 2.0, cells[ax])
            entries = float(span.sum())
        per_cell = 64 if opt["mailbox"] else 16
        return int(min(ncell * per_cell + entries * 240.0 + 8.0 * sum(cells) + 6 * n, 2.0**62))

    # -- build -------------------------------------------------------------------------------------
    def _build(self) -> None:
        sc, opt = self.scene, self.options
        k = opt["k"]
        n = sc.n
        # local coordinates (geometry.frame): a copy of the centres only when ref is not 0
        self.ref = frame.local_origin(sc.centres)
        self._c = sc.centres - self.ref if np.any(self.ref) else sc.centres
        lo, hi = (b - self.ref for b in sc.bounds)
        if n:
            lo = np.minimum(lo, (self._c - sc.radii[:, None]).min(axis=0))
            hi = np.maximum(hi, (self._c + sc.radii[:, None]).max(axis=0))
        extent = hi - lo
        self.scale = frame.local_scale(lo, hi)
        self.pad = PAD * self.scale
        if self.dtype == np.float32:  # the float32 kernel sees every coordinate rounded (eps32 |x|)
            self.pad = max(self.pad, frame.float32_pad(self.scale, self.ref))
        # a box of positive extent on every axis (an empty scene or a zero extent gets the pad)
        hi = np.where(extent > 0, hi, lo + max(self.pad, 1e-300))
        extent = hi - lo
        self._lo, self._hi = lo.astype(np.float64), hi.astype(np.float64)
        if opt["resolution"] == "explicit":
            cells = np.array(opt["cells"], dtype=np.int64)
        elif n == 0:
            cells = np.ones(3, dtype=np.int64)
        elif opt["resolution"] == "pow2":
            cells = pow2_cells(extent, n / float(np.prod(extent)))
        else:
            cells = proportional_cells(extent, n, float(k))
        self.cells = cells
        self.width = extent / cells
        # plane coordinates per axis, one flat array (axis a: planes[poff[a] : poff[a] + N_a + 1])
        self._planes = np.concatenate([lo[a] + np.arange(cells[a] + 1) * self.width[a] for a in range(3)])
        for a in range(3):  # the last plane is the box face exactly
            self._planes[self._poff(a) + cells[a]] = hi[a]
        self._build_lists()

    # world coordinates of the planes (the structure keeps local ones; the box's: frame.WorldBox)
    @property
    def planes(self) -> np.ndarray:
        return np.concatenate([self._planes[self._poff(a):self._poff(a) + self.cells[a] + 1] + self.ref[a] for a in range(3)])

    def _poff(self, axis: int) -> int:
        return int(sum(self.cells[:axis] + 1))

    def _sphere_boxes(self, centres, radii):
        """Index boxes B_s (lo, hi per axis, inclusive) of the cells the padded sphere boxes meet
        (``centres`` in local coordinates)."""
        rp = radii + self.pad
        lo_i = np.floor((centres - rp[:, None] - self._lo) / self.width)
        hi_i = np.floor((centres + rp[:, None] - self._lo) / self.width)
        top = self.cells - 1
        lo_i = np.clip(lo_i, 0, top).astype(np.int64)
        hi_i = np.clip(hi_i, 0, top).astype(np.int64)
        # floor may round across a plane: widen by one cell where the padded box reaches it
        for a in range(3):
            p = self._planes[self._poff(a):self._poff(a) + self.cells[a] + 1]
            lo_i[:, a] -= (lo_i[:, a] > 0) & (centres[:, a] - rp <= p[lo_i[:, a]])
            hi_i[:, a] += (hi_i[:, a] < top[a]) & (centres[:, a] + rp >= p[hi_i[:, a] + 1])
        return lo_i, hi_i

    def meets(self, sphere: np.ndarray, ijk: np.ndarray) -> np.ndarray:
        """Exact criterion for pairs: padded sphere ``sphere`` meets the closed cell ``ijk`` (k, 3)
        (Arvo: sum of squared distances from the centre to the cell's slabs <= (r + pad)^2)."""
        return self._meets(sphere, *(ijk[:, a] for a in range(3)))

    def _meets(self, sphere, i, j, k):
        """:meth:`meets` with the cell indices as three arrays (no (k, 3) temporaries)."""
        dist2 = np.zeros(sphere.shape[0])
        for a, idx in enumerate((i, j, k)):
            off = self._poff(a)
            lo_p = self._planes.take(idx + off)
            hi_p = self._planes.take(idx + (off + 1))
            x = self._c[sphere, a]  # (a column view would be copied whole by take)
            g = np.maximum(np.maximum(lo_p - x, x - hi_p), 0.0)
            dist2 += g * g
        rp = self.scene.radii.take(sphere) + self.pad
        return dist2 <= rp * rp

    def _build_lists(self) -> None:
        """CSR lists, the filter's entry copies and the mailbox counters, built in chunks of spheres
        (each chunk's temporaries stay in cache, so the build is linear in n) and sorted by cell.

        Sets ``offsets`` (cells + 1), ``lists`` (sphere indices, index order inside a cell), ``entry``
        ((4, entries) float32: centre relative to the cell's lower corner [unit], r^2 [unit^2]), ``margin``
        (the filter's slack on r^2 - |l|^2 [unit^2]) and, with ``mailbox``, ``skips``/``ambiguous`` (6 counters
        per cell, indexed 6 cell + k) and ``boxes`` (the spheres' index boxes, exact criterion).  Invariant: a
        cell lists every sphere whose padded ball (``cell_test="exact"``) or padded box (``"weak"``) meets it."""
        sc = self.scene
        n, ncell = sc.n, int(np.prod(self.cells))
        exact = self.options["cell_test"] == "exact"
        mailbox = self.options["mailbox"]
        if self.backend == "numba" and n:
            self._build_lists_numba(ncell, exact, mailbox)
        else:
            self._build_lists_numpy(ncell, exact, mailbox)
        # the filter's margin on r^2 - |l|^2 (see _cell_tests): 1e-5 of the squared size of an entry
        # (cell diagonal plus the largest radius, both sides), a few hundred float32 roundings
        size = float(np.sqrt(np.sum(self.width**2))) + 2.0 * (float(sc.radii.max()) if n else 0.0)
        self.margin = 1e-5 * size * size
        if self.dtype == np.float32:  # r^2 - |l|^2 moves by < 2 (size + shift) shift when inputs shift
            shift = frame.float32_shift(self.scale, self.ref)
            self.margin += 4.0 * (size + shift) * shift

    def _build_lists_numba(self, ncell, exact, mailbox) -> None:
        """:meth:`_build_lists_numpy` compiled (core/jit/grid.list_entries, a counting sort in two
        passes over the spheres): the same arrays, dtypes and values."""
        sc, jit = self.scene, self._kernels()
        n = sc.n
        c, r = _c_array(self._c, np.float64), _c_array(sc.radii, np.float64)
        lo, width = _c_array(self._lo, np.float64), _c_array(self.width, np.float64)
        cells, poff = _c_array(self.cells, np.int64), np.array([self._poff(a) for a in range(3)], np.int64)
        boxes = np.empty((6, n), np.int64)
        counts = np.zeros(ncell, np.int64)
        tables = [np.zeros(6 * ncell if mailbox else 1, np.int64), np.zeros(6 * ncell if mailbox and exact else 1, np.int64)]
        none_i, none_f, none_m = np.zeros(1, np.int32), np.zeros((4, 1), np.float32), np.zeros(1, np.uint8)
        jit.list_entries(False, c, r, float(self.pad), lo, width, cells, self._planes, poff, exact, mailbox, boxes,
                         counts, tables[0], tables[1], counts, none_i, none_f, none_m)
        entries = int(counts.sum())
        self.offsets = np.zeros(ncell + 1, dtype=index_dtype(entries))
        np.cumsum(counts, out=self.offsets[1:])
        cursor = counts  # reused: the next free entry of each cell, from its offset
        cursor[:] = self.offsets[:-1]
        lists = np.empty(entries, np.int32 if n <= 2**31 else np.int64)
        self.entry = np.empty((4, entries), np.float32)
        # the kernel's ambiguity bits per entry (exact mailbox), made here: a copy for the compiled
        # query (:meth:`_kernel_structure`), not part of the structure
        mask = np.zeros(entries, np.uint8) if exact and mailbox else none_m
        jit.list_entries(True, c, r, float(self.pad), lo, width, cells, self._planes, poff, exact, mailbox, boxes,
                         counts, tables[0], tables[1], cursor, lists, self.entry, mask)
        self._amb_mask = mask if exact and mailbox else None
        self.lists = lists.astype(index_dtype(max(n - 1, 0)), copy=False)
        self.skips = self.ambiguous = None
        if mailbox:
            for key, table in (("skips", tables[0]), ("ambiguous", tables[1] if exact else None)):
                if table is not None:
                    setattr(self, key, table.astype(index_dtype(int(table.max(initial=0)), np.uint8)))
        self.boxes = None
        if exact and mailbox:
            self.boxes = boxes.astype(index_dtype(int(self.cells.max()), np.uint8))

    def _build_lists_numpy(self, ncell, exact, mailbox) -> None:
        """The reference build, vectorised (the lists of :meth:`_build_lists`)."""
        sc = self.scene
        n = sc.n
        lo_i, hi_i = self._sphere_boxes(self._c, sc.radii) if n else (np.zeros((0, 3), np.int64),) * 2
        # chunks of at most BUILD_CHUNK spheres and about BUILD_ENTRIES candidate entries (one big
        # sphere may exceed it alone), so the temporaries stay bounded even for the worst cases
        cand = np.cumsum((hi_i - lo_i + 1).prod(axis=1)) if n else np.zeros(0, np.int64)
        bounds, s0 = [], 0
        while s0 < n:
            base = cand[s0 - 1] if s0 else 0
            s1 = int(np.searchsorted(cand, base + BUILD_ENTRIES, side="right"))
            s1 = min(max(s1, s0 + 1), s0 + BUILD_CHUNK, n)
            bounds.append((s0, s1))
            s0 = s1
        parts = [self._chunk_entries(a, b, lo_i, hi_i, exact, mailbox) for a, b in bounds]
        cell = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
        order = stable_argsort(cell, ncell)  # spheres stay in index order inside a cell
        counts = np.bincount(cell, minlength=ncell)
        del cell
        self.offsets = np.zeros(ncell + 1, dtype=index_dtype(int(counts.sum())))
        np.cumsum(counts, out=self.offsets[1:])
        ldt = index_dtype(max(n - 1, 0))
        self.lists = np.concatenate([p[1].astype(ldt) for p in parts] or [np.zeros(0, ldt)])[order]
        # the filter's copies as four contiguous float32 rows (x, y, z relative to the cell's corner, r^2)
        entry = np.concatenate([p[2] for p in parts] or [np.zeros((0, 4), np.float32)])[order]
        self.entry = np.ascontiguousarray(entry.T)
        del entry
        # the mailbox as per-cell counts: skips[6 cell + k] = entries of the cell whose sphere was on
        # the list of the neighbour the ray came from (k = 2a for the lower neighbour on axis a, 2a + 1
        # for the upper one), ambiguous[6 cell + k] (exact criterion) = entries whose sphere's index
        # box holds that neighbour although the neighbour does not list it (resolved per ray)
        self.skips = self.ambiguous = None
        if mailbox:
            for key, col in (("skips", 3), ("ambiguous", 4)):
                if key == "ambiguous" and not exact:
                    continue
                keys = np.concatenate([p[col] for p in parts] or [np.zeros(0, np.int64)])
                table = np.bincount(keys, minlength=6 * ncell)
                del keys
                setattr(self, key, table.astype(index_dtype(int(table.max(initial=0)), np.uint8)))
        self.boxes = None
        if exact and mailbox:  # the ambiguous entries and the walk back of the exact mailbox need B_s
            bdt = index_dtype(int(self.cells.max()), np.uint8)
            self.boxes = np.ascontiguousarray(np.concatenate([lo_i, hi_i], axis=1).T, dtype=bdt)  # (6, n): lo_xyz, hi_xyz rows

    def _chunk_entries(self, s0, s1, lo_all, hi_all, exact, mailbox):
        """Entries of spheres s0..s1-1: (flat cell, sphere, filter copy (k, 4) float32, and the keys
        6 cell + direction of the mailbox's skipped and ambiguous entries).

        ``lo_all``/``hi_all`` are the spheres' inclusive index boxes B_s (cells per axis); ``exact`` keeps only
        the cells the padded ball meets (Arvo's test, separable per axis, the same floats as :meth:`meets`),
        else every cell of B_s.  Direction k = 2a (lower neighbour on axis a) or 2a + 1 (upper): an entry is a
        skip when that neighbour lists the sphere too, ambiguous (exact criterion) when the neighbour is in
        B_s but does not list it.  Cell and sphere arrays are int64; the filter copy is in the scene's unit."""
        sc = self.scene
        ny, nz = int(self.cells[1]), int(self.cells[2])
        c, r = self._c[s0:s1], sc.radii[s0:s1]
        lo_i, hi_i = lo_all[s0:s1], hi_all[s0:s1]
        k = s1 - s0
        span = hi_i - lo_i + 1
        # Arvo's test is separable: the squared distance to cell (i, j, k) is gx(i) + gy(j) + gz(k);
        # per axis a table of g^2 for each sphere and each index of its range (the same formula, in
        # the same order, as :meth:`meets`, so both give the same bits)
        G, goff = [], []
        for a in range(3):
            first = np.cumsum(span[:, a]) - span[:, a]
            s_a = np.repeat(np.arange(k), span[:, a])
            idx = np.arange(s_a.size) - first[s_a] + lo_i[s_a, a]
            pl = self._planes[self._poff(a):self._poff(a) + self.cells[a] + 1]
            x = c[s_a, a]
            g = np.maximum(np.maximum(pl[idx] - x, x - pl[idx + 1]), 0.0)
            G.append(g * g)
            goff.append(first)
        per = span.prod(axis=1)
        sphere = np.repeat(np.arange(k), per)
        # local offset of each entry inside its sphere's index box, decoded to (tx, ty, tz)
        local = np.arange(sphere.size) - np.repeat(np.cumsum(per) - per, per)
        sz = span[sphere, 2]
        t = [None, None, local % sz]
        rest = local // sz
        sy = span[sphere, 1]
        t[1] = rest % sy
        t[0] = rest // sy
        gi = [goff[a][sphere] + t[a] for a in range(3)] if (exact or mailbox) else None
        rp2 = (r + self.pad) ** 2
        if exact:
            dist2 = G[0][gi[0]] + G[1][gi[1]]
            dist2 += G[2][gi[2]]
            keep = np.flatnonzero(dist2 <= rp2[sphere])
            sphere, t, gi = sphere[keep], [v[keep] for v in t], [v[keep] for v in gi]
        ijk = [lo_i[sphere, a] + t[a] for a in range(3)]
        cell = (ijk[0] * ny + ijk[1]) * nz + ijk[2]
        # the filter's copy of each entry: centre relative to its cell's lower corner, r^2 (float32)
        entry = np.empty((sphere.size, 4), dtype=np.float32)
        for a in range(3):
            entry[:, a] = c[sphere, a] - self._planes[self._poff(a) + ijk[a]]
        entry[:, 3] = r[sphere] ** 2
        # per entry and neighbour direction k = 2a (lower neighbour on axis a) or 2a + 1 (upper): the
        # neighbour lies in the sphere's index box B_s (weak: it lists the sphere); with the exact
        # criterion also whether it lists the sphere; counted per (cell, k)
        skips, amb = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
        if mailbox and sphere.size:
            span_e = span[sphere]
            rp2_e = rp2[sphere]
            for a in range(3):
                for side, delta in ((0, -1), (1, 1)):
                    inb = t[a] > 0 if delta < 0 else t[a] < span_e[:, a] - 1
                    rows = np.flatnonzero(inb)
                    if exact and rows.size:
                        terms = [G[b][gi[b][rows] + (delta if b == a else 0)] for b in range(3)]
                        d2 = terms[0] + terms[1]
                        d2 += terms[2]
                        on = d2 <= rp2_e[rows]
                        amb.append(6 * cell[rows[~on]] + (2 * a + side))
                        rows = rows[on]
                    skips.append(6 * cell[rows] + (2 * a + side))
        return cell, sphere + s0, entry, np.concatenate(skips), np.concatenate(amb)

    def _structure_arrays(self):
        local = self._c if self._c is not self.scene.centres else None  # the local centres, when a copy
        return [a for a in (self.offsets, self.lists, self._planes, self.entry, self.skips, self.ambiguous, self.boxes, local)
                if a is not None]

    # -- statistics --------------------------------------------------------------------------------
    def cell_counts(self) -> np.ndarray:
        """Objects on each cell's list (nx * ny * nz,), cells in x-major order."""
        return np.diff(self.offsets.astype(np.int64))

    def cell_histogram(self) -> np.ndarray:
        """Objects-per-cell histogram: entry j is the number of cells whose list holds j spheres."""
        return np.bincount(self.cell_counts())

    def info(self) -> dict:
        counts = self.cell_counts()
        return {**super().info(), "cells": self.cells.tolist(), "cell_width": self.width.tolist(),
                "entries": int(self.lists.size), "objects_per_cell_mean": float(counts.mean()),
                "objects_per_cell_max": int(counts.max(initial=0)), "empty_cells": int(np.sum(counts == 0))}

    # -- traversal ---------------------------------------------------------------------------------
    def trace(self, origin, direction, origin_sphere: int = -1) -> Trace:
        """The cells one ray visits (kind ``"cells"``), from the traversal that answers batches.

        ``regions`` are flat cell ids (x-major) in visiting order, ``boxes`` their [lo, hi] in world
        coordinates, ``tested[k]`` the spheres counted as N_I in cell k: its list less the ray's own
        sphere and, with ``mailbox``, less the spheres on an earlier visited cell's list (the mailbox
        counts these exactly, :meth:`_resolve_ambiguous`).  A ray beyond the pad's cover gets the
        brute force: one region -1 (the grid's box) testing every sphere but its own, no step."""
        rays = self._trace_ray(origin, direction, origin_sphere)
        path = []
        hits = self._intersect(rays, path)
        own = int(rays.origin_sphere[0])
        regions, tested, seen = [], [], set()
        for cell in path:
            on = self.lists[self.offsets[cell]:self.offsets[cell + 1]].astype(np.int64)
            on = on[on != own]
            if self.options["mailbox"]:
                on = np.array([s for s in on.tolist() if s not in seen], np.int64)
                seen.update(on.tolist())
            regions.append(int(cell)), tested.append(on)
        boxes = np.zeros((len(path), 2, 3))
        if path:
            ijk = np.stack(np.unravel_index(np.asarray(path), tuple(int(v) for v in self.cells)), axis=1)
            for a in range(3):
                boxes[:, 0, a] = self._planes[self._poff(a) + ijk[:, a]]
                boxes[:, 1, a] = self._planes[self._poff(a) + ijk[:, a] + 1]
            boxes[:, 0] = frame.to_world(boxes[:, 0], self.ref, lower=True)
            boxes[:, 1] = frame.to_world(boxes[:, 1], self.ref, lower=False)
        if hits.tests[0] and not path:  # the brute force (far origin)
            regions, tested = [-1], [np.setdiff1d(np.arange(self.scene.n), [own])]
            boxes = np.stack([self.lo, self.hi])[None]
        return Trace("cells", regions, tested, int(hits.index[0]), float(hits.t[0]), int(hits.steps[0]), boxes)

    def _intersect(self, rays: Rays, path: list | None = None) -> Hits:
        """First hits of ``rays`` by the 3DDDA (Amanatides and Woo 1987), vectorised over a working set.

        Rays are clipped to the grid's box and started in the cell of their entry point (:meth:`_enter`); each
        iteration steps every ray of the set by one cell (the nearest next plane, ties x before y before z,
        recomputed from the stored planes), tests the cell's list (:meth:`_cell_tests`) and retires the rays
        whose best hit lies in the cell (t_best <= t_exit) or that leave the grid; the set
        (:class:`traversal.WorkingSet` of ``WORKING_SET`` rays, state :class:`GridRays`) is refilled when it
        has shrunk to half.  ``path`` (one-ray blocks, :meth:`trace`): the flat cells visited are appended.

        Returns :class:`Hits`: t [unit] and sphere index (inf, -1: a miss), ``tests`` = N_I (each list entry
        of every visited cell, less the mailbox's skips and the ray's own sphere) and ``steps`` = cells
        visited.  Invariant: answers bit-identical to the brute force (the kernel on the scene's own floats)."""
        m = len(rays)
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests, steps = np.zeros(m, np.int64), np.zeros(m, np.int64)
        if self.scene.n == 0 or m == 0:
            return Hits(best_t, best_i, tests, steps)
        d_all = rays.directions + 0.0  # -0.0 -> +0.0
        o_local = rays.origins - self.ref  # the traversal's coordinates (see geometry.frame)
        t0, _, inside = clip(o_local, d_all, self._lo, self._hi)
        # rays meeting only the box grown by the pad (fl(c - r) may lie an ulp inside a sphere's exact
        # extent) enter there; the others keep the box's own entry point
        t0_pad, _, inside_pad = clip(o_local, d_all, self._lo - self.pad, self._hi + self.pad)
        t0 = np.where(inside, t0, t0_pad)
        inside |= inside_pad
        far = frame.far_rays(o_local, self.scale, ref=self.ref, dtype=self.dtype)
        if far.any():  # beyond the pad's cover: the brute force
            ids = np.flatnonzero(far)
            tests[ids] = frame.brute_force(rays.origins, d_all, rays.origin_sphere, self.scene.centres,
                                           self.scene.radii, self.ref, self.dtype, ids, best_t, best_i)
            inside &= ~far
        if not inside.any():
            return Hits(best_t, best_i, tests, steps)
        N = [int(v) for v in self.cells]
        planes = [self._planes[self._poff(a):self._poff(a) + N[a] + 1] for a in range(3)]
        stride = (N[1] * N[2], N[2], 1)
        own_any = bool(np.any(rays.origin_sphere >= 0))
        work = WorkingSet(np.flatnonzero(inside), WORKING_SET,
                          lambda ids, it: self._enter(ids, it, o_local, d_all, t0, rays.origin_sphere, own_any, planes))
        mailbox = self.options["mailbox"]
        history = [] if self.ambiguous is not None else None
        it = 0
        while work.refill(it):
            S = work.state
            ray, flat = S.ray, S.cell
            start = self.offsets.take(flat).astype(np.int64)
            cnt = self.offsets.take(flat + 1).astype(np.int64) - start
            # N_I of the cell: its list, less the spheres tested in earlier cells (mailbox), less the
            # ray's own sphere
            S.tests += cnt
            if mailbox and it > 0:
                later = S.born < it  # not the ray's first cell
                key = flat * 6 + S.came_from
                S.tests -= self.skips.take(key) * later
                if self.ambiguous is not None:
                    self._resolve_ambiguous(S, key, later, start, cnt, history, it)
            if own_any:
                self._own_on_list(S, mailbox)
            if history is not None:
                history.append((ray, flat))
            if path is not None:
                path.append(int(flat[0]))
            cum = np.cumsum(cnt)
            if cum[-1]:
                q = [(S.o[a] + S.t_cur * S.d[a] - planes[a].take(S.ijk[a])).astype(np.float32) for a in range(3)]
                self._cell_tests(S, q, start, cnt, cum, best_t, best_i, rays.origins)
            # the cell's exit: the nearest next plane; ties step x before y before z (then the other
            # axis at the same t on the next iteration)
            t0_, t1_, t2_ = S.t_next
            on0 = (t0_ <= t1_) & (t0_ <= t2_)
            on1 = ~on0 & (t1_ <= t2_)
            on2 = ~(on0 | on1)
            t_exit = np.minimum(np.minimum(t0_, t1_), t2_)
            go = best_t.take(ray) > t_exit
            S.t_cur = t_exit
            S.cell = flat = flat.copy()  # (the history keeps the old one)
            if mailbox:  # the previous cell: the lower (step +) or upper (step -) neighbour
                S.came_from = np.where(on0, S.back[0], np.where(on1, S.back[1], S.back[2]))
            # step the exit axis; its next plane is recomputed from the stored planes (no drift)
            for a, on in enumerate((on0, on1, on2)):
                idx = np.flatnonzero(on)
                if idx.size == 0:
                    continue
                s_a = S.step[a].take(idx)
                c_new = S.ijk[a].take(idx) + s_a
                out = (c_new < 0) | (c_new >= N[a])
                if out.any():
                    go[idx[out]] = False
                S.ijk[a][idx] = c_new
                flat[idx] += s_a * stride[a]
                plane = planes[a].take(c_new + (s_a > 0), mode="clip")
                S.t_next[a][idx] = (plane - S.o[a].take(idx)) / S.d[a].take(idx)
            if not go.all():
                done = np.flatnonzero(~go)
                rid = ray.take(done)
                tests[rid] = S.tests.take(done)
                steps[rid] = it + 1 - S.born.take(done)  # one cell per iteration
                work.keep(go)
            it += 1
        return Hits(best_t, best_i, tests, steps)

    def _intersect_numba(self, rays: Rays) -> Hits:
        """:meth:`_intersect` compiled (core/jit/grid.py): one ray per loop iteration, the same stepping,
        counting, filter and kernel, so the same Hits bit for bit; rays beyond the pad's cover get the
        same brute force (:func:`frame.brute_force`) here."""
        m, n, dt = len(rays), self.scene.n, self.dtype
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests, steps = np.zeros(m, np.int64), np.zeros(m, np.int64)
        if n == 0 or m == 0:
            return Hits(best_t, best_i, tests, steps)

        o, d = _c_array(rays.origins, np.float64), _c_array(rays.directions, np.float64)
        d_k = d + 0.0  # -0.0 -> +0.0, as _intersect's d_all
        k = self._kernel_structure
        single = k["single"]
        if single:
            o_s, d_s = o.astype(dt), d_k.astype(dt)
        else:
            o_s = d_s = np.zeros((1, 3), np.float32)
        far = np.zeros(m, bool)
        jit = self._kernels()
        jit_runtime.parallel_for(
            jit.intersect, m, o, d_k, o_s, d_s, _c_array(rays.origin_sphere, np.int64), k["ref"], frame.FAR * self.scale,
            k["world_lim"], self._lo, self._hi, self._lo - self.pad, self._hi + self.pad, k["width"], k["cells"],
            self._planes, k["poff"], k["rec"], k["lists"], k["sph"], k["sph_s"], k["amb_mask"], k["boxes"],
            k["mailbox"], k["exact"], k["resolve"], k["c_local"], k["r"], float(self.pad), single,
            best_t, best_i, tests, steps, far, grain=jit.chunk(m, jit_runtime.threads()))
        if far.any():  # beyond the pad's cover: the brute force, as in _intersect
            ids = np.flatnonzero(far)
            tests[ids] = frame.brute_force(rays.origins, d_k, rays.origin_sphere, self.scene.centres,
                                           self.scene.radii, self.ref, dt, ids, best_t, best_i)
        return Hits(best_t, best_i, tests, steps)

    @functools.cached_property
    def _kernel_structure(self) -> dict:
        """The structure in the compiled kernel's layout (core/jit/grid.py), made once on the first
        numba batch, not per batch: one record per cell (list bounds, mailbox counts), the spheres'
        (x, y, z, r) in list order (a cell's spheres contiguous: no gather per test; float32 copies
        for the float32 kernel) and the ambiguity bits per entry.  A copy kept beside the structure
        (:attr:`kernel_bytes`), not counted in :attr:`memory_bytes` (the structure both backends share)."""
        jit = self._kernels()
        single = np.dtype(self.dtype) == np.float32  # the same kernel takes float32 copies for the exact test
        mailbox, exact = bool(self.options["mailbox"]), self.options["cell_test"] == "exact"
        resolve = self.ambiguous is not None
        small = np.zeros(1, np.int32)
        ncell = int(np.prod(self.cells))
        entries = int(self.lists.size)
        rdt = np.int32 if entries < 2**31 else np.int64
        rec = _aligned_empty((ncell, 8), rdt)
        jit.cell_records(self.offsets, self.skips if mailbox else small, self.ambiguous if resolve else small,
                         mailbox, resolve, rec)
        lists = _c_array(self.lists, np.int32)
        sph = _aligned_empty((entries, 4), np.float64)
        jit.sphere_rows(lists, _c_array(self.scene.centres, np.float64), _c_array(self.scene.radii, np.float64), sph)
        sph_s = None
        if single:
            sph_s = _aligned_empty((entries, 4), np.float32)
            sph_s[...] = sph  # rounded to nearest, as astype
        cells, poff = _c_array(self.cells, np.int64), np.array([self._poff(a) for a in range(3)], np.int64)
        c_local, r = _c_array(self._c, np.float64), _c_array(self.scene.radii, np.float64)
        boxes = _c_array(self.boxes, np.int32) if resolve else np.zeros((6, 1), np.int32)
        amb_mask = self.__dict__.pop("_amb_mask", None) if resolve else np.zeros(1, np.uint8)
        if amb_mask is None:  # the NumPy build's structure: the bits from the lists
            amb_mask = np.zeros(entries, np.uint8)
            jit.entry_masks(_c_array(self.offsets, np.int64), lists, cells, boxes, c_local, r, self._planes, poff,
                            float(self.pad), amb_mask)
        return {
            "single": single, "mailbox": mailbox, "exact": exact, "resolve": resolve,
            "ref": _c_array(self.ref, np.float64), "width": _c_array(self.width, np.float64),
            "world_lim": 2.0 * (float(np.max(np.abs(self.ref))) + self.scale) if single else 0.0,
            "cells": cells, "poff": poff, "rec": rec, "lists": lists, "amb_mask": amb_mask, "boxes": boxes,
            "sph": sph if not single else np.zeros((1, 4), np.float64),
            "sph_s": sph_s if single else np.zeros((1, 4), np.float32),
            "c_local": c_local, "r": r,
        }

    @property
    def kernel_bytes(self) -> int:
        """Bytes of the compiled kernel's copy of the structure (0 before the first numba batch)."""
        k = self.__dict__.get("_kernel_structure")
        return 0 if k is None else int(sum(v.nbytes for v in k.values() if isinstance(v, np.ndarray)))

    def _enter(self, ray, it, o_local, d_all, t0, origin_sphere, own_any, planes) -> "GridRays":
        """The state of rays ``ray`` (sorted ids) in their first cell, entered at iteration ``it``."""
        k = ray.size
        N = self.cells
        tin = t0[ray]
        o, d = np.ascontiguousarray(o_local[ray].T), np.ascontiguousarray(d_all[ray].T)
        ijk, t_next = np.empty((3, k), np.int64), np.full((3, k), np.inf)
        for a in range(3):
            x = o[a] + tin * d[a]
            ijk[a] = np.clip(np.floor((x - self._lo[a]) / self.width[a]), 0, N[a] - 1)
            up = d[a] > 0
            moving = np.flatnonzero(d[a] != 0)
            t_next[a, moving] = (planes[a].take(ijk[a, moving] + up[moving]) - o[a, moving]) / d[a, moving]
        flat = (ijk[0] * int(N[1]) + ijk[1]) * int(N[2]) + ijk[2]
        S = GridRays(ray=ray, o=o, d=d, d32=d.astype(np.float32), t_cur=tin, ijk=ijk, cell=flat, t_next=t_next,
                     step=(d > 0).astype(np.int64) - (d < 0), back=np.where(d < 0, 1, 0) + 2 * np.arange(3)[:, None],
                     came_from=np.zeros(k, np.int64), born=np.full(k, it, np.int64), tests=np.zeros(k, np.int64))
        if own_any:  # index boxes of the rays' own spheres: is the own sphere on a cell's list
            own = origin_sphere[ray]
            olo, ohi = self._sphere_boxes(self._c[np.maximum(own, 0)], self.scene.radii[np.maximum(own, 0)])
            S.own, S.own_seen = own, np.zeros(k, bool)
            S.own_lo, S.own_hi = np.ascontiguousarray(olo.T), np.ascontiguousarray(ohi.T)
        return S

    def _resolve_ambiguous(self, S, key, later, start, cnt, history, it):
        """Exact-criterion mailbox for the entries of the current cell whose index box B_s holds the
        previous cell although that cell does not list them: walk back along the path (see
        :meth:`_seen_before`); those tested in an earlier cell are taken off the step's N_I."""
        sel = np.flatnonzero(self.ambiguous.take(key) * later)
        if sel.size == 0:
            return
        n_s = cnt.take(sel)
        local = np.repeat(np.arange(sel.size), n_s)
        pos = np.repeat(start.take(sel) - (np.cumsum(n_s) - n_s), n_s)
        pos += np.arange(local.size)
        sph = self.lists.take(pos).astype(np.int64)
        # the previous cell of each pair's ray: one step back along the axis of the last step
        k = S.came_from.take(sel)
        inb = np.ones(local.size, bool)
        prev = []
        for a in range(3):
            c = S.ijk[a].take(sel)
            c -= k == 2 * a
            c += k == 2 * a + 1
            c = c.take(local)
            inb &= (c >= self.boxes[a].take(sph)) & (c <= self.boxes[3 + a].take(sph))
            prev.append(c)
        amb = np.flatnonzero(inb)
        amb = amb[~self._meets(sph.take(amb), *(c.take(amb) for c in prev))]
        rows = sel.take(local.take(amb))
        seen = self._seen_before(S.ray.take(rows), S.born.take(rows), sph.take(amb), history, it)
        S.tests[sel] -= np.bincount(local.take(amb[seen]), minlength=sel.size)

    def _own_on_list(self, S, mailbox):
        """A ray leaving its own sphere never tests it: take it off N_I where it is on the current
        cell's list (its index box holds the cell and, exact criterion, the sphere meets the cell),
        unless the mailbox already did (it was on an earlier cell's list)."""
        on = S.own >= 0
        for a in range(3):
            on &= (S.ijk[a] >= S.own_lo[a]) & (S.ijk[a] <= S.own_hi[a])
        if self.options["cell_test"] == "exact":
            idx = np.flatnonzero(on)
            on[idx] = self._meets(S.own.take(idx), *(S.ijk[a].take(idx) for a in range(3)))
        S.tests -= on & ~(S.own_seen if mailbox else False)
        S.own_seen |= on

    def _cell_tests(self, S, q, start, cnt, cum, best_t, best_i, origins):
        """Test the spheres of each active ray's current cell and fold the hits into the best hits.

        The gathered pairs go through a float32 filter first: with f = e - q (centre and a point of
        the ray inside the cell, both relative to the cell's corner), a pair can hit only if
        r^2 - |f|^2 + (f.d)^2 >= 0; the filter keeps it when that value is >= -margin, far above
        float32 rounding, so no hit is lost.  Kept pairs get the exact :func:`kernel.pair_hits`
        on the raw coordinates (``origins``).
        Every pair on the list counts as a test (N_I, counted per cell in :meth:`_intersect`),
        filtered or not; a sphere the mailbox skips may be tested again here, which changes no hit
        (the same pair gives the same t, already folded into the best hit)."""
        ray = S.ray
        seg = cum - cnt
        local = np.repeat(np.arange(cnt.size), cnt)  # the pair's ray (position in the active set)
        pos = (start - seg).take(local)
        pos += np.arange(int(cum[-1]))
        e = self.entry
        fx = e[0].take(pos)
        fx -= q[0].take(local)
        fy = e[1].take(pos)
        fy -= q[1].take(local)
        fz = e[2].take(pos)
        fz -= q[2].take(local)
        b = fx * S.d32[0].take(local)
        tmp = fy * S.d32[1].take(local)
        b += tmp
        np.multiply(fz, S.d32[2].take(local), out=tmp)
        b += tmp
        b = line_disc(fx, fy, fz, b, e[3].take(pos))
        idx = np.flatnonzero(b >= -self.margin)
        if idx.size == 0:
            return
        loc = local.take(idx)
        sph = self.lists.take(pos.take(idx)).astype(np.int64)
        if S.own is not None:  # never the ray's own sphere
            keep = np.flatnonzero(sph != S.own.take(loc))
            loc, sph = loc.take(keep), sph.take(keep)
        rid = ray.take(loc)
        d = np.stack([S.d[0].take(loc), S.d[1].take(loc), S.d[2].take(loc)], axis=1)
        t = pair_hits(origins[rid], d, self.scene.centres[sph], self.scene.radii[sph], self.dtype)
        may = t <= best_t.take(rid)  # only these can win (ties go to nearest's index rule)
        if may.any():
            nearest(rid[may], t[may], sph[may], best_t, best_i)

    def _seen_before(self, ray, born, sph, history, it):
        """Exact-criterion mailbox for pairs whose previous cell lies in B_s but misses the sphere:
        walk back along the ray's path (``history``: per loop iteration the sorted ids of the rays
        in the working set and their cells; a ray entered at iteration ``born``) while the cells
        stay in B_s (a contiguous run, see the module docstring); True when one of them has the
        sphere on its list."""
        seen = np.zeros(ray.size, dtype=bool)
        open_ = np.flatnonzero(born <= it - 2)
        N = self.cells
        nyz, nz = int(N[1] * N[2]), int(N[2])
        j = it - 2
        while open_.size and j >= 0:
            ids, flats = history[j]
            f = flats.take(np.searchsorted(ids, ray.take(open_)))
            s = sph.take(open_)
            ijk = (f // nyz, (f // nz) % int(N[1]), f % nz)
            inb = np.ones(f.size, bool)
            for a in range(3):
                inb &= (ijk[a] >= self.boxes[a].take(s)) & (ijk[a] <= self.boxes[3 + a].take(s))
            keep = np.flatnonzero(inb)
            open_, s = open_.take(keep), s.take(keep)
            met = self._meets(s, *(v.take(keep) for v in ijk))
            seen[open_[met]] = True
            open_ = open_[~met]
            j -= 1
            open_ = open_[born.take(open_) <= j]  # not before the ray's first cell
        return seen
