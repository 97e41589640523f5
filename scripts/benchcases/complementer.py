"""Issue 6's worst-case figures: the 2D complementer plane's query time against log n (at most 2.5x
from n = 16 to n = 256, queries vectorised over a batch), its storage exponent and the largest n in
8 GB; the 3D diagram count."""
from __future__ import annotations

import time

import numpy as np

from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.worstcase.complementer3d import count_3d, random_disjoint_spheres
from raycomplex_addon.core.worstcase.flatland import ComplementerPlane
from raycomplex_addon.core.worstcase.flatscene import brute_force, flat_rays
from raycomplex_addon.core.worstcase.report import GB8, fit_exponent, largest_n_within
from raycomplex_addon.core.worstcase.scenes2d import random_discs, random_flat_rays


def _record(cp, scene, m, sec, **extra):
    st = cp.storage()
    return {"case": "complementer", "algorithm": "complementer plane 2D", "n": scene.n, "c": scene.model.get("c"),
            "rays": m, "rays_per_s": m / sec, "tests_per_s": float("nan"), "build_s": cp.build_s,
            "memory_bytes": cp.memory_bytes, "query_us": 1e6 * sec / m, "backend": cp.backend, **st, **extra}


def build_time(args):
    """Build seconds of the 2D structure at n = 64, 128, 256 (random discs, c = 10 %), the incremental
    numba build beside the full per-diagram sort (numpy), in one run; the arrays of the two are
    compared (target: n = 256 in under 60 s).  The numba build runs first on a 4-disc scene, so
    kernel loading (or compiling) is not in the figures."""
    ns = (64, 128) if args.quick else (64, 128, 256)
    out = []
    if runtime.available():
        start = time.perf_counter()
        ComplementerPlane(random_discs(4, 10.0, seed=4), backend="numba")
        first = time.perf_counter() - start
    for n in ns:
        scene = random_discs(n, 10.0, seed=n)
        built = {}
        for backend in ("numba", "numpy") if runtime.available() else ("numpy",):
            cp = ComplementerPlane(scene, backend=backend)
            built[backend] = cp
            rec = _record(cp, scene, 1, 1.0, swaps=cp.swaps, note=f"{backend} build")
            if backend == "numba":
                rec["first_call_s"] = first
                rec["note"] += f"; {cp.swaps} swaps over {cp.E} events"
            out.append(rec)
        if len(built) == 2:
            a, b = (built[k].arrays() for k in ("numpy", "numba"))
            same = all(a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]) for k in a)
            out[-1]["note"] += f"; x{out[-1]['build_s'] / out[-2]['build_s']:.0f} the numba build; arrays {'equal' if same else 'DIFFER'}"
        del built
    return out


def query_log(args):
    """Time per query at n = 16 ... 256 (random discs, c = 10 %, 1e5 rays, best of 3), checked
    against the brute force; the ratio n = 256 / n = 16 (target <= 2.5)."""
    ns = (16, 64, 128) if args.quick else (16, 32, 64, 128, 256)
    m = 20000 if args.quick else 100000
    out = []
    for n in ns:
        scene = random_discs(n, 10.0, seed=n)
        cp = ComplementerPlane(scene)
        o, d = random_flat_rays(scene, m, seed=1)
        rays = flat_rays(o, d)
        best = np.inf
        for _ in range(3):
            start = time.perf_counter()
            _, idx, depth = cp.query(rays)
            best = min(best, time.perf_counter() - start)
        ok = bool(np.array_equal(idx, brute_force(scene, rays)[1]))
        out.append(_record(cp, scene, m, best, depth_mean=float(depth.mean()), agrees=ok))
        del cp
    ratio = out[-1]["query_us"] / out[0]["query_us"]
    for rec in out:
        rec["note"] = f"query x{ratio:.2f} from n={out[0]['n']} to n={out[-1]['n']} (target <= 2.5)"
    return out


def storage(args):
    """Storage [B], territories and list entries against n; fitted exponents; largest n in 8 GB."""
    ns = (16, 32, 64) if args.quick else (16, 32, 64, 128, 256)
    out = []
    for n in ns:
        scene = random_discs(n, 10.0, seed=n)
        cp = ComplementerPlane(scene)
        out.append(_record(cp, scene, 1, 1.0))
        del cp
    b, A = fit_exponent([r["n"] for r in out], [r["memory_bytes"] for r in out])
    bt = fit_exponent([r["n"] for r in out], [r["territories"] for r in out])[0]
    be = fit_exponent([r["n"] for r in out], [r["list_entries"] for r in out])[0]
    bb = fit_exponent([r["n"] for r in out], [r["build_s"] for r in out])[0]
    n8 = largest_n_within(GB8, b, A)
    for rec in out:
        rec.update(storage_exponent=b, territories_exponent=bt, entries_exponent=be, build_exponent=bb, largest_n_8GB=n8,
                   note=f"bytes ~ n^{b:.2f} (territories n^{bt:.2f}, entries n^{be:.2f}, build n^{bb:.2f}); 8 GB at n ~ {n8:.0f}")
    return out


def count3d(args):
    """3D: projection diagrams (Euler) and estimated storage items for random disjoint spheres."""
    ns = (4, 8, 12) if args.quick else (4, 8, 12, 16, 24, 32)
    out = []
    for n in ns:
        start = time.perf_counter()
        res = count_3d(random_disjoint_spheres(n, 5.0, seed=n), 1.0, directions=30, samples=0)
        sec = time.perf_counter() - start
        out.append({"case": "complementer-3d", "algorithm": "complementer plane 3D (count)", "n": n, "c": 5.0, "rays": 0,
                    "rays_per_s": float("nan"), "tests_per_s": float("nan"), "build_s": sec,
                    "memory_bytes": int(8 * res["total_storage_items"]), **res})
    b = fit_exponent([r["n"] for r in out], [r["faces"] for r in out])[0]
    bs = fit_exponent([r["n"] for r in out], [r["total_storage_items"] for r in out])[0]
    for rec in out:
        rec["note"] = f"diagrams ~ n^{b:.2f}, storage items ~ n^{bs:.2f} (memory_bytes: 8 B per item, estimated)"
    return out


CASES = {"complementer-build": build_time, "complementer-query-log": query_log, "complementer-storage": storage, "complementer-3d": count3d}
