"""The unbounded Poisson scene (issue 14): ms per ray of each algorithm on the field, NumPy draws against
the compiled ones (core/jit/unbounded.py) on the same rays in the same run; the answers must agree."""
from __future__ import annotations

import time

import numpy as np

from raycomplex_addon.core.measure.unbounded import FieldStructure
from raycomplex_addon.core.model.unbounded import PoissonField, unbounded_rays


def per_ray(args):
    """provocative, naive and grid from free eyes at c = 5, 1, 0.5 %: ms per ray on each backend and
    the ratio numpy / numba (one warm-up ray first: compile and imports are not timed)."""
    sizes = {5.0: 100, 1.0: 20, 0.5: 8} if args.quick else {5.0: 1000, 1.0: 200, 0.5: 60}
    out = []
    for c, m in sizes.items():
        field = PoissonField.from_c(c, seed=1)
        rays = unbounded_rays(field, m + 1, seed=2)
        for alg in ("provocative", "naive", "grid"):
            got = {}
            for backend in ("numpy", "numba"):
                acc = FieldStructure(alg, field, {"backend": backend})
                acc.intersect(rays[m:])
                start = time.perf_counter()
                hits = acc.intersect(rays[:m])
                got[backend] = (time.perf_counter() - start, hits)
            (s_np, h_np), (s_nb, h_nb) = got["numpy"], got["numba"]
            same = all(np.array_equal(getattr(h_np, k), getattr(h_nb, k)) for k in ("index", "tests", "steps")) and \
                np.array_equal(h_np.t.view(np.int64), h_nb.t.view(np.int64))
            out.append({"case": "unbounded-per-ray", "algorithm": alg, "n": 0, "c": c, "rays": m,
                        "rays_per_s": m / s_nb, "tests_per_s": float(h_nb.tests.sum()) / s_nb, "build_s": 0.0,
                        "memory_bytes": acc.memory_bytes, "numpy_ms": 1e3 * s_np / m, "numba_ms": 1e3 * s_nb / m,
                        "speedup": s_np / s_nb, "same_answers": "yes" if same else "NO",
                        "note": f"{1e3 * s_np / m:.3g} ms numpy, {1e3 * s_nb / m:.3g} ms numba per ray "
                                f"({s_np / s_nb:.1f}x); N_I {h_nb.tests.mean():.4g}; same answers {same}"})
    return out


CASES = {"unbounded-per-ray": per_ray}
COLUMNS = {"unbounded-per-ray": [("algorithm", "algorithm", "s"), ("c", "c [%]", ".3g"), ("rays", "rays", "d"),
                                 ("numpy_ms", "numpy ms/ray", ".3g"), ("numba_ms", "numba ms/ray", ".3g"),
                                 ("speedup", "numpy / numba", ".1f"), ("same_answers", "same answers", "s")]}
