"""Cases of the Voronoi-diagram partitioning (issue 4): the figures at n = 50,000, c = 5 %, the
paper's Table 6 rows at c = 5 %, the worst cases of section 2 (Table 2: Q(n) = O(n)); issue 13: the
numba backend beside the NumPy one (``voronoi-backends``), the worst-case builds at n = 3,200 with
their peak memory (``voronoi-build``, one child process per build) and the kernels' cold compile
(``voronoi-compile``, an empty cache directory)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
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
    acc.intersect(rays[:64])  # compile (or load) the kernels outside the timed query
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
            "entries": info["entries"], "neighbours_mean": info["neighbours_mean"], "backend": acc.backend,
            "options": dict(acc.options)}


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


def backends(args):
    """n = 100,000, c = 5 %, 10^6 volume rays (--quick: 2 10^5), the numba backend beside the NumPy one
    in the same run (the NumPy walk on a tenth of the rays), with the build of each."""
    warm()
    m = 200000 if args.quick else 1000000
    scene = poisson_scene(n=100000, c=5.0, seed=1)
    rays = random_rays(scene, m, "volume", seed=1)
    out = []
    for backend, share in (("numba", 1), ("numpy", 10)):
        rec = run("voronoi-backends", scene, rays[: m // share], backend=backend)
        out.append(rec)
    return out


CHILD = """
import json, resource, sys, time
sys.path.insert(0, sys.argv[1])
from raycomplex_addon.core import build, random_rays
from raycomplex_addon.core.model.worst_case_scenes import worst_case_scene
case, n, backend, cell_test = sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
scene = worst_case_scene(case, n, seed=1)
import scipy.spatial
if backend == "numba":  # compile the kernels on a tiny scene first: the build timer times the build
    build("voronoi", worst_case_scene(case, 20, seed=1), backend=backend, cell_test=cell_test)
acc = build("voronoi", scene, backend=backend, cell_test=cell_test, max_memory="64G")
rays = random_rays(scene, 10000, "volume", seed=1)
start = time.perf_counter()
hits = acc.intersect(rays)
query = time.perf_counter() - start
print(json.dumps({"case": "voronoi-build", "algorithm": "voronoi", "scene": case, "n": n, "backend": backend,
                  "cell_test": cell_test, "build_s": acc.build_s, "memory_bytes": acc.memory_bytes,
                  "entries": acc.info()["entries"], "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "rays": len(rays), "rays_per_s": len(rays) / query, "N_I_mean": float(hits.tests.mean())}))
"""


def child_build(case, n, backend, cell_test="exact", env=None):
    """One worst-case build in a child process (its peak RSS is the build's), as a record."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    res = subprocess.run([sys.executable, "-c", CHILD, root, case, str(n), backend, cell_test], capture_output=True,
                         text=True, env=env, timeout=3600)
    if res.returncode:
        return {"case": "voronoi-build", "scene": case, "n": n, "backend": backend, "note": res.stderr.strip().splitlines()[-1]}
    return json.loads(res.stdout.strip().splitlines()[-1])


def worst_build(args):
    """The worst cases of the growth study (packed, common point) at n = 3,200 (--quick: 800): build
    seconds and peak RSS of the compiled, chunked list build (issue 13: under 2 GB)."""
    n = 800 if args.quick else 3200
    return [child_build(case, n, "numba") for case in ("packed", "common_point")]


def compile_times(args):
    """Cold compile of the Voronoi kernels (first build + query with an empty NUMBA_CACHE_DIR) and the
    warm start (the same in a fresh process with the cache filled), seconds, in child processes."""
    code = ("import sys, time; t = time.perf_counter(); sys.path.insert(0, sys.argv[1]); "
            "from raycomplex_addon.core import build, poisson_scene, random_rays; import scipy.spatial; "
            "s = poisson_scene(n=2000, c=5.0, seed=1); r = random_rays(s, 1000, 'volume', seed=1); "
            "[build('voronoi', s, backend=sys.argv[2], dtype=dt).intersect(r) for dt in ('float64', 'float32')]; "
            "print(time.perf_counter() - t)")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        times = {}
        for label, backend in (("cold", "numba"), ("warm", "numba"), ("numpy", "numpy")):
            res = subprocess.run([sys.executable, "-c", code, root, backend], capture_output=True, text=True, env=env, timeout=1200)
            times[label] = float(res.stdout.strip().splitlines()[-1]) if res.returncode == 0 else float("nan")
    out.append({"case": "voronoi-compile", "algorithm": "voronoi", "cold_s": times["cold"], "warm_s": times["warm"],
                "numpy_s": times["numpy"], "compile_s": times["cold"] - times["warm"],
                "warm_start_s": times["warm"] - times["numpy"],
                "note": "build + query of both dtypes, n = 2000, in a fresh process; compile = cold - warm, warm start = warm - numpy"})
    return out


CASES = {"voronoi": figures, "voronoi-paper": paper, "voronoi-worst": worst, "voronoi-backends": backends,
         "voronoi-build": worst_build, "voronoi-compile": compile_times}

COLUMNS = {
    "voronoi-backends": [("backend", "backend", "s"), ("n", "n", "d"), ("rays", "rays", "d"), ("rays_per_s", "rays/s", ".3g"),
                         ("tests_per_s", "tests/s", ".3g"), ("N_I_mean", "N_I", ".4g"), ("steps_mean", "steps", ".4g"),
                         ("build_s", "build [s]", ".3g"), ("memory_bytes", "memory [B]", "d")],
    "voronoi-build": [("scene", "scene", "s"), ("n", "n", "d"), ("backend", "backend", "s"), ("cell_test", "cell test", "s"),
                      ("build_s", "build [s]", ".3g"), ("peak_rss_MB", "peak RSS [MB]", ".0f"), ("entries", "entries", "d"),
                      ("memory_bytes", "memory [B]", "d"), ("rays_per_s", "rays/s", ".3g"), ("N_I_mean", "N_I", ".4g"),
                      ("note", "note", "s")],
    "voronoi-compile": [("cold_s", "cold [s]", ".3g"), ("warm_s", "warm [s]", ".3g"), ("numpy_s", "numpy [s]", ".3g"),
                        ("compile_s", "compile [s]", ".3g"), ("warm_start_s", "warm start [s]", ".3g"), ("note", "note", "s")],
}
