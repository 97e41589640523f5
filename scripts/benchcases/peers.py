"""Performance against peers (issues 8 and 13): every project algorithm, on every backend it
declares, beside Embree and Blender's BVH tree, on ONE scene and ONE ray batch, in one run.

``python scripts/bench.py -- peers --n N --c C --rays M [--format json] [--scaling]``

Contestants.  Every algorithm registered in :data:`raycomplex_addon.core.ALGORITHMS` (exact spheres,
counting N_I, the ray-sphere tests of section 5), once per backend in its ``BACKENDS`` (``numpy``, the
vectorised reference, and ``numba``, the compiled kernels, where it has them; ``--backends`` narrows
that), on 'volume' rays; an algorithm whose own origin model is not 'volume' (``DEFAULT_ORIGINS``:
the provocative algorithm and ray coherence answer rays from an eye or from sphere surfaces only)
gets a batch of that model instead, of the same size and seed, and the table says so.  A compiled
backend first answers a few rays (``first_call_s``: compiling or loading its cached kernels), so its
timed query is warm.  Three peers: ``embree-spheres``, Embree 4's own exact spheres in float32
(:file:`scripts/peers_embree_spheres.py`: the C API of the wheel's libembree4 called from a numba
loop, one thread per core), and two on the spheres tessellated as icospheres of ``--level``
(:mod:`raycomplex_addon.core.geometry.tessellate`): ``embree`` through ``embreex`` (Embree 4, single rays
from ``EmbreeScene.run``, which releases the GIL, so ray blocks run in one thread per core) and
``bvhtree``, ``mathutils.bvhtree.BVHTree.ray_cast`` called from a Python loop in the bpy-wheel venv
(:file:`scripts/peers_bvhtree.py`, one thread).  A peer that is not installed gives a row saying
why (``bash tools/bootstrap.sh peers`` installs them).

Exact answer.  The naive brute force (NumPy backend) is the reference: it runs on the first
``--naive-rays`` rays of each batch (prefix-stable draws: the same rays), default about 5e8 / n rays,
since all 10^6 rays would take 10^11 tests; the compiled naive kernel answers the same rays (its
``tests_per_s`` is the rate the issue's limit is measured against).  ``agreement`` is the share of
those rays whose sphere index matches the naive one (for the tessellated peers: hit triangle //
triangles per sphere); ``hit_rate_diff`` is the contestant's hit rate minus the exact one on those
rays (what the tessellation costs a peer).  ``embree-spheres`` also gives ``t_abs_err_max`` and
``t_rel_err_p99``: how far its float32 t lies from the exact float64 t where both hit the same sphere.

Figures.  ``rays_per_s`` = rays / query seconds (best of ``--repeat``), ``build_s`` the build
[s], ``memory_bytes`` the bytes the structure keeps: the project's arrays (``Accelerator.memory_bytes``),
the peers' resident-set growth during their build (their mesh or sphere copy included);
``kernel_bytes`` the compiled backend's own copy of the structure, kept beside it
(``Accelerator.kernel_bytes``: the grid's kernel layout; 0 where the kernels read the structure).
``tests_per_s`` = N_I x rays/s (ray-sphere tests per second), ``x_naive_tests`` its ratio to the
compiled naive kernel's (the issue's limit: at least 1/3).  ``x_embree``, ``x_embree_spheres`` and
``x_bvhtree`` are rays/s ratios to the peers (above 1: faster than the peer).

``--scaling`` runs n = 10^4, 10^5, 10^6 at c = 5 % and writes log-log plots of build time, memory
and rays/s against n (``--out``, PNG) with one curve per contestant and backend.
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from raycomplex_addon.core import ALGORITHMS, build, random_rays
from raycomplex_addon.core.model.spec import SceneSpec, make_scene
from raycomplex_addon.core.geometry.tessellate import sphere_of, tessellate, triangles_per_sphere
from raycomplex_addon.core.measure.loop import measure_steps, run

ROOT = Path(__file__).resolve().parents[2]
NAIVE_PAIRS = 5e8          # default naive reference budget: rays x spheres
SCALING_N = (10_000, 100_000, 1_000_000)
BVH_TRIANGLE_LIMIT = 20_000_000   # Python lists of more triangles than this need > ~4 GB
EMBREE_BLOCK = 65536
PEERS = ("embree", "embree-spheres", "bvhtree")
PEER_BACKEND = {"embree": "embreex", "embree-spheres": "C API", "bvhtree": "mathutils"}  # the backend column
WARM_RAYS = 64             # rays a compiled backend answers before its timed query

ARGS = [
    (("--n",), dict(type=int, default=None, help="peers: spheres (default 100000; --quick 10000)")),
    (("--c", "--occupancy"), dict(dest="c", type=float, default=None, help="peers: occupancy [%%] (default 5)")),
    (("--rays",), dict(type=int, default=None, help="peers: rays per batch (default 10^6; --quick 10^5)")),
    (("--seed",), dict(type=int, default=1, help="peers: scene and ray seed")),
    (("--level",), dict(type=int, default=1, help="peers: icosphere level of the tessellated peers (20*4^L triangles)")),
    (("--naive-rays",), dict(type=int, default=None, help="peers: rays the naive reference answers (default ~5e8/n)")),
    (("--cap",), dict(default=None, help="peers: NAME=M[,NAME=M]: that contestant answers only the first M rays of its batch")),
    (("--repeat",), dict(type=int, default=1, help="peers: query timings, best of this many")),
    (("--algorithms",), dict(default=None, help="peers: comma-separated contestants (default: all; names as in the table)")),
    (("--backends",), dict(default=None, help="peers: comma-separated backends the project algorithms run on "
                                              "(default: every one in each algorithm's BACKENDS)")),
    (("--embree-packet",), dict(type=int, default=1, choices=(1, 16),
                                help="peers: embree-spheres calls rtcIntersect1 per ray (1) or rtcIntersect16 per 16 rays")),
    (("--blender-python",), dict(default=None, help="peers: the bpy wheel's python (default .venv/blender/bin/python)")),
    (("--scaling",), dict(action="store_true", help="peers: n = 10^4, 10^5, 10^6 at c = 5 %%, log-log plots")),
    (("--out",), dict(default=None, help="peers --scaling: folder of the plots and records (default results/peers)")),
]

COLUMNS = {"peers": [
    ("algorithm", "algorithm", "s"), ("backend", "backend", "s"), ("origins", "origins", "s"), ("n", "n", "d"),
    ("rays", "rays", "d"), ("build_s", "build [s]", ".3g"), ("memory_bytes", "memory [B]", ".3g"),
    ("kernel_bytes", "+ kernel copy [B]", ".3g"), ("rays_per_s", "rays/s", ".3g"), ("N_I_mean", "N_I", ".4g"), ("tests_per_s", "tests/s", ".3g"),
    ("x_naive_tests", "tests/naive", ".3g"), ("x_embree", "x embree", ".3g"),
    ("x_embree_spheres", "x embree-sph", ".3g"), ("x_bvhtree", "x bvhtree", ".3g"), ("hit_rate", "hit rate", ".4f"),
    ("agreement", "agree", ".4f"), ("hit_rate_diff", "hit-exact", "+.4f"), ("note", "note", "s")]}


# --------------------------------------------------------------------------- header
def _version(dist: str):
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def blender_python(args) -> Path | None:
    p = Path(getattr(args, "blender_python", None) or os.environ.get("RAYCOMPLEX_BLENDER_PYTHON")
             or ROOT / ".venv" / "blender" / "bin" / "python")
    return p if p.exists() else None


def HEADER(args) -> dict:
    import scipy

    head = {"scipy": scipy.__version__, "numba": _version("numba"), "embreex": _version("embreex"), "bpy": None}
    py = blender_python(args)
    if py is not None:
        try:
            out = subprocess.run([str(py), "-c", "import bpy, numpy; print(bpy.app.version_string, numpy.__version__)"],
                                 capture_output=True, text=True, timeout=120)
            if out.returncode == 0 and out.stdout.strip():
                words = out.stdout.split()
                head["bpy"], head["bpy_numpy"] = " ".join(words[:-1]), words[-1]
        except (OSError, subprocess.SubprocessError):
            pass
    return head


# --------------------------------------------------------------------------- helpers
def rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


def progress(what: str, start: float) -> None:
    """One line on stderr per contestant (a full run takes minutes)."""
    print(f"[peers] {what}: {time.perf_counter() - start:.1f} s", file=sys.stderr, flush=True)


def best_of(repeat: int, fn):
    best, out = np.inf, None
    for _ in range(max(1, repeat)):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return out, best


def compare(index: np.ndarray, ref: np.ndarray) -> dict:
    """Agreement with the exact first hit on the reference's rays (the first len(ref) rays)."""
    k = min(len(ref), len(index))
    if k == 0:
        return {"agreement": None, "hit_rate_diff": None, "reference_rays": 0}
    mine, ref = index[:k], ref[:k]
    return {"agreement": float(np.mean(mine == ref)), "hit_rate_diff": float(np.mean(mine >= 0) - np.mean(ref >= 0)),
            "reference_rays": k}


def skipped(name: str, reason: str, base: dict) -> dict:
    return {"backend": PEER_BACKEND.get(name), **base, "algorithm": name, "rays_per_s": None, "build_s": None, "memory_bytes": None, "hit_rate": None,
            "skipped": reason, "note": f"skipped: {reason}"}


# --------------------------------------------------------------------------- contestants
def shoot_best_of(acc, rays, repeat: int):
    """The measure loop over the given rays in one block, ``repeat`` times: the tally (counters and
    answers, the same each time) with the best query seconds."""
    best = None
    for _ in range(max(1, repeat)):
        tally = run(measure_steps(acc, acc.scene, origins=rays.model, seed=0, count=len(rays), batch=max(len(rays), 1),
                                  source=lambda a, b: rays[a:b]))
        if best is None or tally.query_s < best.query_s:
            best = tally
    return best, best.query_s


def run_project(name: str, scene, rays, repeat: int, backend: str = "numpy") -> dict:
    # each contestant builds from scratch: parts a structure shares with other builds of the same
    # scene object (the Voronoi diagram's triangulation, ray coherence's sphere rows) would otherwise
    # come from the previous backend's build
    acc = build(name, dataclasses.replace(scene), backend=backend)
    first = None
    if acc.backend == "numba" and len(rays):
        # a compiled backend compiles (or loads from its cache) at its first call: not part of the timing
        start = time.perf_counter()
        acc.intersect(rays[:min(WARM_RAYS, len(rays))])
        first = time.perf_counter() - start
    hits, sec = shoot_best_of(acc, rays, repeat)
    m = len(rays)
    return {"algorithm": name, "backend": acc.backend, "first_call_s": first, "origins": rays.model, "rays": m,
            "rays_per_s": m / sec, "query_s": sec,
            "tests_per_s": float(hits.tests.sum()) / sec, "N_I_mean": float(hits.tests.mean()) if m else None,
            "steps_mean": float(hits.steps.mean()) if m else None, "hit_rate": float(np.mean(hits.index >= 0)),
            "build_s": acc.build_s, "memory_bytes": acc.memory_bytes, "kernel_bytes": acc.kernel_bytes, "threads": int(acc.options["workers"]) or os.cpu_count(),
            "options": acc.options, "_index": hits.index, "_t": hits.t}


def run_embree(scene, rays, level: int, repeat: int) -> dict:
    from embreex import mesh_construction, rtcore_scene

    verts, faces = tessellate(scene.centres, scene.radii, level, dtype=np.float32)
    o = np.ascontiguousarray(rays.origins, dtype=np.float32)
    d = np.ascontiguousarray(rays.directions, dtype=np.float32)
    before = rss_bytes()
    start = time.perf_counter()
    es = rtcore_scene.EmbreeScene()
    mesh_construction.TriangleMesh(es, verts, faces)
    es.run(o[:1], d[:1])  # the first run commits the scene: Embree builds its BVH there
    build_s = time.perf_counter() - start
    memory = rss_bytes() - before
    del verts, faces
    threads = os.cpu_count() or 1
    spans = [slice(s, min(s + EMBREE_BLOCK, len(o))) for s in range(0, len(o), EMBREE_BLOCK)]

    def query():
        # EmbreeScene.run casts its rays one by one with the GIL released: one thread per core
        with ThreadPoolExecutor(max_workers=threads) as pool:
            parts = list(pool.map(lambda s: es.run(o[s], d[s], output=1)["primID"], spans))
        return np.concatenate(parts) if parts else np.zeros(0, np.int32)

    prim, sec = best_of(repeat, query)
    index = sphere_of(prim, level)
    m = len(o)
    return {"algorithm": "embree", "backend": PEER_BACKEND["embree"], "origins": rays.model, "rays": m, "rays_per_s": m / sec, "query_s": sec,
            "tests_per_s": None, "N_I_mean": None, "hit_rate": float(np.mean(index >= 0)), "build_s": build_s,
            "memory_bytes": int(memory), "threads": threads, "level": level,
            "triangles": int(scene.n * triangles_per_sphere(level)), "_index": index}


def run_embree_spheres(scene, rays, repeat: int, packet: int) -> dict:
    """Embree's own spheres (:mod:`peers_embree_spheres`): build, one warm-up call (compiles the
    numba loop of this process), then the timed query, one thread per core."""
    from peers_embree_spheres import EmbreeSpheres

    before = rss_bytes()
    start = time.perf_counter()
    es = EmbreeSpheres(scene.centres, scene.radii)
    build_s = time.perf_counter() - start
    memory = rss_bytes() - before
    try:
        start = time.perf_counter()
        es.intersect(rays.origins[:WARM_RAYS], rays.directions[:WARM_RAYS], packet=packet)
        first = time.perf_counter() - start
        (t, index), sec = best_of(repeat, lambda: es.intersect(rays.origins, rays.directions, packet=packet))
    finally:
        es.close()
    m = len(rays)
    return {"algorithm": "embree-spheres", "backend": PEER_BACKEND["embree-spheres"], "origins": rays.model, "rays": m,
            "rays_per_s": m / sec, "query_s": sec, "tests_per_s": None, "N_I_mean": None,
            "hit_rate": float(np.mean(index >= 0)), "build_s": build_s, "memory_bytes": int(memory),
            "first_call_s": first, "threads": os.cpu_count() or 1, "packet": packet, "embree": es.version,
            "_index": index, "_t": t}


def t_errors(t: np.ndarray, index: np.ndarray, ref_t: np.ndarray, ref_index: np.ndarray) -> dict:
    """How far a float32 peer's t lies from the exact t, on the reference's rays where both hit the
    same sphere: the largest absolute error [scene units] and the 99th percentile of the relative one."""
    k = min(len(ref_t), len(t))
    same = (index[:k] == ref_index[:k]) & (ref_index[:k] >= 0)
    if not same.any():
        return {"t_abs_err_max": None, "t_rel_err_p99": None}
    err = np.abs(t[:k][same].astype(np.float64) - ref_t[:k][same])
    return {"t_abs_err_max": float(err.max()), "t_rel_err_p99": float(np.quantile(err / ref_t[:k][same], 0.99))}


def run_bvhtree(scene, rays, level: int, repeat: int, py: Path) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="raycomplex-bvh-"))
    try:
        np.savez(tmp / "in.npz", centres=scene.centres, radii=scene.radii, origins=rays.origins,
                 directions=rays.directions, level=level, repeat=repeat)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
        proc = subprocess.run([str(py), str(ROOT / "scripts" / "peers_bvhtree.py"), "--", str(tmp / "in.npz"), str(tmp / "out")],
                              capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            lines = (proc.stderr or proc.stdout).strip().splitlines()
            raise RuntimeError(f"peers_bvhtree.py exited {proc.returncode}: {lines[-1] if lines else ''}")
        res = json.loads((tmp / "out" / "result.json").read_text())
        tri = np.load(tmp / "out" / "triangle.npy")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    index = sphere_of(tri, level)
    m = len(tri)
    return {"algorithm": "bvhtree", "backend": PEER_BACKEND["bvhtree"], "origins": rays.model, "rays": m, "rays_per_s": m / res["query_s"],
            "query_s": res["query_s"], "tests_per_s": None, "N_I_mean": None, "hit_rate": float(np.mean(index >= 0)),
            "build_s": res["build_s"], "lists_s": res["lists_s"], "memory_bytes": res["memory_bytes"], "threads": 1,
            "level": level, "triangles": int(scene.n * triangles_per_sphere(level)), "bpy": res["bpy"],
            "_index": index}


# --------------------------------------------------------------------------- one run
def contestants(args) -> list[str]:
    names = list(ALGORITHMS) + list(PEERS)
    if not getattr(args, "algorithms", None):
        return names
    wanted = [w.strip() for w in args.algorithms.split(",") if w.strip()]
    unknown = [w for w in wanted if w not in names]
    if unknown:
        raise ValueError(f"--algorithms: unknown contestant(s) {', '.join(unknown)}; known: {', '.join(names)}")
    return wanted


def backends(args, name: str) -> tuple[str, ...]:
    """The backends ``name`` runs on: the ones it declares (``BACKENDS``), narrowed by ``--backends``."""
    declared = tuple(ALGORITHMS[name].BACKENDS)
    if not getattr(args, "backends", None):
        return declared
    wanted = [w.strip() for w in args.backends.split(",") if w.strip()]
    unknown = [w for w in wanted if w not in ("numpy", "numba")]
    if unknown or not wanted:
        raise ValueError(f"--backends: unknown backend(s) {', '.join(unknown) or repr(args.backends)}; known: numpy, numba")
    return tuple(b for b in declared if b in wanted)


def caps(args) -> dict:
    """``--cap NAME=M,...`` as {name: M}: a contestant too slow or too big for the whole batch
    answers its first M rays (the same rays as everyone's first M); ``NAME:BACKEND=M`` caps one
    backend of an algorithm only (e.g. ``ray_classification:numpy=20000``)."""
    out = {}
    for item in (getattr(args, "cap", None) or "").split(","):
        if not item.strip():
            continue
        name, _, value = item.partition("=")
        try:
            out[name.strip()] = int(value)
        except ValueError:
            raise ValueError(f"--cap wants NAME=M (M rays), got {item!r}") from None
        if out[name.strip()] < 1:
            raise ValueError(f"--cap: M must be >= 1, got {item!r}")
    return out


def one_run(args, n: int, c: float, m: int) -> list[dict]:
    level, seed, repeat = int(args.level), int(args.seed), int(args.repeat)
    from raycomplex_addon.core.geometry.tessellate import check_level
    check_level(level)
    for key, value in (("n", n), ("rays", m), ("repeat", repeat)):
        if value < 1:
            raise ValueError(f"peers: --{key} must be >= 1, got {value}")
    names = contestants(args)
    # naive first (the reference, then the compiled yardstick), then the others in registry order
    plan = [(name, b) for name in sorted((x for x in names if x not in PEERS), key=lambda x: x != "naive")
            for b in backends(args, name)]
    cap = caps(args)
    scene = make_scene(SceneSpec(kind="poisson", n=n, c=c, seed=seed))
    base = {"n": scene.n, "c": c, "seed": seed}
    k = int(args.naive_rays) if args.naive_rays else int(min(m, max(1000, NAIVE_PAIRS // max(n, 1))))
    k = min(k, m)
    batches: dict = {}
    refs: dict = {}

    def batch(model: str):
        if model not in batches:
            batches[model] = random_rays(scene, m, model, seed=seed)
        return batches[model]

    def reference(model: str) -> tuple[np.ndarray, np.ndarray, dict]:
        """The NumPy brute force on the first k rays of the batch: (index, t, its row)."""
        if model not in refs:
            rec = run_project("naive", scene, batch(model)[:k], 1, backend="numpy")
            index, t = rec.pop("_index"), rec.pop("_t")
            rec.update({"agreement": 1.0, "hit_rate_diff": 0.0, "reference_rays": k,
                        "note": f"the exact reference: first {k} rays"})
            refs[model] = (index, t, rec)
        return refs[model]

    rows = []
    start = time.perf_counter()
    reference("volume")
    progress(f"n={scene.n} naive reference ({k} rays)", start)
    naive_compiled = None  # the compiled naive kernel's tests/s: the limit's yardstick
    for name, backend in plan:
        start = time.perf_counter()
        model = ALGORITHMS[name].DEFAULT_ORIGINS
        if name == "naive" and backend == "numpy":
            rows.append({**base, **reference("volume")[2]})
            continue
        size = k if name == "naive" else cap.get(f"{name}:{backend}", cap.get(name, m))
        try:
            rec = run_project(name, scene, batch(model)[:size], repeat, backend=backend)
        except Exception as exc:  # an algorithm still being written must not stop the others
            rows.append(skipped(name, f"failed: {type(exc).__name__}: {exc}"[:160], {**base, "origins": model, "backend": backend}))
            continue
        ref_index, _, _ = reference(model)
        rec.pop("_t")
        rec.update(compare(rec.pop("_index"), ref_index))
        notes = [f"own '{model}' batch (not the volume rays)"] if model != "volume" else []
        if name == "naive":
            notes.append(f"the reference's first {k} rays")
            naive_compiled = rec["tests_per_s"]
        elif size < m:
            notes.append(f"first {size} rays")
        if notes:
            rec["note"] = "; ".join(notes)
        rows.append({**base, **rec})
        progress(f"n={scene.n} {name} ({backend})", start)
    if naive_compiled is None and "naive" in ALGORITHMS and "numba" in ALGORITHMS["naive"].BACKENDS:
        # the limit's yardstick even when naive is not a listed contestant: the compiled kernel on the reference rays
        try:
            naive_compiled = run_project("naive", scene, batch("volume")[:k], 1, backend="numba")["tests_per_s"]
        except ValueError:  # numba cannot be imported here: no compiled yardstick
            pass
    for name in names:
        if name in PEERS:
            start = time.perf_counter()
            ref_index, ref_t, _ = reference("volume")
            rows.append(peer(name, args, scene, batch("volume")[:cap.get(name, m)], ref_index, ref_t, base, level, repeat, m))
            progress(f"n={scene.n} {name}", start)
    if "naive" in names:
        for model, (_, _, rec) in refs.items():
            if model != "volume":
                rows.append({**base, **rec, "note": f"exact reference of the '{model}' batch: first {k} rays"})
    by = {r["algorithm"]: r for r in rows if r["algorithm"] in PEERS and r.get("rays_per_s")}
    for r in rows:
        for peer_name in PEERS:
            p = by.get(peer_name)
            r[f"x_{peer_name.replace('-', '_')}"] = (r["rays_per_s"] / p["rays_per_s"]) if (p and r.get("rays_per_s")) else None
        r["x_naive_tests"] = (r["tests_per_s"] / naive_compiled) if (naive_compiled and r.get("tests_per_s")) else None
    return rows


def peer(name: str, args, scene, rays, ref, ref_t, base: dict, level: int, repeat: int, batch_size: int) -> dict:
    meta = {**base, "origins": rays.model, "backend": PEER_BACKEND[name], "level": level}
    if name in ("embree", "embree-spheres"):
        try:
            import embreex  # noqa: F401
        except ImportError as exc:
            return skipped(name, f"embreex not importable ({exc}); bash tools/bootstrap.sh peers installs it", meta)
    if name == "embree":
        rec = run_embree(scene, rays, level, repeat)
        note = f"icosphere level {level}, {rec['threads']} threads"
    elif name == "embree-spheres":
        del meta["level"]
        try:
            rec = run_embree_spheres(scene, rays, repeat, int(getattr(args, "embree_packet", 1) or 1))
        except (ImportError, RuntimeError, OSError) as exc:  # no numba, no library, an Embree error
            return skipped(name, f"{type(exc).__name__}: {exc}"[:200], meta)
        call = "rtcIntersect1 per ray" if rec["packet"] == 1 else "rtcIntersect16 per 16 rays"
        note = f"exact spheres (SPHERE_POINT, float32), Embree {rec['embree']}, {call}, {rec['threads']} threads"
    else:
        py = blender_python(args)
        if py is None:
            return skipped(name, "no bpy-wheel python (.venv/blender; --blender-python); bash tools/bootstrap.sh peers", meta)
        tris = scene.n * triangles_per_sphere(level)
        if tris > BVH_TRIANGLE_LIMIT:
            return skipped(name, f"{tris} triangles > {BVH_TRIANGLE_LIMIT} (Python lists would not fit in memory)", meta)
        try:
            rec = run_bvhtree(scene, rays, level, repeat, py)
        except RuntimeError as exc:
            return skipped(name, str(exc)[:200], meta)
        note = f"icosphere level {level}, Python loop, 1 thread"
    if rec["rays"] < batch_size:
        note += f", first {rec['rays']} rays"
    index = rec.pop("_index")
    t = rec.pop("_t", None)
    rec.update(compare(index, ref))
    if t is not None:
        rec.update(t_errors(t, index, ref_t, ref))
    return {**meta, **rec, "note": note}


# --------------------------------------------------------------------------- scaling
def plot_scaling(rows: list[dict], out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for key, label in (("build_s", "build [s]"), ("memory_bytes", "memory [bytes]"), ("rays_per_s", "rays per second")):
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        # one curve per contestant, backend and origin model (the naive reference of an eye batch is left out)
        names = list(dict.fromkeys((r["algorithm"], r.get("backend"), r.get("origins")) for r in rows
                                   if r["algorithm"] != "naive" or r.get("origins") == "volume"))
        for j, (name, backend, origins) in enumerate(names):  # colour j: the same curve, the same colour, in all plots
            pts = sorted((r["n"], r[key]) for r in rows if r["algorithm"] == name and r.get("backend") == backend
                         and r.get("origins") == origins and r.get(key))
            if key == "build_s" and name == "naive":
                continue
            if pts:
                x, y = zip(*pts)
                peer_style = name in PEERS
                curve = (name + (" (peer)" if peer_style else f" ({backend})")
                         + ("" if origins == "volume" else f" ({origins} rays)"))
                ax.loglog(x, y, "--s" if peer_style else ("-o" if backend == "numba" else ":o"),
                          color=f"C{j % 10}", label=curve)
        ax.set_xlabel("n (spheres), c = 5 %")
        ax.set_ylabel(label)
        ax.set_title(f"{label} against n: project algorithms and peers")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"peers_{key}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths


def peers(args):
    """Every algorithm on each of its backends beside Embree (its own spheres and tessellated) and
    Blender's BVH tree, on one scene and one ray batch (issues 8 and 13)."""
    quick = getattr(args, "quick", False)
    if getattr(args, "scaling", False):
        m = args.rays or (20_000 if quick else 200_000)
        sizes = (1000, 10_000) if quick else SCALING_N
        rows = []
        for n in sizes:
            rows.extend(one_run(args, n, args.c if args.c is not None else 5.0, m))
        out = Path(args.out) if args.out else ROOT / "results" / "peers"
        out.mkdir(parents=True, exist_ok=True)
        (out / "peers_scaling.jsonl").write_text("".join(json.dumps({k: v for k, v in r.items() if k != "options"}) + "\n" for r in rows))
        for path in plot_scaling(rows, out):
            print(f"wrote {path}", file=sys.stderr)
        return rows
    n = args.n or (10_000 if quick else 100_000)
    m = args.rays or (100_000 if quick else 1_000_000)
    return one_run(args, n, args.c if args.c is not None else 5.0, m)


CASES = {"peers": peers}
