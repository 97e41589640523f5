"""The provocative algorithm (section 5.1): spheres sorted once by centre distance from a fixed eye.

Preprocessing sorts the spheres by |c - eye| (O(n log n)); a ray from the eye tests them in that
order and stops before sphere k when every sphere not yet tested starts beyond its best hit,
min_{j >= k} (|c_j - eye| - r_j) > t_best: the rule eqs. 9 and 10 count (the paper's "stop at the
first intersection found" taken literally returns non-nearest spheres).

Invariants: answers equal the brute force's (ties tested: lowest index wins); N_I is the count of the
one-ray-at-a-time algorithm, K* = searchsorted(s, t*, "right") over the suffix minima s, or p + 1 for
the hit at order position p if more (rounding can put t* a hair below s_p: a ray aimed at a centre),
although the spheres are tested in doubling chunks (extra kernel calls are not counted).  Only rays from the eye
are accepted.  Option ``sort=lazy`` places only as much of the order as the rays walk (a prefix
grown on demand, always the full sort's; the same answers and N_I), for a few rays from a new eye
(the Blender shot: its eye is the ray's origin).  Lengths in the scene's unit.  Why the rule, and the proof of the vectorised count:
docs/algorithms/provocative.md.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from .._validate import as_finite_array
from ..accelerator import Accelerator, Hits, Option, Trace, choice, parse_point, positive_int, register
from ..geometry.kernel import candidate_pairs_from_eye, eye_filter_terms, filter_coordinates, nearest, pair_hits
from ..jit import runtime as jit_runtime
from ..model.rays import Rays

LAZY_FIRST = 1024  # sort=lazy: order positions placed at build time
LAZY_GROWTH = 8  # and the factor the prefix grows by when a ray walks past it
GRAIN = 1024  # rays per chunk of the compiled walk (runtime.parallel_for): about 0.1-1 ms of work


def stable_argsort(x: np.ndarray) -> np.ndarray:
    """``np.argsort(x, kind="stable")`` of finite x (equal keys in index order) by the faster
    introsort, then each run of equal keys put in index order (exact ties are rare here: centre
    distances)."""
    o = np.argsort(x)
    xs = x[o]
    tie = xs[1:] == xs[:-1]
    if tie.any():
        member = np.zeros(x.size, bool)
        member[1:] |= tie
        member[:-1] |= tie
        pos = np.flatnonzero(member)
        run = np.cumsum(np.concatenate([[True], ~tie]))[pos]  # one id per run of equal keys
        o[pos] = o[pos][np.lexsort((o[pos], run))]
    return o


@dataclass
class _Prefix:
    """The first ``size`` positions of the test order, each array in order (``suffix_min`` has one
    entry more: the minimum start of the spheres after them); replaced whole when it grows, so a
    reader holding one sees a consistent prefix."""
    order: np.ndarray
    dist: np.ndarray
    suffix_min: np.ndarray
    centres: np.ndarray
    radii: np.ndarray
    shifted: np.ndarray
    w: np.ndarray
    b_min: np.ndarray
    axes: tuple | None = None

    @property
    def size(self) -> int:
        return int(self.order.size)


@register
class Provocative(Accelerator):
    name = "provocative"
    OPTIONS = {
        "eye": Option(None, parse_point, "the fixed eye x,y,z (default: the centre of the scene's cube)"),
        "first_chunk": Option(16, positive_int(), "spheres in the first chunk; chunks double after it"),
        "sort": Option("full", choice("full", "lazy"), "full: the whole order at build time; lazy: only as much of "
                       "it as the rays walk (the same order, answers and N_I; for a few rays from a new eye)"),
    }
    COMMON = {**Accelerator.COMMON, "block": Option(8192, positive_int(), "rays per block")}
    DEFAULT_ORIGINS = "eye"
    ORIGINS = ("eye",)  # rays from its eye only (section 5.1)
    NEEDS_EYE = True
    BACKENDS = ("numpy", "numba")

    @classmethod
    def estimate_memory_bytes(cls, scene, options) -> int:
        # the peak while the order is placed, either sort: the per-sphere arrays it is gathered from
        # (distance, start, shift, the filter's two terms, the unplaced rest: 64 n), the order's
        # arrays (order, distances, suffix minimum, radii, the two terms: 8 n each; centres and their
        # shift: 24 n each) and the sort's temporaries (about 48 n); measured 202 n at n = 3000.
        # What stays is 96 n (full) or 152 n (lazy, which keeps the per-sphere arrays)
        return 208 * scene.n + 8

    def _build(self) -> None:
        sc = self.scene
        eye = self.options["eye"]
        self.eye = sc.centre.astype(float) if eye is None else as_finite_array(eye, "eye", shape=(3,))
        self.options["eye"] = self.eye.tolist()
        dist = np.sqrt(np.sum((sc.centres - self.eye) ** 2, axis=1))
        shifted = filter_coordinates(sc.centres, self.eye, self.dtype)  # as the kernel sees them (elementwise)
        w, b_min, self._filter_margin = eye_filter_terms(shifted, sc.radii, self.dtype)
        # per sphere, in scene order: what the order's prefix is gathered from (start: |c - eye| - r)
        self._by_sphere = (dist, dist - sc.radii, shifted, w, b_min)
        self._rest = np.arange(sc.n, dtype=np.int64)  # spheres not yet placed in the order (ascending)
        empty = np.zeros(0)
        self._prefix = _Prefix(np.zeros(0, np.int64), empty, np.array([np.inf]), np.zeros((0, 3)), empty,
                               np.zeros((0, 3)), empty, empty)
        self._grow = threading.Lock()
        # the kernel's t may fall below the exact |c - eye| - r by its rounding (float32: eps32 of
        # the scene's scale): rays go on while the next start is within this margin of their best hit
        scale = float(np.max(dist, initial=0.0) + np.max(sc.radii, initial=0.0) + np.max(np.abs(self.eye)))
        self._stop_margin = 64.0 * float(np.finfo(self.dtype).eps) * (1.0 + scale)
        if self.options["sort"] == "full":
            self._extend(sc.n)
            self._by_sphere = self._rest = None  # all placed: the order alone is the structure
        else:
            self._extend(min(LAZY_FIRST, sc.n))

    def _extend(self, want: int) -> "_Prefix":
        """The order's prefix, grown to at least ``want`` positions (sort=lazy: the spheres nearest the
        eye first, a partition of the rest then a stable sort of what it picks).  The prefix is always
        the stable sort's: every sphere at the boundary distance is taken with it, so ties keep the
        lower index first; its suffix minimum at k < len is the full order's (the spheres at positions
        >= k are the same set however far the prefix reaches: min of the placed ones from k, and of
        the rest), and at len it is the rest's minimum start (inf when none is left)."""
        p = self._prefix
        if want <= p.size or self._rest is None or not self._rest.size:
            return p
        if want > self.scene.n // 4:  # most of the order: one sort of the rest beats more partitions
            want = self.scene.n
        with self._grow:
            p, rest = self._prefix, self._rest
            if want <= p.size or not rest.size:
                return p
            dist, start, shifted, w, b_min = self._by_sphere
            d_rest, k = dist[rest], want - p.size
            if k < rest.size:
                pick = np.flatnonzero(d_rest <= np.partition(d_rest, k - 1)[k - 1])
            else:
                pick = np.arange(rest.size)
            new = rest[pick[stable_argsort(d_rest[pick])]]  # rest ascending: ties by index
            self._rest = rest = np.delete(rest, pick) if pick.size < rest.size else rest[:0]
            sc = self.scene
            order = np.concatenate([p.order, new])
            starts = np.append(start[order], start[rest].min(initial=np.inf))
            suffix_min = np.minimum.accumulate(starts[::-1])[::-1]
            self._prefix = p = _Prefix(order, np.concatenate([p.dist, dist[new]]), suffix_min,
                                       np.concatenate([p.centres, np.take(sc.centres, new, axis=0)]),
                                       np.concatenate([p.radii, sc.radii[new]]),
                                       np.concatenate([p.shifted, np.take(shifted, new, axis=0)]), np.concatenate([p.w, w[new]]),
                                       np.concatenate([p.b_min, b_min[new]]))
            return p

    # the prefix's arrays under their old names (sort=full: the whole order)
    order = property(lambda self: self._prefix.order)
    dist = property(lambda self: self._prefix.dist)
    suffix_min = property(lambda self: self._prefix.suffix_min)
    _centres = property(lambda self: self._prefix.centres)
    _radii = property(lambda self: self._prefix.radii)
    _shifted = property(lambda self: self._prefix.shifted)
    _terms = property(lambda self: (self._prefix.w, self._prefix.b_min, self._filter_margin))

    def _structure_arrays(self):
        p = self._prefix
        arrays = [p.order, p.dist, p.suffix_min, p.centres, p.radii, p.shifted, p.w, p.b_min]
        if self._by_sphere is not None:
            arrays += [*self._by_sphere, self._rest]
        return arrays

    def at_eye(self, eye) -> "Provocative":
        """This algorithm for rays from another ``eye`` (the Blender shot's: the ray's origin): built
        there with sort=lazy, so it costs O(n) plus the part of the order its rays walk; the other
        options are this structure's."""
        return type(self)(self.scene, **dict(self.options, eye=tuple(float(v) for v in eye), sort="lazy"))

    def _check_rays(self, rays: Rays) -> None:
        super()._check_rays(rays)
        off = np.any(rays.origins != self.eye, axis=1)
        if off.any():
            i = int(np.argmax(off))
            raise ValueError(f"the provocative algorithm answers rays from its eye {self.eye.tolist()} only; "
                             f"ray {i} starts at {rays.origins[i].tolist()} (use the 'eye' origin model)")

    def _intersect(self, rays: Rays, record: list | None = None) -> Hits:
        """``record`` (a one-ray block, :meth:`trace`): the loop appends each kernel call's (order
        positions, hit distances) to it."""
        m, n = len(rays), self.scene.n
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        best_k = np.full(m, -1, np.int64)  # order position of the best hit
        active = np.arange(m)
        s, size = 0, int(self.options["first_chunk"])
        p = self._prefix
        while s < n and active.size:
            e = min(s + size, n)
            if e > p.size:
                p = self._extend(max(e, LAZY_GROWTH * p.size))
            d = rays.directions[active]
            ri, k = candidate_pairs_from_eye(d, p.shifted[s:e], (p.w[s:e], p.b_min[s:e], self._filter_margin))
            k = k + s
            sphere = p.order[k]
            ray = active[ri]
            own = sphere == rays.origin_sphere[ray]
            if own.any():
                ray, k, sphere = ray[~own], k[~own], sphere[~own]
            t = pair_hits(rays.origins[ray], rays.directions[ray], p.centres[k], p.radii[k], self.dtype)
            if record is not None:
                record.append((k, t))
            nearest(ray, t, sphere, best_t, best_i)
            won = (best_i[ray] == sphere) & (best_t[ray] == t)
            best_k[ray[won]] = k[won]
            active = active[best_t[active] >= p.suffix_min[e] - self._stop_margin]
            s, size = e, 2 * size
        # every ray stopped before p.size (or p.size = n): no suffix minimum beyond it is <= its best hit
        tests = np.maximum(np.searchsorted(p.suffix_min[:p.size], best_t, side="right"), best_k + 1).astype(np.int64)
        return Hits(best_t, best_i, tests, np.zeros(m, np.int64))

    def _intersect_numba(self, rays: Rays) -> Hits:
        """The walk compiled (core/jit/provocative.py): the same answers and N_I as :meth:`_intersect`
        (its margin makes the stop point's granularity irrelevant).  With sort=lazy the kernel walks the
        order's prefix (cut to whole kernel blocks); the rays it does not stop within it (best hit not
        below the next start less the margin) walk again on a prefix LAZY_GROWTH times longer: a walk
        is a function of the ray alone, so a ray stopped within a prefix has the full order's answer."""
        m, n, dt = len(rays), self.scene.n, self.dtype
        t, i, k, tests = np.empty(m), np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64)
        o, d = rays.origins.astype(dt, copy=False), rays.directions.astype(dt, copy=False)
        # one kernel signature for both dtypes: the exact test's arrays in float64, or in float32 beside
        # empty float64 ones (and the other way round)
        single = dt == np.float32
        e64, e32 = np.empty((0, 3)), np.empty((0, 3), np.float32)
        exact = (e64, e64, o, d) if single else (o, d, e32, e32)
        own = rays.origin_sphere.astype(np.int64, copy=False)
        jit, todo, p = self._kernels(), np.arange(m), self._prefix
        while todo.size:
            size = n if p.size == n else p.size - p.size % jit.BLOCK
            axes = self._axes(p)
            if todo.size < m:
                sub = [a[todo] if len(a) else a for a in (*exact, rays.directions, own)]
            else:
                sub = [*exact, rays.directions, own]
            c, r = p.centres[:size].astype(dt, copy=False), p.radii[:size].astype(dt, copy=False)
            spheres = (e64, np.empty(0), c, r) if single else (c, r, e32, np.empty(0, np.float32))
            tt, ii, kk, nn = (np.empty(todo.size), np.empty(todo.size, np.int64), np.empty(todo.size, np.int64),
                              np.empty(todo.size, np.int64))
            jit_runtime.parallel_for(
                jit.intersect, todo.size, sub[0], sub[1], sub[4], spheres[0], spheres[1], sub[2], sub[3], spheres[2],
                spheres[3], single, *(a[:size] for a in axes), p.w[:size], p.b_min[:size],
                float(self._filter_margin), p.order[:size], sub[5], p.suffix_min[:size + 1], self._stop_margin,
                tt, ii, kk, nn, grain=GRAIN)
            t[todo], i[todo], k[todo], tests[todo] = tt, ii, kk, nn
            if size == n:
                break
            todo = todo[~(tt < p.suffix_min[size] - self._stop_margin)]
            if todo.size:
                p = self._extend(LAZY_GROWTH * p.size)
        return Hits(t, i, tests, np.zeros(m, np.int64))

    def _axes(self, p: "_Prefix") -> tuple:
        """The prefix's shifted centres as one array per axis (the compiled filter runs SIMD over them),
        made once per prefix, not per batch."""
        if p.axes is None:
            p.axes = tuple(np.ascontiguousarray(p.shifted.T))
        return p.axes

    def trace(self, origin, direction, origin_sphere: int = -1) -> Trace:
        """The test order: region k is the k-th sphere tested (``order[k]``, k < N_I), with its hit
        distance as the kernel computed it in :meth:`_intersect` on the one-ray block (inf: the
        conservative filter or the kernel found no hit; the origin sphere, counted by N_I, is never
        put to the kernel)."""
        rays = self._trace_ray(origin, direction, origin_sphere)
        calls: list = []
        h = self._intersect(rays, record=calls)
        K = int(h.tests[0])
        dist = np.full(K, np.inf)
        for k, t in calls:  # every position < K was in a chunk the ray took part in (rule above)
            first = k < K
            dist[k[first]] = t[first]
        spheres = self._prefix.order[:K].astype(np.int64)  # arrays, not lists: a miss at n = 10^5 tests every sphere
        return Trace("order", spheres, spheres[:, None], int(h.index[0]), float(h.t[0]), int(h.steps[0]),
                     hit_t=dist[:, None])
