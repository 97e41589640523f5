"""The provocative algorithm (section 5.1): spheres sorted once by centre distance from a fixed eye.

Preprocessing sorts the spheres by |c - eye| (O(n log n)); a ray from the eye tests them in that
order and stops before sphere k when every sphere not yet tested starts beyond its best hit,
min_{j >= k} (|c_j - eye| - r_j) > t_best: the rule eqs. 9 and 10 count (the paper's "stop at the
first intersection found" taken literally returns non-nearest spheres).

Invariants: answers equal the brute force's (ties tested: lowest index wins); N_I is the count of the
one-ray-at-a-time algorithm, K* = searchsorted(s, t*, "right") over the suffix minima s, or p + 1 for
the hit at order position p if more (rounding can put t* a hair below s_p: a ray aimed at a centre),
although the spheres are tested in doubling chunks (extra kernel calls are not counted).  Only rays from the eye
are accepted.  Lengths in the scene's unit.  Why the rule, and the proof of the vectorised count:
docs/algorithms/provocative.md.
"""
from __future__ import annotations

import functools

import numpy as np

from .._validate import as_finite_array
from ..accelerator import Accelerator, Hits, Option, Trace, parse_point, positive_int, register
from ..geometry.kernel import candidate_pairs_from_eye, eye_filter_terms, filter_coordinates, nearest, pair_hits
from ..model.rays import Rays


@register
class Provocative(Accelerator):
    name = "provocative"
    OPTIONS = {
        "eye": Option(None, parse_point, "the fixed eye x,y,z (default: the centre of the scene's cube)"),
        "first_chunk": Option(16, positive_int(), "spheres in the first chunk; chunks double after it"),
    }
    COMMON = {**Accelerator.COMMON, "block": Option(8192, positive_int(), "rays per block")}
    DEFAULT_ORIGINS = "eye"
    ORIGINS = ("eye",)  # rays from its eye only (section 5.1)
    NEEDS_EYE = True
    BACKENDS = ("numpy", "numba")

    @classmethod
    def estimate_memory_bytes(cls, scene, options) -> int:
        # order, distances, suffix minimum, radii (8 n each), centres and their shift (24 n each),
        # the filter's two terms (8 n each), and the build's temporaries
        return 128 * scene.n + 8

    def _build(self) -> None:
        sc = self.scene
        eye = self.options["eye"]
        self.eye = sc.centre.astype(float) if eye is None else as_finite_array(eye, "eye", shape=(3,))
        self.options["eye"] = self.eye.tolist()
        dist = np.sqrt(np.sum((sc.centres - self.eye) ** 2, axis=1))
        self.order = np.argsort(dist, kind="stable").astype(np.int64)  # ties: lower index first
        self.dist = dist[self.order]
        # suffix minimum of |c - eye| - r along the order (s_n = +inf: nothing left)
        start = self.dist - sc.radii[self.order]
        self.suffix_min = np.append(np.minimum.accumulate(start[::-1])[::-1], np.inf)
        self._centres = sc.centres[self.order]
        self._radii = sc.radii[self.order]
        self._shifted = filter_coordinates(self._centres, self.eye, self.dtype)  # as the kernel sees them
        self._terms = eye_filter_terms(self._shifted, self._radii, self.dtype)
        # the kernel's t may fall below the exact |c - eye| - r by its rounding (float32: eps32 of
        # the scene's scale): rays go on while the next start is within this margin of their best hit
        scale = float(np.max(dist, initial=0.0) + np.max(sc.radii, initial=0.0) + np.max(np.abs(self.eye)))
        self._stop_margin = 64.0 * float(np.finfo(self.dtype).eps) * (1.0 + scale)

    def _structure_arrays(self):
        return [self.order, self.dist, self.suffix_min, self._centres, self._radii, self._shifted, *self._terms[:2]]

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
        while s < n and active.size:
            e = min(s + size, n)
            d = rays.directions[active]
            w, b_min, margin = self._terms
            ri, k = candidate_pairs_from_eye(d, self._shifted[s:e], (w[s:e], b_min[s:e], margin))
            k = k + s
            sphere = self.order[k]
            ray = active[ri]
            own = sphere == rays.origin_sphere[ray]
            if own.any():
                ray, k, sphere = ray[~own], k[~own], sphere[~own]
            t = pair_hits(rays.origins[ray], rays.directions[ray], self._centres[k], self._radii[k], self.dtype)
            if record is not None:
                record.append((k, t))
            nearest(ray, t, sphere, best_t, best_i)
            won = (best_i[ray] == sphere) & (best_t[ray] == t)
            best_k[ray[won]] = k[won]
            active = active[best_t[active] >= self.suffix_min[e] - self._stop_margin]
            s, size = e, 2 * size
        tests = np.maximum(np.searchsorted(self.suffix_min[:n], best_t, side="right"), best_k + 1).astype(np.int64)
        return Hits(best_t, best_i, tests, np.zeros(m, np.int64))

    @functools.cached_property
    def _axes(self) -> np.ndarray:
        """The shifted centres as one array per axis (the compiled filter runs SIMD over them), made on
        the first numba batch, not per batch."""
        return np.ascontiguousarray(self._shifted.T)

    def _intersect_numba(self, rays: Rays) -> Hits:
        """The walk compiled (core/jit/provocative.py): the same answers and N_I as :meth:`_intersect`
        (its margin makes the stop point's granularity irrelevant)."""
        m, n, dt = len(rays), self.scene.n, self.dtype
        t, i, k, tests = np.empty(m), np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64)
        w, b_min, margin = self._terms
        cx, cy, cz = self._axes
        self._kernels().intersect(
            rays.origins.astype(dt, copy=False), rays.directions.astype(dt, copy=False), rays.directions, self._centres.astype(dt, copy=False),
            self._radii.astype(dt, copy=False), cx, cy, cz, w, b_min, float(margin), self.order,
            rays.origin_sphere.astype(np.int64, copy=False), self.suffix_min, self._stop_margin, t, i, k, tests)
        return Hits(t, i, tests, np.zeros(m, np.int64))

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
        spheres = self.order[:K].astype(np.int64)  # arrays, not lists: a miss at n = 10^5 tests every sphere
        return Trace("order", spheres, spheres[:, None], int(h.index[0]), float(h.t[0]), int(h.steps[0]),
                     hit_t=dist[:, None])
