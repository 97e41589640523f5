"""Theory evaluations (issue 6's figure: each under 10 ms) and the grid prediction against the core grid."""
from __future__ import annotations

import math
import time

import numpy as np

from raycomplex_addon.core import build, make_rays, poisson_scene, rho_from_c
from raycomplex_addon.core import theory
from raycomplex_addon.core.model.rays import unit_vectors
from raycomplex_addon.core.measure.stats import mean_ci


def _per_call(fn, repeat):
    fn()  # warm up (imports, first scipy call)
    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - start) / repeat)
    return best


def evaluations(args):
    """Seconds per evaluation of each theory function at c = 50 % (best of 3; target < 10 ms)."""
    rho = rho_from_c(50.0)
    a = 1.5 * rho ** (-1 / 3)
    mix = ([0.6, 1.2], [0.6, 0.4])
    rho_mix = rho_from_c(50.0, *mix)
    calls = {
        "provocative closed form": lambda: theory.provocative_expected_tests(rho),
        "provocative eq.11 quad": lambda: theory.provocative_expected_tests_integral(rho, tol=1e-10),
        "eq.18 bounds": lambda: theory.eq18_bounds(rho),
        "eqs.16/17 printed (quad)": lambda: theory.eq16_17_printed(rho),
        "grid exact mailbox": lambda: theory.grid_expected_tests(rho, 1.0, a, "exact", True),
        "grid weak no-mailbox": lambda: theory.grid_expected_tests(rho, 1.0, a, "weak", False),
        "voronoi": lambda: theory.voronoi_expected_tests(rho),
        "mixed radii (2)": lambda: theory.mixed_expected_tests(rho_mix, *mix),
    }
    out = []
    for name, fn in calls.items():
        sec = _per_call(fn, 3 if "mixed" in name else 20)
        out.append({"case": "theory-evaluations", "algorithm": "theory", "n": 0, "c": 50.0, "rays": 0,
                    "rays_per_s": math.nan, "tests_per_s": math.nan, "build_s": 0.0, "memory_bytes": 0,
                    "seconds": sec, "under_10ms": sec < 0.01, "note": f"{name}: {sec * 1e3:.2f} ms"})
    return out


def grid_theory(args):
    """Core grid N_I against the Poisson prediction at c = 50 %, a = 1 and 2 rho^(-1/3), all four
    variants; means over independent scenes (origins 8 mean free paths inside the walls)."""
    c, r = 50.0, 1.0
    rho = rho_from_c(c)
    mfp = 1 / (rho * math.pi)
    scenes, m = (4, 5000) if args.quick else (16, 20000)
    out = []
    for f in (1.0, 2.0):
        a = f * rho ** (-1 / 3)
        cells = int(math.ceil((16 * mfp + 30 + 2 * r) / a))
        S = cells * a - 2 * r
        n = int(round(rho * S**3))
        got, start = {}, time.perf_counter()
        for seed in range(scenes):
            scene = poisson_scene(n=n, rho=rho, count="poisson", seed=100 + seed)
            rng = np.random.default_rng(seed)
            rays = make_rays(8 * mfp + (S - 16 * mfp) * rng.random((m, 3)), unit_vectors(rng.random((m, 2))))
            for ct in ("exact", "weak"):
                for mb in (True, False):
                    acc = build("grid", scene, resolution="explicit", cells=cells, cell_test=ct, mailbox=mb)
                    got.setdefault((ct, mb), []).append((acc.intersect(rays).tests.mean(), acc.build_s, acc.memory_bytes))
        sec = time.perf_counter() - start
        for (ct, mb), vals in got.items():
            mean, ci = mean_ci(np.array([v[0] for v in vals]))
            pred = theory.grid_expected_tests(rho, r, a, ct, mb)
            out.append({"case": "grid-theory", "algorithm": "grid", "n": n, "c": c, "rays": scenes * m, "a": a,
                        "cell_test": ct, "mailbox": mb, "N_I_mean": mean, "N_I_ci95": ci, "predicted": pred["N_I"],
                        "prediction_exact": pred["exact"], "rel_error": pred["N_I"] / mean - 1,
                        "rays_per_s": 4 * scenes * m / sec, "tests_per_s": math.nan, "build_s": float(np.mean([v[1] for v in vals])),
                        "memory_bytes": int(np.mean([v[2] for v in vals])),
                        "note": f"a={a:.2f} {ct} mailbox={mb}: {mean:.2f} +- {ci:.2f}, predicted {pred['N_I']:.2f}"})
    return out


CASES = {"theory-evaluations": evaluations, "grid-theory": grid_theory}
