"""Cases of the octree (issue 3): throughput at n = 100,000, c = 5 %; the octree beside the uniform
grid (the paper, section 5.3: the octree "does not result in savings in intersection tests (it
does, however, save number of cell-steps)"); build time and memory against n (log-log slopes);
the worst case of section 2 (N_I linear in n); the numba backend beside the NumPy one (issue 13)."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchcases.core import record, timed
from raycomplex_addon.core import build, poisson_scene, random_rays
from raycomplex_addon.core.model.worst_case_scenes import packed_scene


def _octree_record(acc, scene, rays, seconds, **extra):
    hits, stats = acc.intersect_stats(rays)  # the counters (same answers as the timed call)
    st = acc.structure_stats()
    return record(acc, scene, rays, hits, seconds, steps_mean=float(hits.steps.mean()),
                  leaf_steps_mean=float(stats["leaf_steps"].mean()),
                  internal_steps_mean=float(stats["internal_steps"].mean()), depth=st["depth"],
                  depth_histogram=st["depth_histogram"], nodes=st["nodes"], refs_per_sphere=st["refs_per_sphere"], **extra)


def octree(args):
    """Octree, n = 100,000, c = 5 %, 10^6 rays from the volume (target >= 3e5 rays/s on 2 cores)."""
    m = 100000 if args.quick else 1000000
    scene = poisson_scene(n=100000, c=5.0, seed=1)
    rays = random_rays(scene, m, "volume", seed=1)
    acc = build("octree", scene)
    hits, sec = timed(acc, rays)
    return [_octree_record(acc, scene, rays, sec, note="default options")]


def octree_vs_grid(args):
    """Octree beside the grid on one scene and one ray set: N_I, cell steps (leaves and internal
    nodes apart), rays/s; octree leaf sizes 1, 2, 4, 8, 16."""
    m = 50000 if args.quick else 200000
    scene = poisson_scene(n=100000, c=5.0, seed=1)
    rays = random_rays(scene, m, "volume", seed=1)
    out = []
    grid = build("grid", scene)
    hits, sec = timed(grid, rays)
    out.append(record(grid, scene, rays, hits, sec, steps_mean=float(hits.steps.mean()), note="grid, pow2"))
    for leaf in (1, 2, 4, 8, 16):
        acc = build("octree", scene, leaf_size=leaf)
        hits, sec = timed(acc, rays)
        out.append(_octree_record(acc, scene, rays, sec, note=f"octree, leaf_size {leaf}"))
    return out


def octree_scaling(args):
    """Octree build time [s] and memory [bytes] for n = 10^4 .. 10^6 at c = 5 %, with the fitted
    log-log slopes (target: at most 1.15)."""
    ns = (10000, 30000, 100000) if args.quick else (10000, 30000, 100000, 300000, 1000000)
    out, builds, mems = [], [], []
    for n in ns:
        scene = poisson_scene(n=n, c=5.0, seed=1)
        best = None
        for _ in range(2):  # the faster of two builds (the machine is shared)
            acc = build("octree", scene)
            best = acc if best is None or acc.build_s < best.build_s else best
        rays = random_rays(scene, 20000, "volume", seed=1)
        hits, sec = timed(best, rays)
        out.append(_octree_record(best, scene, rays, sec))
        builds.append(best.build_s), mems.append(best.memory_bytes)
    x = np.log(np.array(ns, float))
    slope_b = float(np.polyfit(x, np.log(builds), 1)[0])
    slope_m = float(np.polyfit(x, np.log(mems), 1)[0])
    out.append({"case": "octree-scaling", "algorithm": "octree", "n": ns[-1], "ns": list(ns), "c": 5.0, "rays": 0,
                "build_slope": slope_b, "memory_slope": slope_m,
                "note": f"log-log slopes: build {slope_b:.3f}, memory {slope_m:.3f}"})
    return out


def octree_worst(args):
    """Section 2's worst case: spheres packed around one point; N_I of the octree grows like n."""
    out = []
    for n in ((100, 400, 1600) if args.quick else (100, 400, 1600, 6400)):
        scene = packed_scene(n, seed=1)
        rays = random_rays(scene, 5000, "volume", seed=1)
        acc = build("octree", scene)
        hits, sec = timed(acc, rays)
        out.append(_octree_record(acc, scene, rays, sec, note="packed scene (spread 0.5)", N_I_per_n=float(hits.tests.mean()) / n))
    return out


_FIRST_CALL = """
import time, numpy as np
t0 = time.perf_counter()
from raycomplex_addon.core import build, poisson_scene, random_rays
scene = poisson_scene(n=2000, c=5.0, seed=1)
rays = random_rays(scene, 100, "volume", seed=1)
t1 = time.perf_counter()
for dtype in {dtypes}:
    build("octree", scene, backend="numba", dtype=dtype).intersect(rays)
t2 = time.perf_counter()
build("octree", scene, backend="numba").intersect(rays)
print(t1 - t0, t2 - t1, time.perf_counter() - t2)
"""


def _first_call(cache: str, dtypes) -> tuple[float, float]:
    """(seconds of the first octree queries in a fresh process with NUMBA_CACHE_DIR=cache, seconds of
    one more query there): compile or cache load, against a warm call."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache,
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", _FIRST_CALL.format(dtypes=tuple(dtypes))], env=env, capture_output=True,
                         text=True, timeout=900, check=True)
    _, first, again = (float(x) for x in out.stdout.split())
    return first, again


def octree_backends(args):
    """The octree's numba backend beside the NumPy one and the compiled naive kernel, in one run:
    n = 100,000, c = 5 %, 10^6 volume rays (NumPy: the first 10^5), default options; rays/s, tests/s
    (N_I x rays/s) and their ratio to the naive kernel's (target >= 1/3); the answers compared ray by
    ray; cold compile (an empty NUMBA_CACHE_DIR) and warm start (the cache filled) of the kernels."""
    m = 100000 if args.quick else 1000000
    scene = poisson_scene(n=100000, c=5.0, seed=1)
    rays = random_rays(scene, m, "volume", seed=1)
    out = []
    with tempfile.TemporaryDirectory(prefix="raycomplex-numba-") as cache:
        cold64, warm_call = _first_call(cache, ["float64"])
        cold32, _ = _first_call(cache, ["float32"])
        warm, _ = _first_call(cache, ["float64", "float32"])
    fast = build("octree", scene, backend="numba")
    fast.intersect(rays[:10])  # compiled (or loaded) outside the timing
    hits, sec = timed(fast, rays)
    ref_rays = rays[: max(1, m // 10)]
    slow = build("octree", scene, backend="numpy")
    ref, sec_np = timed(slow, ref_rays)
    k = len(ref_rays)
    same = bool(np.array_equal(ref.index, hits.index[:k]) and np.array_equal(ref.tests, hits.tests[:k])
                and np.array_equal(ref.steps, hits.steps[:k]) and np.array_equal(ref.t.view(np.int64), hits.t[:k].view(np.int64)))
    naive = build("naive", scene, backend="numba")
    few = rays[:2000]
    naive.intersect(few[:10])
    nh, nsec = timed(naive, few)
    naive_tps = float(nh.tests.sum()) / nsec
    out.append(record(naive, scene, few, nh, nsec, note="naive, numba (the tests/s reference)"))
    out.append(_octree_record(slow, scene, ref_rays, sec_np, backend="numpy", note=f"numpy backend, first {k} rays"))
    rec = _octree_record(fast, scene, rays, sec, backend="numba", identical_to_numpy=same,
                         x_numpy=(m / sec) / (k / sec_np), tests_vs_naive=(float(hits.tests.sum()) / sec) / naive_tps,
                         cold_compile_s=cold64, cold_compile_float32_s=cold32, warm_start_s=warm, warm_call_s=warm_call)
    rec["note"] = (f"numba: {rec['x_numpy']:.1f}x numpy, tests/s {rec['tests_vs_naive']:.2f} of naive's, "
                   f"{'identical' if same else 'DIFFERENT'} on the numpy rays; cold compile {cold64:.1f} s "
                   f"(+{cold32:.1f} s float32), warm start {warm:.2f} s (both dtypes)")
    out.append(rec)
    return out


CASES = {"octree": octree, "octree-backends": octree_backends, "octree-vs-grid": octree_vs_grid, "octree-scaling": octree_scaling, "octree-worst": octree_worst}
