"""Cases of the octree (issue 3): throughput at n = 100,000, c = 5 %; the octree beside the uniform
grid (the paper, section 5.3: the octree "does not result in savings in intersection tests (it
does, however, save number of cell-steps)"); build time and memory against n (log-log slopes);
the worst case of section 2 (N_I linear in n)."""
from __future__ import annotations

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


CASES = {"octree": octree, "octree-vs-grid": octree_vs_grid, "octree-scaling": octree_scaling, "octree-worst": octree_worst}
