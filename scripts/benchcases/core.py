"""Cases of the foundation: the naive brute force, the provocative algorithm, and the provocative
algorithm against the exact Poisson-model value (issue 2's figures)."""
from __future__ import annotations

import math
import time

import numpy as np

from raycomplex_addon.core import build, mean_free_path, poisson_scene, random_rays, rho_from_c
from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.measure.stats import mean_ci
from raycomplex_addon.core.theory import eq18_bounds, provocative_expected_tests


def timed(acc, rays):
    start = time.perf_counter()
    hits = acc.intersect(rays)
    return hits, time.perf_counter() - start


def record(acc, scene, rays, hits, seconds, **extra):
    ni, ci = mean_ci(hits.tests)
    return {"algorithm": acc.name, "n": scene.n, "c": scene.model.get("c"), "rays": len(rays), "origins": rays.model,
            "rays_per_s": len(rays) / seconds, "tests_per_s": float(hits.tests.sum()) / seconds, "N_I_mean": ni,
            "N_I_ci95": ci, "hit_rate": float(np.mean(hits.index >= 0)), "build_s": acc.build_s,
            "memory_bytes": acc.memory_bytes, "query_s": seconds, "options": acc.options, **extra}


def naive(args):
    """Naive brute force, float64 and float32: ray-sphere tests per second (target >= 5e7, float64)."""
    n, m = (20000, 4000) if args.quick else (100000, 20000)
    scene = poisson_scene(n=n, c=5.0, seed=1)
    rays = random_rays(scene, m, "volume", seed=1)
    out = []
    for dtype in ("float64", "float32"):
        acc = build("naive", scene, dtype=dtype)
        hits, sec = timed(acc, rays)
        out.append(record(acc, scene, rays, hits, sec, note=dtype))
    return out


def provocative(args):
    """Provocative from an eye at the cube's centre (free), c = 50 %, n = 100,000, numpy beside numba
    (target: numba >= 2e6 rays/s, and its tests/s >= a third of the compiled naive kernel's, measured
    in the same scene and run); ``first_call_s``: the first one-ray call (compile or cache load)."""
    m = 100000 if args.quick else 1000000
    scene = poisson_scene(n=100000, c=50.0, seed=1)
    scene = scene.without_spheres_containing(scene.centre)
    rays = random_rays(scene, m, "eye", seed=1)
    out, naive_tps = [], None
    if runtime.available():  # the limit: the compiled brute force's tests per second on this scene
        acc = build("naive", scene, backend="numba")
        acc.intersect(rays[:1])
        hits, sec = timed(acc, rays[:2000])
        naive_tps = float(hits.tests.sum()) / sec
        out.append(record(acc, scene, rays[:2000], hits, sec, backend="numba", note="numba; the limit for the ratio"))
    for backend in ("numpy", "numba") if runtime.available() else ("numpy",):
        for dtype in ("float64", "float32"):
            acc = build("provocative", scene, backend=backend, dtype=dtype)
            start = time.perf_counter()
            acc.intersect(rays[:1])
            first = time.perf_counter() - start
            hits, sec = timed(acc, rays)
            rec = record(acc, scene, rays, hits, sec, backend=backend, first_call_s=first)
            ratio = f"; tests/s {rec['tests_per_s'] / naive_tps:.2f}x compiled naive" if naive_tps else ""
            rec["note"] = f"{backend} {dtype}, eye in free space{ratio}"
            out.append(rec)
    return out


def provocative_theory(args):
    """Provocative N_I over independent scenes against the exact Poisson value 8/a^2 + 8/a + 4.

    Scenes: Poisson count, the eye at the centre of a cube of side 24 mean free paths, conditioned
    free; a ray leaves before its first hit with probability below exp(-12) and the truncation bias
    of E[N_I] is below 0.3 %.  The interval is over scenes (one mean per scene, Student t): the
    spheres near the eye shift a whole scene's mean, so rays of one scene are not independent
    draws of the model, and many small samples of scenes beat one big sample of rays."""
    out = []
    # (scenes, rays per scene): at high occupancy the scene-to-scene spread dominates, so many small
    # scenes; at low occupancy scenes are large (24 mean free paths) and rays costly
    plan = {5.0: (100, 2000), 10.0: (200, 1000), 50.0: (2000, 100)}
    for c, (scenes, m) in plan.items():
        if args.quick:
            scenes = max(10, scenes // 10)
        rho = rho_from_c(c)
        n = int(round(rho * (24.0 * mean_free_path(rho)) ** 3))
        means, start = [], time.perf_counter()
        for seed in range(scenes):
            scene = poisson_scene(n=n, c=c, count="poisson", seed=1000 + seed)
            scene = scene.without_spheres_containing(scene.centre)
            rays = random_rays(scene, m, "eye", seed=seed)
            hits = build("provocative", scene).intersect(rays)
            means.append(hits.tests.mean())
        mean, ci = mean_ci(np.array(means))
        exact = provocative_expected_tests(scene.rho)
        lo, hi = eq18_bounds(scene.rho)
        out.append({"algorithm": "provocative", "n": n, "c": c, "rays": scenes * m, "scenes": scenes,
                    "N_I_mean": mean, "N_I_ci95": ci, "exact": exact, "eq18_lower": lo, "eq18_upper": hi,
                    "agrees": bool(abs(mean - exact) <= ci), "rays_per_s": scenes * m / (time.perf_counter() - start),
                    "note": f"exact {exact:.1f}; ours {mean:.1f} +- {ci:.1f}; {'agrees' if abs(mean - exact) <= ci else 'DISAGREES'}"})
    return out


CASES = {"naive": naive, "provocative": provocative, "provocative-theory": provocative_theory}
