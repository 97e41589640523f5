"""Cases of issue 4's direction methods: ray coherence (Ohta and Maekawa 1987) and ray
classification (Arvo and Kirk 1987), with the paper's Tables 4 and 5 for comparison (c = 5 %)."""
from __future__ import annotations

import time

from raycomplex_addon.core import build, poisson_scene, random_rays

from benchcases.core import record, timed

TABLE4_C5 = {10000: (3.5, 2.7), 20000: (2.3, 5.3), 50000: (2.0, 14.7), 100000: (1.8, 31.9)}  # N_I, MB
TABLE5_C5 = {10000: (55.7, 24.4), 20000: (89.2, 46.8)}


def _paper(rec, table):
    ni, mb = table.get(rec["n"], (None, None))
    rec.update(paper_N_I=ni, paper_MB=mb, MB=rec["memory_bytes"] / 1e6)
    return rec


def _cpu_timed(acc, rays):
    """(hits, wall [s], process CPU [s]): the CPU time is the load-independent figure on a shared machine."""
    cpu = time.process_time()
    hits, sec = timed(acc, rays)
    return hits, sec, time.process_time() - cpu


BACKENDS = ("numba", "numpy")  # the compiled backend beside the NumPy reference, in the same run


def _naive_tests_per_s(scene, rays, args):
    """The compiled naive kernel's ray-sphere tests per second on a slice of the same rays (the limit
    every accelerated algorithm's tests/s is compared with: issue 13 asks for at least a third)."""
    acc = build("naive", scene, backend="numba")
    acc.intersect(rays[:16])  # compiled before the timer
    sub = rays[: (2000 if args.quick else 20000)]
    hits, sec = timed(acc, sub)
    return float(hits.tests.sum()) / sec


def _ratio(rec, naive_tps):
    rec.update(naive_tests_per_s=naive_tps, tests_vs_naive=rec["tests_per_s"] / naive_tps)
    return rec


def ray_coherence(args):
    """Ray coherence, N = 100, c = 5 %, rays from the eye at the scene's centre (Table 4's protocol):
    n = 10k, 20k, 50k, 100k, the eye cube built before the timed query, and at n = 100k once more
    including its lazy build (targets at 100k: <= 31.9 MB, build < 60 s, >= 5e6 rays/s on numba);
    N_I and memory next to Table 4; numba and numpy backends in the same run."""
    m = 100000 if args.quick else 1000000
    out = []
    for n in ((20000,) if args.quick else (10000, 20000, 50000, 100000)):
        scene = poisson_scene(n=n, c=5.0, seed=1)
        rays = random_rays(scene, m, "eye", seed=1)
        naive_tps = _naive_tests_per_s(scene, rays, args)
        for backend in BACKENDS:
            for lazy_in_query in ((False, True) if n == max(TABLE4_C5) or args.quick else (False,)):
                acc = build("ray_coherence", scene, N=100, eye=tuple(scene.centre), backend=backend)
                cube_s = 0.0
                if not lazy_in_query:  # build the eye cube with a first (untimed) eye ray
                    start = time.perf_counter()
                    acc.intersect(rays[:1])
                    cube_s = time.perf_counter() - start
                hits, sec, cpu = _cpu_timed(acc, rays)
                note = "eye; lazy eye-cube build inside the timed query" if lazy_in_query else f"eye; cube built first ({cube_s:.2f} s)"
                out.append(_ratio(_paper(record(acc, scene, rays, hits, sec, cpu_s=cpu, rays_per_cpu_s=m / cpu, eye_cube_s=cube_s,
                                                lazy_in_query=lazy_in_query, backend=backend,
                                                note=f"{backend}; {note}; {m / cpu:.3g} rays per CPU s"), TABLE4_C5), naive_tps))
    return out


def ray_coherence_surface(args):
    """Ray coherence, N = 100, c = 5 %, rays from sphere surfaces at n = 100k: per-sphere cubes kept
    to each sphere's ``list_size`` nearest spheres, the rest continued exactly by the uniform grid
    (not Table 4's protocol: complete sphere cubes do not fit in its memory, see the module)."""
    m = 100000 if args.quick else 1000000
    out = []
    for n in ((20000,) if args.quick else (100000,)):
        scene = poisson_scene(n=n, c=5.0, seed=1)
        rays = random_rays(scene, m, "surface", seed=1)
        naive_tps = _naive_tests_per_s(scene, rays, args)
        for backend in BACKENDS:
            acc = build("ray_coherence", scene, N=100, eye=tuple(scene.centre), backend=backend)
            hits, sec, cpu = _cpu_timed(acc, rays)
            fb = float((hits.steps > 1).mean())
            out.append(_ratio(_paper(record(acc, scene, rays, hits, sec, cpu_s=cpu, rays_per_cpu_s=m / cpu, continued=fb,
                                            backend=backend, note=f"{backend}; surface; {100 * fb:.0f} % continued past the horizon"),
                                     TABLE4_C5), naive_tps))
    return out


def ray_classification(args):
    """Ray classification, c = 5 %, n = 10,000 and 20,000, 10^6 'volume' rays, hypercubes = (pow2
    origin cell, M x M direction cell): a first pass with the lazy construction inside the timed
    query, then the same rays again on the built lists (targets at 20k: <= 46.8 MB, >= 1e6 rays/s);
    N_I next to Table 5; numba and numpy backends in the same run."""
    m = 100000 if args.quick else 1000000
    out = []
    for n in ((10000,) if args.quick else (10000, 20000)):
        scene = poisson_scene(n=n, c=5.0, seed=1)
        rays = random_rays(scene, m, "volume", seed=1)
        naive_tps = _naive_tests_per_s(scene, rays, args)
        for backend in BACKENDS:
            acc = build("ray_classification", scene, backend=backend)
            for phase in ("lazy", "built"):
                hits, sec, cpu = _cpu_timed(acc, rays)
                legs = float(hits.steps.mean())
                out.append(_ratio(_paper(record(acc, scene, rays, hits, sec, cpu_s=cpu, rays_per_cpu_s=m / cpu,
                                                hypercubes=acc.hypercube_count(), entries=int(acc.pool.size), legs=legs,
                                                backend=backend, phase=phase,
                                                note=f"{backend}; volume; {'lists built in the query' if phase == 'lazy' else 'lists built'}; "
                                                     f"{legs:.2f} legs per ray; {m / cpu:.3g} rays per CPU s"), TABLE5_C5), naive_tps))
    return out


def ray_classification_memory(args):
    """Ray classification's bounded lists on the numba backend: n = 100,000 with 10^6 volume rays
    (target: within 2x Table 5's memory per sphere, 2 x 2.34 KB) and n = 10^6 with 10^5 rays (it runs
    at all); the process's peak resident memory (ru_maxrss, whole process) beside memory_bytes."""
    import resource
    out = []
    plan = ((20000, 100000),) if args.quick else ((100000, 1000000), (1000000, 100000))
    for n, m in plan:
        scene = poisson_scene(n=n, c=5.0, seed=1)
        rays = random_rays(scene, m, "volume", seed=1)
        acc = build("ray_classification", scene, backend="numba")
        hits, sec, cpu = _cpu_timed(acc, rays)
        per = acc.memory_bytes / n
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # [MB] the whole process, so far
        out.append(record(acc, scene, rays, hits, sec, cpu_s=cpu, bytes_per_sphere=per, evictions=acc.evictions,
                          list_budget=acc.budget, peak_rss_MB=peak,
                          note=f"numba; {per:.0f} B per sphere (2x Table 5: {2 * 46.8e6 / 20000:.0f}); "
                               f"{acc.evictions} evictions; peak RSS {peak:.0f} MB"))
    return out


CASES = {"ray-coherence": ray_coherence, "ray-coherence-surface": ray_coherence_surface,
         "ray-classification": ray_classification, "ray-classification-memory": ray_classification_memory}
