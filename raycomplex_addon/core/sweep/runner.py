"""The sweep runner: cells measured with a structure cache, counters, and fine-grained stepping.

A :class:`Runner` builds a scene once per scene setting and a structure once per (scene, algorithm,
options), keeps both in a bounded LRU cache, and builds nothing else (no reference structure unless
the ``t_error`` metric asks for one); its build and shoot counters go into every row.  A cell stops at
its ray count, or below ``target_ci`` (relative 95 % half-width of N_I by batch means,
:func:`stats.mean_ci`) or at ``max_count`` rays, or after ``max_seconds`` (``time_capped`` in its row).
:meth:`Runner.steps` is a generator yielding a :class:`Progress` per build and shot sub-batch.

Compiled kernels are compiled (or loaded from numba's cache) before a cell's clock starts, on a tiny
scene of the same algorithm, options and origin model (:func:`warm_kernels`, once per process): a
row's query seconds, rays/s and wall-time cap are the traversal's, and the seconds the warm-up took
are in its provenance (``timings.compile_s``).

Invariants: rays come in the blocks of :mod:`rays` (one seed per block), so every number of a row but
the timings is the same whatever the batch sizes; the trajectory (rays, relative half-width, query
seconds) is in every row.  Why and how: docs/sweep.md.
"""
from __future__ import annotations

import os
import platform
import sys
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Callable, Iterable, Iterator

import numpy as np

from ..accelerator import ALGORITHMS, MemoryLimitError, build
from ..model.rays import random_rays, ray_block
from ..model.scene import Scene, poisson_scene
from ..model.spec import SceneSpec, canonical, make_scene
from ..measure.cache import Cache
from ..measure.loop import CHECK, RayBlocks, measure_steps, run
from ..measure.stats import mean_ci
from .spec import EXECUTION_OPTIONS, Cell

MIB = 2.0**20  # memory is reported in MB = 2^20 bytes


@dataclass
class Progress:
    """Where a run stands: ``done`` of ``total`` cells, ``fraction`` of the whole run, ``eta`` [s]
    (None until there is something to extrapolate from), the ``row`` of a cell just finished (None
    between ray batches), and ``label`` of the cell in progress."""

    done: int
    total: int
    fraction: float
    eta: float | None
    row: dict | None
    label: str = ""


def environment() -> dict:
    """Library versions and the machine, for every row's provenance."""
    env = {"python": sys.version.split()[0], "numpy": np.__version__, "platform": platform.platform(),
           "machine": platform.machine(), "node": platform.node(), "cpu_count": os.cpu_count()}
    try:
        import scipy
        env["scipy"] = scipy.__version__
    except ImportError:
        env["scipy"] = None
    from ..jit import runtime as jit_runtime
    numba = jit_runtime.numba_module()
    env["numba"] = numba.__version__ if numba else None
    env["numba_threads"] = numba.config.NUMBA_NUM_THREADS if numba else None
    bpy = sys.modules.get("bpy")
    env["bpy"] = getattr(getattr(bpy, "app", None), "version_string", None) if bpy else None
    env["raycomplex_commit"] = _commit()
    return env


def _commit() -> str | None:
    from pathlib import Path
    root = Path(__file__).resolve().parents[3]
    try:
        head = (root / ".git" / "HEAD").read_text().strip()
        if head.startswith("ref: "):
            ref = root / ".git" / head[5:]
            if ref.is_file():
                return ref.read_text().strip()
            packed = root / ".git" / "packed-refs"
            for line in packed.read_text().splitlines() if packed.is_file() else []:
                if line.endswith(head[5:]):
                    return line.split()[0]
            return None
        return head
    except OSError:
        return None


_WARM: set = set()  # (algorithm, options, origins) whose kernels this process has compiled or loaded
WARM_N = 32  # spheres of the warm-up scene: enough for every code path's types, built in milliseconds
WARM_RAYS = 16


def warm_kernels(algorithm: str, options: dict, origins: str, dtypes=None) -> float:
    """Compile (or load from numba's cache) the kernels ``algorithm`` with ``options`` runs for rays
    of ``origins``, by building it on a tiny Poisson scene and shooting a few rays; once per process
    and key.  Returns the seconds it took (0 when warm, on the NumPy backend, or when the tiny build
    is refused).  ``dtypes``: the dtypes to warm (default: the options' own).  Nothing it builds is
    kept or counted: the cells' structures, counters and numbers are untouched."""
    cls = ALGORITHMS[algorithm]
    if "numba" not in cls.BACKENDS or options.get("backend") == "numpy":
        return 0.0
    base = {k: v for k, v in options.items() if k not in ("eye", "workers", "max_memory")}
    spent = 0.0
    for dt in dtypes or [base.get("dtype", "float64")]:
        opts = {**base, "dtype": dt}
        key = (algorithm, repr(sorted(opts.items())), origins)
        if key in _WARM:
            continue
        _WARM.add(key)
        start = time.perf_counter()
        try:
            scene = poisson_scene(n=WARM_N, c=10.0, seed=0)
            if origins == "eye":
                scene = scene.without_spheres_containing(scene.centre)
                if cls.NEEDS_EYE:
                    opts["eye"] = tuple(float(x) for x in scene.centre)
            opts = {o: (tuple(v) if isinstance(v, list) else v) for o, v in opts.items()}
            acc = build(algorithm, scene, **opts)
            if acc.backend == "numba":
                acc.intersect(random_rays(scene, WARM_RAYS, origins, seed=0))
        except Exception:  # noqa: BLE001  an optimisation only: the cell itself reports any real error
            pass
        spent += time.perf_counter() - start
    return spent


class Runner:
    """Measures cells, keeping scenes and structures in an LRU :class:`..measure.cache.Cache`
    (``max_structures`` entries, ``cache_bytes`` of structure memory at most).  ``workers`` overrides the accelerators'
    ``workers`` option unless a cell sets it (1 inside a process pool)."""

    def __init__(self, *, max_structures: int = 6, cache_bytes: int = 1 << 30, max_scenes: int = 3,
                 workers: int | None = None, context: dict | None = None):
        self.max_structures, self.cache_bytes, self.max_scenes = max_structures, cache_bytes, max_scenes
        self.workers = workers
        self.context = dict(context or {})  # provenance of the spec: path, name, sha256, text
        self.cache = Cache({"scene": max_scenes, "structure": max_structures}, max_bytes={"structure": cache_bytes})
        self.shoots: Counter = Counter()
        self.rays_shot: Counter = Counter()
        self.ray_blocks = RayBlocks()  # cells on one scene with one origin model and seed share their rays
        # prefix rows (off while empty): ray counts at which every measured cell also leaves its prefix
        # (a table's effect rows: 10^5 of its 10^6 rays), its own count always
        self.prefix_counts: tuple[int, ...] = ()
        self._prefixes: OrderedDict = OrderedDict()  # prefix key -> what a row of those rays needs (no arrays)
        self.prefix_rows = 0  # rows answered from a prefix
        self._env = None

    # -- caches ----------------------------------------------------------------------------------
    @property
    def scene_builds(self) -> int:
        return self.cache.counters["scene"]

    @property
    def structure_builds(self) -> Counter:
        return Counter({k[6:]: v for k, v in self.cache.counters.items() if k.startswith("build:")})

    def counters(self) -> dict:
        return {"scene_builds": self.scene_builds, "structure_builds": dict(self.structure_builds),
                "shoots": dict(self.shoots), "rays_shot": dict(self.rays_shot)}

    def scene(self, sc: SceneSpec) -> Scene:
        return self.cache.scene(sc.key(), lambda: make_scene(sc))

    def resolved_options(self, cell: Cell, scene: Scene) -> dict:
        opts = dict(cell.options)
        if self.workers is not None and "workers" not in opts:
            opts["workers"] = self.workers
        cls = ALGORITHMS[cell.algorithm]
        if cell.rays["origins"] == "eye" and cls.NEEDS_EYE and opts.get("eye") is None:
            opts["eye"] = [float(x) for x in (scene.centre if cell.scene.eye is None else cell.scene.eye)]
        return opts

    def structure(self, algorithm: str, sc: SceneSpec, scene: Scene, opts: dict):
        """The structure of ``algorithm`` with ``opts`` on scene ``sc``: cached, else built (and
        counted).  Returns (structure, built_now).  Options set to their default are left out of the
        key, so ``{}`` and ``{"dtype": "float64"}`` (a float32 cell's t_error reference) are one build."""
        return self.cache.structure(sc.key(), algorithm, scene, explicit_options(algorithm, opts))

    def clear(self) -> None:
        self.cache.clear()
        self.ray_blocks = RayBlocks()
        self._prefixes.clear()

    # -- one cell --------------------------------------------------------------------------------
    def cell_steps(self, cell: Cell, step_s: float | None = None) -> Iterator[float]:
        """Measure ``cell``: a generator yielding the fraction of the cell done after the build and
        after each sub-batch of rays; its return value (StopIteration.value) is the row.
        ``step_s``: target seconds per step (None: whole batches).

        The scene and structure come from the cache (:mod:`..measure.cache`), the rays and counters from
        :func:`..measure.loop.measure_steps` (blocks of :mod:`rays` from the cell's seed, so N_I does not
        depend on the sub-batch sizes).  The cell stops at ``rays.count``, or,
        with ``target_ci``, after the first check (every ``check`` rays) whose relative 95 % half-width of N_I (batch means) is at
        most the target (at ``max_count`` rays at most), or after the sub-batch passing ``max_seconds`` of
        wall time (``time_capped``).  The row holds N_I, steps, hit rate, memory [bytes], build and query [s],
        the trajectory (rays, relative half-width, query seconds) and the build/shoot counters before and after."""
        if cell.scene.extent == "unbounded":  # the lazily generated field: its own rays, the same loop and row
            return (yield from self._unbounded_steps(cell, step_s))
        started = datetime.now(timezone.utc).isoformat(timespec="seconds")
        kept = self._prefixes.get(_prefix_key(cell, cell.rays.get("count"))) if self._prefix_on(cell) else None
        if kept is not None:  # the same rays on the same structure were shot by a longer cell: its prefix
            self._prefixes.move_to_end(_prefix_key(cell, cell.rays.get("count")))
            return self._prefix_row(cell, kept, started)
        own = cell.options.get("dtype", "float64")  # t_error also runs a float64 reference
        compile_s = warm_kernels(cell.algorithm, dict(cell.options), cell.rays["origins"],
                                 dtypes=[own] + (["float64"] if "t_error" in cell.metrics and own != "float64" else []))
        wall0 = time.perf_counter()
        before = self.counters()
        try:
            scene = self.scene(cell.scene)
            opts = self.resolved_options(cell, scene)
            acc, built = self.structure(cell.algorithm, cell.scene, scene, opts)
        except MemoryLimitError as exc:  # refused before allocating: a failed row, the sweep goes on
            return failed_row(cell, str(exc), started, self.context)
        yield 0.0
        ry, metrics = cell.rays, cell.metrics
        seed = cell.scene.seed
        eye = opts.get("eye") if ry["origins"] == "eye" else None
        target = ry.get("target_ci")
        steps_gen = measure_steps(acc, scene, origins=ry["origins"], seed=seed, count=ry.get("count"),
                                  target_ci=target, max_count=ry.get("max_count"), batch=ry.get("batch"),
                                  max_seconds=ry.get("max_seconds"), step_s=step_s, eye=eye, started=wall0,
                                  check=ry.get("check", CHECK), ray_blocks=self.ray_blocks,
                                  marks=self.prefix_counts if self._prefix_on(cell) else ())
        tally = yield from _fractions(steps_gen)
        done, query_s, n_shoots = tally.rays, tally.query_s, tally.shoots
        self.shoots[cell.algorithm] += n_shoots
        self.rays_shot[cell.algorithm] += done
        row = self._row(cell, scene, acc, opts, built, before, started, wall0, done, tally.tests,
                        tally.steps if "steps" in metrics else None, tally.index, query_s, n_shoots, tally.trajectory)
        row["provenance"]["timings"]["compile_s"] = compile_s
        row["time_capped"] = tally.time_capped
        if "t_error" in metrics:
            row.update(self._t_error(cell, scene, acc, opts, seed, eye, done, tally.t, tally.index, query_s))
        if "theory" in metrics:
            row.update(_theory(scene, cell))
        row["counters"]["after"] = self.counters()
        if self._prefix_on(cell) and not (tally.time_capped or tally.cancelled):
            self._keep_prefixes(cell, scene, acc, opts, tally)
        return row

    # -- prefix rows -----------------------------------------------------------------------------
    def _prefix_on(self, cell: Cell) -> bool:
        return bool(self.prefix_counts) and _prefix_ok(cell)

    def _keep_prefixes(self, cell: Cell, scene: Scene, acc, opts: dict, tally) -> None:
        """Keep what the rows of the first m rays of ``cell`` need, for m its ray count and each
        :attr:`prefix_counts` mark passed: the per-ray counters summed up (not the arrays), the query
        seconds, shoots and trajectory up to m, the structure's and scene's facts (not the objects)."""
        from types import SimpleNamespace
        facts = SimpleNamespace(options=dict(acc.options), backend=acc.backend, memory_bytes=int(acc.memory_bytes),
                                build_s=float(acc.build_s))
        view = SimpleNamespace(c=scene.c if cell.scene.kind == "worst" else None, model={"c": scene.model.get("c")},
                               rho=scene.rho, n=scene.n)
        marks = dict(tally.marks)
        marks[tally.rays] = (tally.query_s, tally.shoots, len(tally.trajectory))
        for m, (query_s, shoots, n_traj) in marks.items():
            tests, steps, index = tally.tests[:m], tally.steps[:m], tally.index[:m]
            traj = [e for e in tally.trajectory[:n_traj] if e[0] < m]
            mean, hw = mean_ci(tests)
            traj.append([m, hw / mean if mean > 0 else float("inf"), query_s])
            counts = {"m": m, "tests": (mean, hw), "steps": mean_ci(steps) if "steps" in cell.metrics else None,
                      "hit": _hit_counts(tests, index, m)}
            self._prefixes[_prefix_key(cell, m)] = {"of": cell.key, "acc": facts, "scene": view, "opts": dict(opts),
                                                    "counts": counts, "query_s": query_s, "shoots": shoots,
                                                    "trajectory": traj}
            self._prefixes.move_to_end(_prefix_key(cell, m))
        while len(self._prefixes) > MAX_PREFIXES:
            self._prefixes.popitem(last=False)

    def _prefix_row(self, cell: Cell, kept: dict, started: str) -> dict:
        """The row of ``cell`` from a longer cell's prefix (:meth:`_keep_prefixes`): every number
        as measuring it would give (the same rays on the same structure), no build, no ray shot; its
        query seconds are those the longer cell took for these rays (``timings.prefix_of``: its key;
        ``timings.prefix_shoots``: its intersect calls up to them; the row's own ``shoots``: 0)."""
        wall0 = time.perf_counter()
        before = self.counters()
        c = kept["counts"]
        row = self._row(cell, kept["scene"], kept["acc"], kept["opts"], False, before, started, wall0, c["m"],
                        None, None, None, kept["query_s"], 0, [list(e) for e in kept["trajectory"]], counts=c)
        row["provenance"]["timings"]["compile_s"] = 0.0
        row["provenance"]["timings"]["prefix_of"] = kept["of"]
        row["provenance"]["timings"]["prefix_shoots"] = kept["shoots"]
        row["time_capped"] = False
        if "theory" in cell.metrics:
            row.update(_theory(kept["scene"], cell))
        row["counters"]["after"] = self.counters()
        self.prefix_rows += 1
        return row

    def _unbounded_steps(self, cell: Cell, step_s: float | None = None) -> Iterator[float]:
        """:meth:`cell_steps` on an unbounded scene (:mod:`..measure.unbounded`): the same loop
        (count or target_ci, max_seconds, trajectory) and the same row (:meth:`_row`), plus ``extent``,
        ``horizon``, ``horizon_misses``, ``effects_on`` and, with the ``theory`` metric, the Poisson
        model's E[N_I].  Rays: :func:`..model.unbounded.unbounded_rays` of the cell's seed, drawn once
        for the most the cell may shoot (so a prefix does not depend on where it stops)."""
        from types import SimpleNamespace

        from ..measure.effects import effects_on
        from ..measure.unbounded import FieldStructure, UnboundedError, t_error, theory
        from ..model.spec import make_field
        from ..model.unbounded import unbounded_rays

        started = datetime.now(timezone.utc).isoformat(timespec="seconds")
        wall0 = time.perf_counter()
        before = self.counters()
        sc, ry = cell.scene, cell.rays
        field = make_field(sc)
        try:
            acc = FieldStructure(cell.algorithm, field, cell.options)
        except UnboundedError as exc:  # e.g. an octree whose horizon ball cannot fit: a failed row, the sweep goes on
            return failed_row(cell, str(exc), started, self.context)
        total = int(ry["max_count"] if ry.get("target_ci") else ry["count"])
        rays = unbounded_rays(field, total, origins=ry["origins"], seed=sc.seed)
        yield 0.0
        tally = yield from _fractions(measure_steps(
            acc, None, origins=ry["origins"], seed=sc.seed, count=ry.get("count"), target_ci=ry.get("target_ci"),
            max_count=ry.get("max_count"), batch=ry.get("batch"), max_seconds=ry.get("max_seconds"), step_s=step_s,
            started=wall0, source=lambda a, b: rays[a:b], check=ry.get("check", CHECK)))
        self.shoots[cell.algorithm] += tally.shoots
        self.rays_shot[cell.algorithm] += tally.rays
        view = SimpleNamespace(model={"c": sc.c if sc.c is not None else field.c}, rho=field.rho, n=None, c=field.c)
        row = self._row(cell, view, acc, acc.options, True, before, started, wall0, tally.rays, tally.tests,
                        tally.steps if "steps" in cell.metrics else None, tally.index, tally.query_s, tally.shoots,
                        tally.trajectory)
        row.update(n=None, spheres=None, extent="unbounded", horizon=field.horizon,
                   horizon_misses=int((tally.index < 0).sum()), time_capped=tally.time_capped)
        row["effects_on"] = effects_on(row)
        if "t_error" in cell.metrics:
            row.update(t_error(field, acc, rays[:tally.rays], tally))
        if "theory" in cell.metrics:
            th = theory(cell.algorithm, field, rays.model, acc.options)
            row["theory_N_I"] = th
            row["theory_provocative_N_I"] = th if cell.algorithm == "provocative" else None
        row["counters"]["after"] = self.counters()
        return row

    def measure(self, cell: Cell) -> dict:
        """Run ``cell`` to the end (no stepping) and return its row."""
        return run(self.cell_steps(cell))

    def _row(self, cell, scene, acc, opts, built, before, started, wall0, m, tests, steps, index, query_s,
             n_shoots, traj, counts=None) -> dict:
        """The result row of a measured cell: identity (cell key, algorithm, c [%], rho [1/unit^3], n,
        seed, origins, rays), the options recorded and set, the effects, and the requested metrics.

        ``tests``/``steps``/``index`` are the per-ray counters and hit indices of the ``m`` rays shot
        (N_I and steps as batch-means means with 95 % half-widths, hit rate and N_I of hits and misses),
        ``query_s`` the query seconds, ``built`` whether this call built the structure; memory in bytes,
        times in seconds.  ``counts``: those counters already summed up (a prefix row).  Invariant: a
        row depends on the cell and its rays only (timings aside)."""
        metrics = cell.metrics
        sc = cell.scene
        if self._env is None:
            self._env = environment()
        recorded = {k: v for k, v in acc.options.items()}
        recorded = {k: (list(v) if isinstance(v, tuple) else v) for k, v in recorded.items()}
        effects = {"origins": cell.rays["origins"], "radii": list(sc.radii),
                   "proportions": None if sc.proportions is None else list(sc.proportions), "count": sc.count,
                   "free_eye": sc.free_eye, "extent": sc.extent, "scene_kind": sc.kind, "case": sc.case}
        for key in ("cell_test", "mailbox", "resolution", "dtype"):
            if key in recorded:
                effects[key] = recorded[key]
        row = {"cell": cell.key, **{k: v for k, v in cell.meta.items()}, "algorithm": cell.algorithm,
               "backend": acc.backend,
               "c": float(scene.c if sc.kind == "worst" else scene.model["c"]), "rho": float(scene.rho),
               "n": sc.n, "spheres": scene.n, "seed": sc.seed, "origins": cell.rays["origins"],
               "rays": int(m), "target_ci": cell.rays.get("target_ci"), "options": recorded,
               "set_options": dict(cell.options), "effects": effects}
        if "N_I" in metrics:
            mean, hw = mean_ci(tests) if counts is None else counts["tests"]
            row.update(N_I_mean=mean, N_I_ci95=hw, N_I_rel_hw=hw / mean if mean > 0 else float("inf"))
        if (steps if counts is None else counts["steps"]) is not None:
            smean, shw = mean_ci(steps) if counts is None else counts["steps"]
            row.update(steps_mean=smean, steps_ci95=shw)
        if "hit_rate" in metrics:
            hit_rate, hit_mean, miss_mean = _hit_counts(tests, index, m) if counts is None else counts["hit"]
            row.update(hit_rate=hit_rate, N_I_hit_mean=hit_mean, N_I_miss_mean=miss_mean)
        if "memory" in metrics:
            row.update(memory_bytes=int(acc.memory_bytes), memory_mb=acc.memory_bytes / MIB)
        if "time" in metrics:
            row.update(build_s=float(acc.build_s), query_s=query_s, rays_per_s=m / query_s if query_s > 0 else float("inf"))
        row["trajectory"] = traj
        after = self.counters()
        row["counters"] = {"structure_built": bool(built), "shoots": n_shoots,
                           "structure_builds": after["structure_builds"], "scene_builds": after["scene_builds"],
                           "before": before}
        row["provenance"] = {**{k: v for k, v in self.context.items() if k != "text"}, "seed": sc.seed,
                             "scene": sc.to_dict(), "rays": cell.rays, "options": recorded, "effects": effects,
                             "metrics": list(metrics), "environment": self._env,
                             "timings": {"build_s": float(acc.build_s), "built_in_this_cell": bool(built),
                                         "query_s": query_s, "wall_s": time.perf_counter() - wall0,
                                         "started": started}}
        return row

    def _t_error(self, cell, scene, acc, opts, seed, eye, m, t, index, query_s) -> dict:
        """Largest |t - t_float64| over rays both answer with the same sphere, and the rays whose
        sphere differs, against the same algorithm built with dtype float64 (only for float32)."""
        if opts.get("dtype", "float64") == "float64":
            return {"t_error_max": 0.0, "t_error_rel_max": 0.0, "index_mismatches": 0, "reference_rays_per_s": None}
        ref_opts = dict(opts, dtype="float64")
        ref, _ = self.structure(cell.algorithm, cell.scene, scene, ref_opts)
        # the same rays, in whole blocks (the reference's timing is its own)
        tally = run(measure_steps(ref, scene, origins=cell.rays["origins"], seed=seed, count=m, eye=eye,
                                  ray_blocks=self.ray_blocks))
        ref_s = tally.query_s
        self.shoots[cell.algorithm] += tally.shoots
        rt, ri = tally.t, tally.index
        same = (ri == index) & np.isfinite(rt) & np.isfinite(t)
        err = np.abs(t[same] - rt[same])
        return {"t_error_max": float(err.max()) if err.size else 0.0,
                "t_error_rel_max": float((err / np.maximum(rt[same], 1e-300)).max()) if err.size else 0.0,
                "index_mismatches": int((ri != index).sum()),
                "reference_rays_per_s": m / ref_s if ref_s > 0 else None}

    # -- many cells ------------------------------------------------------------------------------
    def steps(self, cells: Iterable[Cell], *, cancel: Callable[[], bool] | None = None, step_s: float | None = 0.05,
              finished: dict | None = None, on_row: Callable[[dict], None] | None = None) -> Iterator[Progress]:
        """Measure ``cells`` in order, yielding a :class:`Progress` after every step (build or ray
        sub-batch) and after every finished cell; ``finished`` (cell key -> row) are skipped,
        ``on_row`` receives each new row (e.g. to write it), ``cancel()`` true stops between steps."""
        cells = order_cells(list(cells))
        finished = finished or {}
        total = len(cells)
        todo = [c for c in cells if c.key not in finished]
        done = total - len(todo)
        t_start = time.perf_counter()
        # cost weights: rays times a log of n (a crude model, only for the time-left estimate)
        weight = {c.key: _cost(c) for c in todo}
        all_w = sum(weight.values()) or 1.0
        w_done = 0.0
        for cell in todo:
            gen = self.cell_steps(cell, step_s)
            while True:
                if cancel is not None and cancel():
                    gen.close()
                    return
                try:
                    frac = next(gen)
                except StopIteration as stop:
                    row = stop.value
                    break
                f = (w_done + frac * weight[cell.key]) / all_w
                yield Progress(done, total, f, _eta(t_start, f), None, cell.label())
            done += 1
            w_done += weight[cell.key]
            if on_row is not None:
                on_row(row)
            f = w_done / all_w
            yield Progress(done, total, f, _eta(t_start, f), row, cell.label())


MAX_PREFIXES = 4096  # prefix entries kept (a few hundred bytes each)


def _hit_counts(tests: np.ndarray, index: np.ndarray, m: int) -> tuple[float, float, float]:
    """(hit rate, mean N_I of the rays that hit, of those that miss) of the ``m`` rays' per-ray ``tests``
    and hit ``index``: a row's and a kept prefix's, one computation."""
    hit = index >= 0
    return (float(hit.mean()) if m else float("nan"),
            float(tests[hit].mean()) if hit.any() else float("nan"),
            float(tests[~hit].mean()) if (~hit).any() else float("nan"))


def _prefix_ok(cell: Cell) -> bool:
    """Whether ``cell``'s rows can be a prefix or come from one: a fixed ray count (no target, which
    checks every block), a bounded scene, no t_error (it needs the per-ray t)."""
    return (cell.scene.extent != "unbounded" and not cell.rays.get("target_ci") and cell.rays.get("count") is not None
            and "t_error" not in cell.metrics)


def _prefix_key(cell: Cell, count) -> str:
    """The rays and structure of a row: the first ``count`` rays of ``cell``'s origin model and seed (in
    its scene key) on its structure, checked every ``batch`` rays, with its metrics."""
    ry = cell.rays
    return canonical({"structure": cell.structure_key, "origins": ry["origins"], "count": count,
                      "batch": ry.get("batch"), "check": ry.get("check", CHECK), "metrics": list(cell.metrics)})


def explicit_options(algorithm: str, opts: dict) -> dict:
    """``opts`` without the options whose parsed value is ``algorithm``'s default (``workers`` kept):
    the same structure under one key however its options are spelled.  Unparsable options are
    kept as they are (the build names the bad value)."""
    cls = ALGORITHMS.get(algorithm)
    if cls is None:
        return dict(opts)
    spec = cls.all_options()
    try:
        parsed = cls.resolve_options({k: (tuple(v) if isinstance(v, list) else v) for k, v in opts.items()
                                      if k != "workers"})
    except ValueError:
        return dict(opts)
    return {k: v for k, v in opts.items() if k == "workers" or k not in spec or parsed[k] != spec[k].default}


def _fractions(steps):
    """Yield a :func:`..measure.loop.measure_steps` generator's fractions done; return its tally."""
    while True:
        try:
            yield next(steps).fraction
        except StopIteration as stop:
            return stop.value


def failed_row(cell: Cell, reason: str, started: str, context: dict | None = None) -> dict:
    """The row of a cell that could not be measured (e.g. a structure above the memory limit):
    ``failed`` true and its one-line ``error``; no counters, so aggregates and plots skip it."""
    return {"cell": cell.key, **dict(cell.meta), "algorithm": cell.algorithm, "c": cell.scene.c,
            "rho": cell.scene.rho, "n": cell.scene.n, "seed": cell.scene.seed,
            "origins": cell.rays["origins"], "rays": 0, "target_ci": cell.rays.get("target_ci"),
            "options": dict(cell.options), "set_options": dict(cell.options), "failed": True, "error": reason,
            "time_capped": False, "trajectory": [],
            "provenance": {**{k: v for k, v in (context or {}).items() if k != "text"}, "scene": cell.scene.to_dict(),
                           "rays": cell.rays, "started": started}}


def _cost(cell: Cell) -> float:
    m = cell.rays["max_count"] if cell.rays.get("target_ci") else cell.rays["count"]
    return float(m) * (1.0 + np.log1p(cell.scene.n) / 10.0)


def _eta(t_start: float, fraction: float) -> float | None:
    elapsed = time.perf_counter() - t_start
    if fraction <= 0 or elapsed <= 0:
        return None
    return elapsed * (1.0 - fraction) / fraction


def order_cells(cells: list[Cell]) -> list[Cell]:
    """Cells grouped scene by scene, inside a scene structure by structure, inside a structure by
    their rays (origin model), each in order of first appearance: every structure's cells are
    consecutive, so it is built once even with a small cache, and a scene's cells are consecutive, so
    its scene, structures and ray blocks are used while they are kept (a table's effect rows come
    effect by effect: run in that order, each row evicted what the next row on its scene needed)."""
    first: dict = {}
    for i, c in enumerate(cells):
        for k in _order_keys(c):
            first.setdefault(k, i)
    return sorted(cells, key=lambda c: tuple(first[k] for k in _order_keys(c)))


def _order_keys(cell: Cell) -> tuple:
    scene = cell.scene.key()
    return (("scene", scene), ("structure", cell.structure_key),
            ("rays", scene, cell.rays.get("origins"), cell.structure_key))


def _theory(scene: Scene, cell: Cell) -> dict:
    """The provocative algorithm's Poisson-model E[N_I] (eye in free space), for equal radii."""
    radii = cell.scene.radii
    if len(radii) != 1 or cell.scene.kind != "poisson":
        return {"theory_provocative_N_I": None}
    from ..theory import provocative_expected_tests
    return {"theory_provocative_N_I": float(provocative_expected_tests(scene.rho, radii[0]))}


__all__ = ["Progress", "Runner", "environment", "order_cells", "ray_block", "EXECUTION_OPTIONS"]
