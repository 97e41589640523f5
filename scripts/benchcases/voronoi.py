"""Cases of the Voronoi-diagram partitioning (issue 4): the figures at n = 50,000, c = 5 %, the
paper's Table 6 rows at c = 5 %, and the worst cases of section 2 (Table 2: Q(n) = O(n))."""
from __future__ import annotations

import time

import numpy as np

from raycomplex_addon.core import build, poisson_scene, random_rays
from raycomplex_addon.core.measure.stats import mean_ci
from raycomplex_addon.core.model.worst_case_scenes import worst_case_scene

# Table 6 (Voronoi diagram, c = 5 %): the paper's measured N_I and memory [MB]
PAPER_C5 = {10000: (15.6, 7.5), 20000: (17.4, 15.0), 50000: (18.6, 37.6)}


def warm():
    """Import scipy.spatial once, so the first build does not time the import (1-3 s)."""
    import scipy.spatial  # noqa: F401


def run(case, scene, rays, **options):
    acc = build("voronoi", scene, **options)
    start = time.perf_counter()
    cpu = time.process_time()
    hits = acc.intersect(rays)
    sec, cpu = time.perf_counter() - start, time.process_time() - cpu
    ni, ci = mean_ci(hits.tests)
    info = acc.info()
    return {"case": case, "algorithm": "voronoi", "n": scene.n, "c": scene.model.get("c"), "rays": len(rays),
            "origins": rays.model, "rays_per_s": len(rays) / sec, "tests_per_s": float(hits.tests.sum()) / sec,
            "build_s": acc.build_s, "memory_bytes": acc.memory_bytes, "memory_MB": acc.memory_bytes / 1e6,
            "N_I_mean": ni, "N_I_ci95": ci, "steps_mean": float(hits.steps.mean()),
            "hit_rate": float(np.mean(hits.index >= 0)), "query_s": sec, "query_cpu_s": cpu,
            "entries": info["entries"], "neighbours_mean": info["neighbours_mean"], "options": dict(acc.options)}


def figures(args):
    """n = 50,000, c = 5 %, volume rays (targets: build < 5 s, >= 2.5e5 rays/s, memory <= 37.6 MB)."""
    warm()
    m = 200000 if args.quick else 1000000
    scene = poisson_scene(n=50000, c=5.0, seed=1)
    rays = random_rays(scene, m, "volume", seed=1)
    return [run("voronoi", scene, rays, **opts) for opts in
            (dict(), dict(cell_test="weak"), dict(cell_test="weak", mailbox=False))]


def paper(args):
    """Table 6, c = 5 %: the weak criterion without mailbox (the paper's counting) and the exact
    criterion with it, against the paper's N_I and memory."""
    warm()
    m = 20000 if args.quick else 200000
    out = []
    for n, (ni_paper, mb_paper) in PAPER_C5.items():
        scene = poisson_scene(n=n, c=5.0, seed=3)
        for origins in ("volume", "outside"):
            rays = random_rays(scene, m, origins, seed=3)
            for opts in (dict(cell_test="weak", mailbox=False), dict(cell_test="exact", mailbox=True)):
                rec = run("voronoi-paper", scene, rays, **opts)
                rec.update(paper_N_I=ni_paper, paper_MB=mb_paper)
                out.append(rec)
    return out


def worst(args):
    """Worst cases (packed centres, centres on a line) against n: N_I grows like n (Table 2)."""
    warm()
    ns = [100, 400, 1600] if args.quick else [100, 200, 400, 800, 1600]  # O(n^2) pairs: 1600 takes ~1 min
    m = 2000 if args.quick else 10000
    out = []
    for case in ("packed", "line"):
        for n in ns:
            scene = worst_case_scene(case, n, seed=1)
            rays = random_rays(scene, m, "volume", seed=1)
            rec = run("voronoi-worst", scene, rays, cell_test="exact")
            rec["scene"] = case
            out.append(rec)
    return out


CASES = {"voronoi": figures, "voronoi-paper": paper, "voronoi-worst": worst}
