"""The sweep runner: cells measured with a structure cache, counters, and fine-grained stepping.

A :class:`Runner` builds a scene once per scene setting and a structure once per (scene, algorithm,
options), keeps both in a bounded LRU cache, and builds nothing else (no reference structure unless
the ``t_error`` metric asks for one); its build and shoot counters go into every row.  A cell stops at
its ray count, or below ``target_ci`` (relative 95 % half-width of N_I by batch means,
:func:`stats.mean_ci`) or at ``max_count`` rays, or after ``max_seconds`` (``time_capped`` in its row).
:meth:`Runner.steps` is a generator yielding a :class:`Progress` per build and shot sub-batch.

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

from ..accelerator import ALGORITHMS, MemoryLimitError
from ..model.rays import BLOCK, Rays, ray_block
from ..model.scene import Scene
from ..model.spec import SceneSpec, canonical, make_scene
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


class Runner:
    """Measures cells, keeping scenes and structures in an LRU cache (``max_structures`` entries,
    ``cache_bytes`` of structure memory at most).  ``workers`` overrides the accelerators'
    ``workers`` option unless a cell sets it (1 inside a process pool)."""

    def __init__(self, *, max_structures: int = 6, cache_bytes: int = 1 << 30, max_scenes: int = 3,
                 workers: int | None = None, context: dict | None = None):
        self.max_structures, self.cache_bytes, self.max_scenes = max_structures, cache_bytes, max_scenes
        self.workers = workers
        self.context = dict(context or {})  # provenance of the spec: path, name, sha256, text
        self._scenes: OrderedDict[str, Scene] = OrderedDict()
        self._structures: OrderedDict[str, object] = OrderedDict()
        self.scene_builds = 0
        self.structure_builds: Counter = Counter()
        self.shoots: Counter = Counter()
        self.rays_shot: Counter = Counter()
        self._env = None

    # -- caches ----------------------------------------------------------------------------------
    def counters(self) -> dict:
        return {"scene_builds": self.scene_builds, "structure_builds": dict(self.structure_builds),
                "shoots": dict(self.shoots), "rays_shot": dict(self.rays_shot)}

    def scene(self, sc: SceneSpec) -> Scene:
        key = sc.key()
        if key in self._scenes:
            self._scenes.move_to_end(key)
            return self._scenes[key]
        scene = make_scene(sc)
        self.scene_builds += 1
        self._scenes[key] = scene
        while len(self._scenes) > self.max_scenes:
            self._scenes.popitem(last=False)
        return scene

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
        counted).  Returns (structure, built_now)."""
        key = canonical({"scene": sc.key(), "algorithm": algorithm,
                         "options": {k: v for k, v in opts.items() if k != "workers"}})
        if key in self._structures:
            self._structures.move_to_end(key)
            acc = self._structures[key]
            if "workers" in opts:
                acc.options["workers"] = opts["workers"]
            return acc, False
        build_opts = {k: (tuple(v) if isinstance(v, list) else v) for k, v in opts.items()}
        acc = ALGORITHMS[algorithm](scene, **build_opts)
        self.structure_builds[algorithm] += 1
        self._structures[key] = acc
        while len(self._structures) > 1 and (len(self._structures) > self.max_structures or
                                              sum(a.memory_bytes for a in self._structures.values()) > self.cache_bytes):
            self._structures.popitem(last=False)
        return acc, True

    def clear(self) -> None:
        self._scenes.clear()
        self._structures.clear()

    # -- one cell --------------------------------------------------------------------------------
    def cell_steps(self, cell: Cell, step_s: float | None = None) -> Iterator[float]:
        """Measure ``cell``: a generator yielding the fraction of the cell done after the build and
        after each sub-batch of rays; its return value (StopIteration.value) is the row.
        ``step_s``: target seconds per step (None: whole batches).

        The scene and structure come from the cache; rays come in the fixed blocks of :mod:`rays` (from the
        cell's seed), so N_I does not depend on the sub-batch sizes.  The cell stops at ``rays.count``, or,
        with ``target_ci``, after the first batch whose relative 95 % half-width of N_I (batch means) is at
        most the target (at ``max_count`` rays at most), or after the sub-batch passing ``max_seconds`` of
        wall time (``time_capped``).  The row holds N_I, steps, hit rate, memory [bytes], build and query [s],
        the trajectory (rays, relative half-width, query seconds) and the build/shoot counters before and after."""
        started = datetime.now(timezone.utc).isoformat(timespec="seconds")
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
        target = ry.get("target_ci")
        total = int(ry["max_count"] if target else ry["count"])
        batch = int(ry.get("batch") or BLOCK)
        seed = cell.scene.seed
        eye = opts.get("eye") if ry["origins"] == "eye" else None
        tests = np.zeros(total, np.int64)
        steps = np.zeros(total, np.int64) if "steps" in metrics else None
        index = np.zeros(total, np.int64)
        t_all = np.zeros(total) if "t_error" in metrics else None
        blocks: dict[int, Rays] = {}
        done, query_s, n_shoots, traj, capped = 0, 0.0, 0, [], False
        cap = ry.get("max_seconds")
        sub = batch if step_s is None and cap is None else min(batch, 1024 if step_s else 64)
        next_check = min(batch, total)
        while done < total:
            k = min(sub, next_check - done)
            rays = self._rays(scene, ry["origins"], seed, done, done + k, eye, blocks)
            t0 = time.perf_counter()
            hits = acc.intersect(rays)
            dt = time.perf_counter() - t0
            query_s += dt
            n_shoots += 1
            sl = slice(done, done + k)
            tests[sl], index[sl] = hits.tests, hits.index
            if steps is not None:
                steps[sl] = hits.steps
            if t_all is not None:
                t_all[sl] = hits.t
            done += k
            if step_s is not None and dt > 0:
                sub = int(min(batch, max(256, k * step_s / dt)))
            elif cap is not None and dt > 0:
                sub = int(min(batch, max(256, k * (cap / 20) / dt)))
            if cap is not None and time.perf_counter() - wall0 >= cap and done < total:
                capped = True
                if not traj or traj[-1][0] != done:
                    mean, hw = mean_ci(tests[:done])
                    traj.append([done, hw / mean if mean > 0 else float("inf"), query_s])
                yield done / total
                break
            if done == next_check:
                mean, hw = mean_ci(tests[:done])
                rel = hw / mean if mean > 0 else float("inf")
                traj.append([done, rel, query_s])
                if target and rel <= target:
                    break
                next_check = min(next_check + batch, total)
            yield done / total
        self.shoots[cell.algorithm] += n_shoots
        self.rays_shot[cell.algorithm] += done
        row = self._row(cell, scene, acc, opts, built, before, started, wall0, done, tests[:done],
                        None if steps is None else steps[:done], index[:done], query_s, n_shoots, traj)
        row["time_capped"] = capped
        if "t_error" in metrics:
            row.update(self._t_error(cell, scene, acc, opts, seed, eye, done, t_all[:done], index[:done], query_s))
        if "theory" in metrics:
            row.update(_theory(scene, cell))
        row["counters"]["after"] = self.counters()
        return row

    def measure(self, cell: Cell) -> dict:
        """Run ``cell`` to the end (no stepping) and return its row."""
        gen = self.cell_steps(cell)
        while True:
            try:
                next(gen)
            except StopIteration as stop:
                return stop.value

    def _rays(self, scene, model, seed, a, b, eye, blocks) -> Rays:
        parts = []
        for blk in range(a // BLOCK, (b - 1) // BLOCK + 1):
            if blk not in blocks:
                blocks.clear()  # rays are consumed in order: keep one block
                blocks[blk] = ray_block(scene, model, seed, blk, eye)
            lo, hi = max(a - blk * BLOCK, 0), min(b - blk * BLOCK, BLOCK)
            parts.append(blocks[blk][lo:hi])
        if len(parts) == 1:
            return parts[0]
        return Rays(np.concatenate([p.origins for p in parts]), np.concatenate([p.directions for p in parts]),
                    np.concatenate([p.origin_sphere for p in parts]), model, parts[0].eye)

    def _row(self, cell, scene, acc, opts, built, before, started, wall0, m, tests, steps, index, query_s,
             n_shoots, traj) -> dict:
        """The result row of a measured cell: identity (cell key, algorithm, c [%], rho [1/unit^3], n,
        seed, origins, rays), the options recorded and set, the effects, and the requested metrics.

        ``tests``/``steps``/``index`` are the per-ray counters and hit indices of the ``m`` rays shot
        (N_I and steps as batch-means means with 95 % half-widths, hit rate and N_I of hits and misses),
        ``query_s`` the query seconds, ``built`` whether this call built the structure; memory in bytes,
        times in seconds.  Invariant: a row depends on the cell and its rays only (timings aside)."""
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
               "c": float(scene.c if sc.kind == "worst" else scene.model["c"]), "rho": float(scene.rho),
               "n": sc.n, "spheres": scene.n, "seed": sc.seed, "origins": cell.rays["origins"],
               "rays": int(m), "target_ci": cell.rays.get("target_ci"), "options": recorded,
               "set_options": dict(cell.options), "effects": effects}
        if "N_I" in metrics:
            mean, hw = mean_ci(tests)
            row.update(N_I_mean=mean, N_I_ci95=hw, N_I_rel_hw=hw / mean if mean > 0 else float("inf"))
        if steps is not None:
            smean, shw = mean_ci(steps)
            row.update(steps_mean=smean, steps_ci95=shw)
        if "hit_rate" in metrics:
            hit = index >= 0
            row.update(hit_rate=float(hit.mean()) if m else float("nan"),
                       N_I_hit_mean=float(tests[hit].mean()) if hit.any() else float("nan"),
                       N_I_miss_mean=float(tests[~hit].mean()) if (~hit).any() else float("nan"))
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
        blocks: dict[int, Rays] = {}
        t0 = time.perf_counter()
        parts = [ref.intersect(self._rays(scene, cell.rays["origins"], seed, a, min(a + BLOCK, m), eye, blocks))
                 for a in range(0, m, BLOCK)]
        ref_s = time.perf_counter() - t0
        self.shoots[cell.algorithm] += len(parts)
        rt = np.concatenate([p.t for p in parts]) if parts else np.zeros(0)
        ri = np.concatenate([p.index for p in parts]) if parts else np.zeros(0, np.int64)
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
    """Cells sharing a structure made consecutive (first appearance order), so each structure is
    built once even with a small cache."""
    first: dict[str, int] = {}
    for i, c in enumerate(cells):
        first.setdefault(c.structure_key, i)
    return sorted(cells, key=lambda c: first[c.structure_key])


def _theory(scene: Scene, cell: Cell) -> dict:
    """The provocative algorithm's Poisson-model E[N_I] (eye in free space), for equal radii."""
    radii = cell.scene.radii
    if len(radii) != 1 or cell.scene.kind != "poisson":
        return {"theory_provocative_N_I": None}
    from ..theory import provocative_expected_tests
    return {"theory_provocative_N_I": float(provocative_expected_tests(scene.rho, radii[0]))}


__all__ = ["Progress", "Runner", "environment", "order_cells", "ray_block", "EXECUTION_OPTIONS"]
