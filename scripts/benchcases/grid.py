"""Cases of the uniform grid (issue 3): throughput at n = 100,000 (the numba backend beside the NumPy
reference, issue 13), scaling in n, the paper's Table 3 rows, the worst cases of section 2 against the
Poisson scene, the kernels' cold compile and warm start (``grid-compile``), and the build on Table 3's
scenes, NumPy against compiled (``grid-build``)."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from raycomplex_addon.core import build, poisson_scene, random_rays
from raycomplex_addon.core.measure.stats import mean_ci
from raycomplex_addon.core.model.worst_case_scenes import WORST_CASES, worst_case_scene

# Table 3 (regular space partitioning, c = 5 %): measured N_I and memory [MB] of the paper
PAPER_C5 = {20000: (63.9, 1.6), 50000: (37.0, 4.3), 100000: (53.5, 8.2), 200000: (82.4, 15.9), 500000: (44.3, 42.3)}


def run(case, scene, rays, **options):
    acc = build("grid", scene, **options)
    if acc.backend == "numba":
        acc.intersect(rays[:1])  # compile (or load) the kernels outside the timing: grid-compile times that
    start = time.perf_counter()
    hits = acc.intersect(rays)
    sec = time.perf_counter() - start
    ni, ci = mean_ci(hits.tests)
    return {"case": case, "algorithm": "grid", "n": scene.n, "c": scene.model.get("c"), "rays": len(rays),
            "origins": rays.model, "rays_per_s": len(rays) / sec, "tests_per_s": float(hits.tests.sum()) / sec,
            "build_s": acc.build_s, "memory_bytes": acc.memory_bytes, "N_I_mean": ni, "N_I_ci95": ci,
            "steps_mean": float(hits.steps.mean()), "hit_rate": float(np.mean(hits.index >= 0)), "query_s": sec,
            "cells": acc.cells.tolist(), "entries": int(acc.lists.size), "options": dict(acc.options),
            "backend": acc.backend, "note": acc.backend}


def throughput(args):
    """n = 100,000, c = 5 %, 10^6 volume rays (targets: >= 1e6 rays/s, build < 1 s, memory <= 8.2 MB)."""
    m = 100000 if args.quick else 1000000
    scene = poisson_scene(n=100000, c=5.0, seed=1)
    rays = random_rays(scene, m, "volume", seed=1)
    out = []
    for opts in (dict(), dict(cell_test="weak", mailbox=False), dict(cell_test="weak", mailbox=True),
                 dict(resolution="proportional", k=1.0), dict(resolution="proportional", k=1.0, cell_test="weak")):
        pair = [run("grid", scene, rays, backend=b, **opts) for b in ("numpy", "numba")]
        same = all(x == y for x, y in zip((pair[0][k] for k in ("N_I_mean", "steps_mean", "hit_rate")),
                                          (pair[1][k] for k in ("N_I_mean", "steps_mean", "hit_rate"))))
        pair[1]["x_numpy"] = pair[1]["rays_per_s"] / pair[0]["rays_per_s"]
        pair[1]["note"] = f"numba, {pair[1]['x_numpy']:.2f}x numpy" + ("" if same else ", COUNTERS DIFFER")
        out.extend(pair)
    # the limit of issue 13: the compiled naive kernel's tests per second, the same scene and rays
    naive = build("naive", scene, backend="numba")
    naive.intersect(rays[:1])
    k = 100 if args.quick else 2000
    start = time.perf_counter()
    h = naive.intersect(rays[:k])
    sec = time.perf_counter() - start
    limit = float(h.tests.sum()) / sec
    out.append({"case": "grid", "algorithm": "naive", "n": scene.n, "c": 5.0, "rays": k, "rays_per_s": k / sec,
                "tests_per_s": limit, "N_I_mean": float(h.tests.mean()), "build_s": naive.build_s,
                "memory_bytes": naive.memory_bytes, "backend": "numba", "note": "numba: the tests/s limit"})
    for rec in out:
        if rec.get("backend") == "numba" and rec["algorithm"] == "grid":
            rec["x_naive_tests"] = rec["tests_per_s"] / limit
            rec["note"] += f", tests/s {rec['x_naive_tests']:.2f}x naive's"
    return out


COMPILE_SCRIPT = """
import time
start = time.perf_counter()
from raycomplex_addon.core import build, poisson_scene, random_rays
scene = poisson_scene(n=2000, c=5.0, seed=1)
rays = random_rays(scene, 1000, "volume", seed=1)
ready = time.perf_counter()
print(ready - start)
for dtype in ("float64", "float32"):
    times = []
    for _ in range(2):  # build and query (the build compiles too), then the same again: the work itself
        cpu, wall = time.process_time(), time.perf_counter()
        build("grid", scene, backend="numba", dtype=dtype).intersect(rays)
        times.append((time.process_time() - cpu, time.perf_counter() - wall))
    print(times[0][0] - times[1][0], times[0][1] - times[1][1])
"""


def compile_times(args):
    """Cold compile (an empty NUMBA_CACHE_DIR) and warm start (the same directory again) of the grid's
    kernels, float64 then float32: the first build and query's seconds less the second's, CPU and wall (a loaded
    machine stretches the wall time; the CPU time is the compile work), in fresh processes."""
    root = Path(__file__).resolve().parents[2]
    out = []
    with tempfile.TemporaryDirectory(prefix="raycomplex-numba-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache,
               "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        for phase in ("cold", "warm"):
            proc = subprocess.run([sys.executable, "-c", COMPILE_SCRIPT], capture_output=True, text=True, env=env, timeout=1200)
            if proc.returncode != 0:
                raise RuntimeError(f"grid-compile: {phase} run failed: {proc.stderr.strip().splitlines()[-1:]}")
            lines = [[float(x) for x in line.split()] for line in proc.stdout.split("\n") if line.strip()]
            for dtype, (cpu, wall) in zip(("float64", "float32"), lines[1:]):
                out.append({"case": "grid-compile", "algorithm": "grid", "n": 2000, "rays": 1000, "phase": phase,
                            "dtype": dtype, "compile_cpu_s": cpu, "compile_wall_s": wall, "import_s": lines[0][0],
                            "note": f"{phase} {dtype}: {cpu:.2f} CPU-s, {wall:.2f} s wall (first call less second)"})
    return out


def slope(x, y):
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def scaling(args):
    """n = 10^4 .. 10^6 at c = 5 %, proportional rule: build time and memory linear (log-log slope
    <= 1.15), mean N_I flat."""
    ns = [10000, 30000, 100000, 300000] if args.quick else [10000, 30000, 100000, 300000, 1000000]
    m = 20000 if args.quick else 100000
    out = []
    for n in ns:
        scene = poisson_scene(n=n, c=5.0, seed=2)
        rays = random_rays(scene, m, "volume", seed=2)
        builds = [build("grid", scene, resolution="proportional").build_s for _ in range(2)]
        rec = run("grid-scaling", scene, rays, resolution="proportional")
        rec["build_s"] = min(builds + [rec["build_s"]])  # best of three: the machine is shared
        out.append(rec)
    out.append({"case": "grid-scaling", "algorithm": "grid", "n": ns[-1], "n_values": ns, "c": 5.0, "rays": m, "rays_per_s": float("nan"),
                "tests_per_s": float("nan"), "build_s": float("nan"), "memory_bytes": float("nan"),
                "build_slope": slope(ns, [r["build_s"] for r in out]),
                "memory_slope": slope(ns, [r["memory_bytes"] for r in out]),
                "N_I_slope": slope(ns, [r["N_I_mean"] for r in out]),
                "N_I_means": [round(r["N_I_mean"], 2) for r in out], "note": "fitted log-log slopes"})
    return out


def paper(args):
    """Table 3, c = 5 %: pow2 cells and the weak criterion (the paper's grid), mailbox off and on,
    against the paper's measured N_I and memory."""
    ns = [20000, 50000, 100000] if args.quick else [20000, 50000, 100000, 200000]
    m = 20000 if args.quick else 100000
    out = []
    for n in ns:
        scene = poisson_scene(n=n, c=5.0, seed=3)
        for origins in ("volume", "outside"):
            rays = random_rays(scene, m, origins, seed=3)
            for mailbox in (False, True):
                rec = run("grid-paper", scene, rays, cell_test="weak", mailbox=mailbox)
                rec["paper_N_I"], rec["paper_memory_MB"] = PAPER_C5[n]
                out.append(rec)
    return out


def worst(args):
    """Section 2 / Table 2: N_I against n on the worst-case scenes (linear) and on Poisson (flat).

    Sizes stop at 4000: the worst cases also show Table 2's O(n^2) memory (each sphere meets a
    fixed fraction of the ~n cells; 75 MB for the packed scene at n = 4000)."""
    ns = [250, 1000, 4000] if args.quick else [250, 500, 1000, 2000, 4000]
    m = 1000 if args.quick else 2000
    out = []
    for case in (*WORST_CASES, "poisson"):
        recs = []
        for n in ns:
            if case == "poisson":
                scene = poisson_scene(n=n * 4, c=5.0, seed=4)  # 4x n: past the small-scene edge effects
            else:
                scene = worst_case_scene(case, n, seed=4)
            rays = random_rays(scene, m, "eye" if case == "embedded_cluster" else "volume", seed=4)
            rec = run("grid-worst", scene, rays, resolution="proportional")
            rec["scene"] = case
            recs.append(rec)
        sizes = [r["n"] for r in recs]
        for r in recs:
            r["N_I_slope"] = slope(sizes, [x["N_I_mean"] for x in recs])
        out.extend(recs)
    return out


def builds(args):
    """The build on Table 3's scenes (n = 20,000 to 500,000, c = 0.5 to 50 %, default options): CPU
    seconds of the NumPy build against the compiled one (backend numba), each with the kernel layout a
    numba query makes (``_kernel_structure``), one thread; the lists are checked equal."""
    ns = [20000, 100000] if args.quick else [20000, 50000, 100000, 200000, 500000]
    warm = build("grid", poisson_scene(n=400, c=10.0, seed=1), backend="numba")  # load the kernels first
    warm._kernel_structure
    out, total = [], {"numpy": 0.0, "numba": 0.0}
    for n in ns:
        for c in (0.5, 1.0, 5.0, 10.0, 50.0):
            scene = poisson_scene(n=n, c=c, seed=1)
            rec = {"case": "grid-build", "algorithm": "grid", "n": n, "c": c}
            accs = {}
            for backend in ("numpy", "numba"):
                cpu = time.process_time()
                acc = accs[backend] = build("grid", scene, backend=backend, workers=1)
                built = time.process_time() - cpu
                acc._kernel_structure
                layout = time.process_time() - cpu - built
                rec[f"{backend}_build_s"], rec[f"{backend}_layout_s"] = built, layout
                total[backend] += built + layout
            same = all(np.array_equal(getattr(accs["numpy"], k), getattr(accs["numba"], k)) for k in ("offsets", "lists", "entry"))
            rec.update(entries=int(accs["numba"].lists.size), memory_bytes=accs["numba"].memory_bytes,
                       x_numpy=(rec["numpy_build_s"] + rec["numpy_layout_s"]) / (rec["numba_build_s"] + rec["numba_layout_s"]),
                       note="same lists" if same else "LISTS DIFFER")
            out.append(rec)
    out.append({"case": "grid-build", "algorithm": "grid", "n": ns[-1], "c": float("nan"), "numpy_build_s": total["numpy"],
                "numba_build_s": total["numba"], "x_numpy": total["numpy"] / total["numba"],
                "note": "all scenes: build + layout CPU-s"})
    return out


CASES = {"grid": throughput, "grid-scaling": scaling, "grid-paper": paper, "grid-worst": worst, "grid-compile": compile_times,
         "grid-build": builds}
COLUMNS = {"grid-build": [("n", "n", "d"), ("c", "c [%]", ".3g"), ("entries", "entries", "d"),
                          ("numpy_build_s", "numpy build [CPU-s]", ".3g"), ("numpy_layout_s", "+ layout", ".3g"),
                          ("numba_build_s", "numba build [CPU-s]", ".3g"), ("numba_layout_s", "+ layout", ".3g"),
                          ("x_numpy", "x numpy", ".3g"), ("note", "note", "s")]}
