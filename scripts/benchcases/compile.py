"""Issue 13's compile figures for every kernel group at once (``compile``): the cold compile (an empty
NUMBA_CACHE_DIR) and the warm start (the same directory again) of each group and dtype, in fresh
processes; and what a warm start adds to a command (``sweep.py -- measure``, numba against numpy).

Targets: cold compile of every kernel <= 30 s in total; a warm start adds <= 1 s to a command.
Each group's figure is the first build + query on a small scene less a second identical one (the
work itself), CPU and wall seconds (a loaded machine stretches the wall; CPU is the compile work).
Groups: every algorithm with kernels, the 2D complementer and the unbounded field's kernels (float32
there is a flag of the same kernels: its second row is about 0).  The totals: both dtypes, and float64
only (what a float64 sweep compiles; float32 kernels compile only when a cell asks for float32).
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
sys.path.insert(0, sys.argv[1])
backend, groups = sys.argv[2], sys.argv[3].split(",")
from raycomplex_addon.core import ALGORITHMS, build, poisson_scene, random_rays
t1 = time.perf_counter()
from raycomplex_addon.core.jit import runtime
if backend == "numba":
    runtime.numba_module()
t2 = time.perf_counter()
print(json.dumps({"what": "import", "core_s": t1 - t0, "numba_s": t2 - t1}), flush=True)
import scipy.spatial  # noqa: F401  (ray coherence and Voronoi builds: not compile work)
scene = poisson_scene(n=400, c=10.0, seed=1)
free = scene.without_spheres_containing(scene.centre)


def work(alg, dtype):
    cls = ALGORITHMS[alg]
    for origins in [o for o in ("volume", "eye", "surface") if o in cls.ORIGINS]:
        sc = free if origins == "eye" else scene
        opts = {"eye": tuple(sc.centre.tolist())} if cls.NEEDS_EYE and origins == "eye" else {}
        build(alg, sc, backend=backend, dtype=dtype, **opts).intersect(random_rays(sc, 256, origins, seed=1))


def complementer(dtype):
    from raycomplex_addon.core.worstcase.flatland import ComplementerPlane
    from raycomplex_addon.core.worstcase.scenes2d import random_discs, random_flat_rays
    ComplementerPlane(random_discs(16, 10.0, seed=4), backend=backend)


def unbounded(dtype):  # the field's draws and walks (core/jit/unbounded.py): first hits, grid, provocative
    from raycomplex_addon.core.measure import unbounded as ub
    from raycomplex_addon.core.model.unbounded import BlockCache, PoissonField, draws_on, unbounded_rays
    field = PoissonField.from_c(30.0, seed=2)
    rays = unbounded_rays(field, 200, origins="volume", seed=3)
    with draws_on(backend):
        ub.first_hits(field, BlockCache(field), rays, dtype)
        for cell_test, mailbox in (("exact", True), ("weak", False)):
            ub.grid(field, BlockCache(field), rays, a=ub.grid_width(field, 1.0), cell_test=cell_test, mailbox=mailbox,
                    dtype=dtype)
        ub.provocative(field, BlockCache(field), rays, dtype)


def rays(dtype):  # the ray draws (core/jit/rays.py: the 'outside' model's inside test); float64 only
    from raycomplex_addon.core.model.rays import ORIGIN_MODELS, draws_on
    with draws_on(backend):
        for model in ORIGIN_MODELS:
            random_rays(free if model == "eye" else scene, 256, model, seed=1)


SPECIAL = {"complementer": complementer, "unbounded": unbounded, "rays": rays}
for group in groups:
    for dtype in (("float64",) if group in ("complementer", "rays") else ("float64", "float32")):
        run = (lambda: SPECIAL[group](dtype)) if group in SPECIAL else (lambda: work(group, dtype))
        times = []
        for _ in range(2):
            cpu, wall = time.process_time(), time.perf_counter()
            run()
            times.append((time.process_time() - cpu, time.perf_counter() - wall))
        print(json.dumps({"what": "group", "group": group, "dtype": dtype, "first_cpu_s": times[0][0],
                          "first_wall_s": times[0][1], "again_cpu_s": times[1][0], "again_wall_s": times[1][1]}), flush=True)
print(json.dumps({"what": "total", "wall_s": time.perf_counter() - t0}), flush=True)
"""


def kernel_groups() -> list[str]:
    from raycomplex_addon.core import ALGORITHMS
    return sorted(a for a, cls in ALGORITHMS.items() if "numba" in cls.BACKENDS) + ["complementer", "unbounded", "rays"]


def _child(env, backend, groups):
    proc = subprocess.run([sys.executable, "-c", CHILD, str(ROOT), backend, ",".join(groups)], capture_output=True,
                          text=True, env=env, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"compile: {backend} child failed: {proc.stderr.strip().splitlines()[-1:]}")
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def _command(env, backend) -> tuple[float, float]:
    """(wall, CPU) seconds of ``sweep.py -- measure --algorithm grid --rays 1000`` (c = 10 %, n = 10,000)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "sweep.py"), "--", "measure", "--algorithm", "grid",
                           "--c", "10", "--n", "10000", "--rays", "1000", "--backend", backend], capture_output=True,
                          text=True, env=env, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"compile: measure --backend {backend} failed: {proc.stderr.strip().splitlines()[-1:]}")
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def compile_all(args):
    """Cold compile and warm start of every kernel group (both dtypes), fresh processes, an empty
    NUMBA_CACHE_DIR; then the warm start a command pays (measure, numba less numpy, best of 3)."""
    groups = kernel_groups()
    out = []
    with tempfile.TemporaryDirectory(prefix="raycomplex-numba-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache,
               "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        phases = {}
        for phase, backend in (("cold", "numba"), ("warm", "numba"), ("numpy", "numpy")):
            phases[phase] = _child(env, backend, groups)
        totals = {}
        for phase, recs in phases.items():
            imp = next(r for r in recs if r["what"] == "import")
            total = next(r for r in recs if r["what"] == "total")["wall_s"]
            totals[phase] = {"cpu": 0.0, "wall": 0.0, "cpu64": 0.0, "wall64": 0.0}
            for r in (r for r in recs if r["what"] == "group"):
                cpu, wall = r["first_cpu_s"] - r["again_cpu_s"], r["first_wall_s"] - r["again_wall_s"]
                totals[phase]["cpu"] += cpu
                totals[phase]["wall"] += wall
                if r["dtype"] == "float64":
                    totals[phase]["cpu64"] += cpu
                    totals[phase]["wall64"] += wall
                out.append({"case": "compile", "algorithm": r["group"], "dtype": r["dtype"], "phase": phase,
                            "compile_cpu_s": cpu, "compile_wall_s": wall, "again_wall_s": r["again_wall_s"],
                            "note": f"{phase}: first less second call"})
            out.append({"case": "compile", "algorithm": "all", "dtype": "float64", "phase": phase,
                        "compile_cpu_s": totals[phase]["cpu64"], "compile_wall_s": totals[phase]["wall64"],
                        "note": f"{phase}: every group, float64 only (what a float64 sweep compiles)"})
            out.append({"case": "compile", "algorithm": "all", "dtype": "both", "phase": phase,
                        "compile_cpu_s": totals[phase]["cpu"], "compile_wall_s": totals[phase]["wall"],
                        "import_numba_s": imp["numba_s"], "import_core_s": imp["core_s"], "process_wall_s": total,
                        "note": f"{phase}: every group; import numba {imp['numba_s']:.2f} s; process {total:.1f} s"})
        # what a warm start adds to one command: the cache is warm now
        runs = {b: [_command(env, b) for _ in range(3)] for b in ("numpy", "numba")}
        wall = {b: min(w for w, _ in r) for b, r in runs.items()}
        cpu = {b: min(c for _, c in r) for b, r in runs.items()}
        out.append({"case": "compile", "algorithm": "grid", "dtype": "float64", "phase": "command",
                    "numpy_s": wall["numpy"], "numba_s": wall["numba"], "warm_start_s": wall["numba"] - wall["numpy"],
                    "numpy_cpu_s": cpu["numpy"], "numba_cpu_s": cpu["numba"], "compile_cpu_s": cpu["numba"] - cpu["numpy"],
                    "compile_wall_s": wall["numba"] - wall["numpy"],
                    "note": "sweep.py -- measure --algorithm grid --c 10 --n 10000 --rays 1000: numba (warm) less numpy, "
                            "best of 3 (CPU: user + sys of the process, its threads included)"})
    return out


CASES = {"compile": compile_all}
COLUMNS = {"compile": [("algorithm", "group", "s"), ("dtype", "dtype", "s"), ("phase", "phase", "s"),
                       ("compile_cpu_s", "CPU [s]", ".3g"), ("compile_wall_s", "wall [s]", ".3g"),
                       ("warm_start_s", "warm start [s]", ".3g"), ("note", "note", "s")]}
