"""The naive algorithm: every ray tested against every sphere (section 1; O(n) per ray).

The brute force every accelerated algorithm is checked against.  Spheres are taken in chunks so the
(rays x spheres) working set stays bounded at any n; a dense conservative filter
(:func:`kernel.candidate_pairs`) leaves only possible hits for the exact kernel.  N_I counts every
sphere a ray is tested against: n, or n - 1 for a ray leaving a sphere (that one is excluded).
"""
from __future__ import annotations

import numpy as np

from ..accelerator import Accelerator, Hits, Option, Trace, positive_int, register
from ..geometry.kernel import candidate_pairs, filter_coordinates, nearest, pair_hits
from ..jit import runtime as jit_runtime
from ..model.rays import Rays


@register
class Naive(Accelerator):
    name = "naive"
    BACKENDS = ("numpy", "numba")
    OPTIONS = {"chunk": Option(1024, positive_int(), "spheres per chunk of the brute force")}

    @classmethod
    def estimate_memory_bytes(cls, scene, options) -> int:
        return 64 * scene.n  # the centres relative to the scene's centre (24 n) and their temporaries

    def _build(self) -> None:
        # the filter works on coordinates relative to the scene's centre (smaller rounding margin)
        self._ref = self.scene.centre if self.scene.n else np.zeros(3)
        self._shifted = filter_coordinates(self.scene.centres, self._ref, self.dtype)

    def _structure_arrays(self):
        return [self._shifted]

    def _intersect(self, rays: Rays) -> Hits:
        m, n = len(rays), self.scene.n
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        o_shift = filter_coordinates(rays.origins, self._ref, self.dtype)
        chunk = int(self.options["chunk"])
        sc, sr = self.scene.centres, self.scene.radii
        for s in range(0, n, chunk):
            e = min(s + chunk, n)
            ri, si = candidate_pairs(o_shift, rays.directions, self._shifted[s:e], sr[s:e], self.dtype)
            si = si + s
            own = si == rays.origin_sphere[ri]
            if own.any():
                ri, si = ri[~own], si[~own]
            t = pair_hits(rays.origins[ri], rays.directions[ri], sc[si], sr[si], self.dtype)
            nearest(ri, t, si, best_t, best_i)
        tests = np.full(m, n, np.int64) - (rays.origin_sphere >= 0)
        return Hits(best_t, best_i, tests, np.zeros(m, np.int64))

    def _intersect_numba(self, rays: Rays) -> Hits:
        m, n, dt = len(rays), self.scene.n, self.dtype
        t, i = np.empty(m), np.empty(m, np.int64)
        k = self._kernels()
        grain = max(k.RAYS, (1 << 16) // max(n, 1) // k.RAYS * k.RAYS)  # about 2^16 tests a chunk
        jit_runtime.parallel_for(k.intersect, m, rays.origins.astype(dt, copy=False),
                                 rays.directions.astype(dt, copy=False), self.scene.centres.astype(dt, copy=False),
                                 self.scene.radii.astype(dt, copy=False), rays.origin_sphere.astype(np.int64, copy=False),
                                 t, i, grain=grain)
        tests = np.full(m, n, np.int64) - (rays.origin_sphere >= 0)
        return Hits(t, i, tests, np.zeros(m, np.int64))

    def trace(self, origin, direction, origin_sphere: int = -1) -> Trace:
        """One region, the whole scene: every sphere tested in index order (the origin sphere left
        out), the answer from :meth:`_intersect` on the one-ray block."""
        rays = self._trace_ray(origin, direction, origin_sphere)
        h = self._intersect(rays)
        tested = np.delete(np.arange(self.scene.n), origin_sphere) if origin_sphere >= 0 else np.arange(self.scene.n)
        return Trace("scene", ["scene"], [tested], int(h.index[0]), float(h.t[0]), int(h.steps[0]))
