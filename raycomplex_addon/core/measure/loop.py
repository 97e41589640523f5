"""The measure loop: shoot rays at a built structure in blocks and summarise the counters.

:func:`measure_steps` is the one loop (the CLI, the sweep runner, the Blender layer, the peers
benchmark and the worst-case report step it): rays come in the prefix-stable blocks of
:mod:`..model.rays`, N_I, steps, hits and t accumulate per ray, and after every ``batch`` rays (with
``target_ci``: every :data:`CHECK` rays, so a run stops within a few per cent of its target) the
relative 95 % half-width of N_I (batch means, :func:`.stats.mean_ci`) is checked against
``target_ci``; a time cap and a cancel flag stop it between sub-batches.  It yields a :class:`Step`
after every sub-batch and returns a :class:`Tally`.  :func:`measure` runs it to the end and returns
the record, the stable interface of ``scripts/sweep.py -- measure --format json``
(:data:`RECORD_KEYS` always present).  Invariant: every number but the timings depends on the
scene, the structure, the origin model and the seed only, never on the block or sub-batch sizes.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from ..accelerator import ALGORITHMS, Accelerator, build
from ..model.rays import BLOCK, Rays, random_rays, ray_block
from ..model.scene import Scene, poisson_scene
from .stats import mean_ci, prefix_mean_ci

RECORD_KEYS = ("algorithm", "backend", "options", "origins", "c", "rho", "r", "n", "rays", "seed", "N_I_mean", "N_I_ci95",
               "steps_mean", "hit_rate", "memory_bytes", "build_s", "query_s", "rays_per_s")
# rays between two checks of target_ci: the half-width shrinks like 1/sqrt(rays), so past ~20,000 rays
# one more check block moves it by under 10 %; a 65,536-ray batch would overshoot small targets 2-4x
CHECK = 4096


@dataclass
class Step:
    """Where a measurement stands: ``done`` of at most ``total`` rays, ``query_s`` [s] so far, and the
    relative half-width of N_I at the last check (None before the first)."""

    done: int
    total: int
    query_s: float
    rel_hw: float | None

    @property
    def fraction(self) -> float:
        return self.done / self.total if self.total else 1.0


@dataclass
class Tally:
    """What a measurement shot: per-ray ``tests`` (N_I), ``steps``, ``index`` (-1: miss) and ``t`` of the
    ``rays`` rays shot, ``query_s`` [s], ``shoots`` (intersect calls), the ``trajectory`` [rays,
    relative half-width, query s] at each check, and why it stopped early (``time_capped``, ``cancelled``)."""

    tests: np.ndarray
    steps: np.ndarray
    index: np.ndarray
    t: np.ndarray
    query_s: float = 0.0
    shoots: int = 0
    trajectory: list = field(default_factory=list)
    time_capped: bool = False
    cancelled: bool = False
    marks: dict = field(default_factory=dict)  # ray count of a mark -> (query_s, shoots, trajectory entries) there

    @property
    def rays(self) -> int:
        return int(self.tests.size)


class RayBlocks:
    """Ray blocks kept across measurements: the same blocks (scene, origin model, seed, eye, block)
    are drawn once, so rows sharing a scene and rays (a table's protocols on one row, an effect row
    of 10^5 rays after its table's row of 10^6, a float32 cell and its float64 reference) do not
    draw them again ('outside' origins cost ~0.01-0.02 CPU-s a block by compiled rejection, 0.1-0.2
    in NumPy).  A block is kept at the largest size drawn; a shorter request is its prefix (blocks
    are prefix-stable: :func:`ray_block`), a longer one draws it again.  A least-recently-used store of at most ``max_bytes`` of ray arrays
    (default :data:`RAY_BLOCK_BYTES`; ~3.5 MB a full block) and ``max_blocks`` blocks (None: no
    count bound; the newest block is always kept); ``draws`` and ``hits`` count.  The arrays are
    shared, so nobody writes into rays (the algorithms do not: --quick ran with them read-only; they
    are not kept read-only because numba compiles every kernel again for read-only array types)."""

    def __init__(self, max_blocks: int | None = None, max_bytes: int | None = None):
        from collections import OrderedDict
        self.max_blocks = None if max_blocks is None else int(max_blocks)
        self.max_bytes = RAY_BLOCK_BYTES if max_bytes is None else int(max_bytes)
        self._store: OrderedDict = OrderedDict()
        self.draws = self.hits = 0
        self.nbytes = 0

    def get(self, scene: Scene, model: str, seed: int, blk: int, eye, size: int) -> Rays:
        at = None if eye is None else tuple(np.asarray(eye, dtype=float).ravel().tolist())
        key = (id(scene), model, int(seed), blk, at)
        kept = self._store.get(key)
        if kept is not None and kept[0] is scene and len(kept[1]) >= size:  # the same object (an id may be reused)
            self._store.move_to_end(key)
            self.hits += 1
            return kept[1] if len(kept[1]) == size else kept[1][:size]
        rays = ray_block(scene, model, seed, blk, eye, size)
        self.draws += 1
        if kept is not None:
            self.nbytes -= _nbytes(self._store.pop(key)[1])
        self._store[key] = (scene, rays)
        self.nbytes += _nbytes(rays)
        while len(self._store) > 1 and (self.nbytes > self.max_bytes or
                                        (self.max_blocks is not None and len(self._store) > self.max_blocks)):
            self.nbytes -= _nbytes(self._store.popitem(last=False)[1][1])
        return rays

    def __len__(self) -> int:
        return len(self._store)


RAY_BLOCK_BYTES = 160 << 20  # ~45 full blocks: a 10^6-ray row's 16 blocks for three origin models of one scene


def _nbytes(rays: Rays) -> int:
    return int(rays.origins.nbytes + rays.directions.nbytes + rays.origin_sphere.nbytes)


def ray_span(scene: Scene, model: str, seed: int, a: int, b: int, eye=None, blocks: RayBlocks | None = None,
             limit: int | None = None) -> Rays:
    """Rays ``a`` to ``b`` of :func:`..model.rays.random_rays` (the same rays), drawn block by block
    from ``blocks`` (a :class:`RayBlocks` shared across measurements; None: a store of one block, the
    rays being consumed in order); no block is drawn beyond ray ``limit`` (blocks are prefix-stable,
    so this changes no ray)."""
    blocks = RayBlocks(max_blocks=1) if blocks is None else blocks
    parts = []
    for blk in range(a // BLOCK, (b - 1) // BLOCK + 1):
        size = BLOCK if limit is None else min(BLOCK, max(limit, b) - blk * BLOCK)
        parts.append(blocks.get(scene, model, seed, blk, eye, size)[max(a - blk * BLOCK, 0):min(b - blk * BLOCK, BLOCK)])
    if len(parts) == 1:
        return parts[0]
    return Rays(np.concatenate([p.origins for p in parts]), np.concatenate([p.directions for p in parts]),
                np.concatenate([p.origin_sphere for p in parts]), model, parts[0].eye)


def measure_steps(acc: Accelerator, scene: Scene, *, origins: str, seed: int, count: int, target_ci: float | None = None,
                  max_count: int | None = None, batch: int | None = BLOCK, max_seconds: float | None = None,
                  step_s: float | None = None, eye=None, cancel: Callable[[], bool] | None = None,
                  started: float | None = None, source: Callable[[int, int], Rays] | None = None,
                  check: int = CHECK, ray_blocks: RayBlocks | None = None, marks=()) -> Iterator[Step]:
    """Shoot rays of model ``origins`` (seed ``seed``; ``source(a, b)`` instead gives rays a to b)
    at ``acc``: ``count`` rays, or with ``target_ci`` up to ``max_count`` rays, stopping after the
    first check (every ``min(batch, check)`` rays) whose relative half-width of N_I is at most ``target_ci``;
    or after the sub-batch passing ``max_seconds`` of wall time since ``started`` (``time_capped``);
    or when ``cancel()`` is true before a sub-batch.  Sub-batches: whole batches, or sized to take
    about ``step_s`` seconds (or a twentieth of the cap).  Yields a :class:`Step` per sub-batch
    (none after the one meeting the target); returns the :class:`Tally` (StopIteration.value).
    ``ray_blocks``: the blocks are taken from (and kept in) it, else drawn for this call alone.
    ``marks``: ray counts where a sub-batch ends, whose (query seconds, shoots, trajectory entries)
    so far are in ``Tally.marks`` (a shorter row on the same rays is the prefix up to a mark: the
    runner's prefix rows); no number changes, the sub-batches only split there."""
    wall0 = time.perf_counter() if started is None else started
    total = int(max_count if target_ci else count)
    batch = int(batch or BLOCK)
    if target_ci:  # the stop is checked per block, not per batch (the per-ray counters do not change)
        batch = max(1, min(batch, int(check)))
    blocks = RayBlocks(max_blocks=1) if ray_blocks is None else ray_blocks
    shoot = source or (lambda a, b: ray_span(scene, origins, seed, a, b, eye, blocks, total))
    tests, steps, index, t = (np.zeros(total, np.int64), np.zeros(total, np.int64), np.zeros(total, np.int64),
                              np.zeros(total))
    tally = Tally(tests, steps, index, t)
    csum = np.zeros(total + 1, np.int64)  # running sums of N_I: a check costs O(batches), not O(rays so far)
    done, rel = 0, None
    sub = batch if step_s is None and max_seconds is None else min(batch, 1024 if step_s else 64)
    next_check = min(batch, total)
    pending = sorted({int(x) for x in marks if 0 < int(x) <= total})

    def check():
        mean, hw = prefix_mean_ci(csum, done)
        r = hw / mean if mean > 0 else float("inf")
        tally.trajectory.append([done, r, tally.query_s])
        return r

    while done < total:
        if cancel is not None and cancel():
            tally.cancelled = True
            break
        k = min(sub, next_check - done, (pending[0] if pending else total) - done)
        rays = shoot(done, done + k)
        t0 = time.perf_counter()
        hits = acc.intersect(rays)
        dt = time.perf_counter() - t0
        tally.query_s += dt
        tally.shoots += 1
        sl = slice(done, done + k)
        tests[sl], steps[sl], index[sl], t[sl] = hits.tests, hits.steps, hits.index, hits.t
        np.cumsum(tests[sl], out=csum[done + 1:done + k + 1])
        csum[done + 1:done + k + 1] += csum[done]
        done += k
        if pending and done == pending[0]:
            tally.marks[pending.pop(0)] = (tally.query_s, tally.shoots, len(tally.trajectory))
        if step_s is not None and dt > 0:
            sub = int(min(batch, max(256, k * step_s / dt)))
        elif max_seconds is not None and dt > 0:
            sub = int(min(batch, max(256, k * (max_seconds / 20) / dt)))
        if max_seconds is not None and time.perf_counter() - wall0 >= max_seconds and done < total:
            tally.time_capped = True
            if not tally.trajectory or tally.trajectory[-1][0] != done:
                rel = check()
            yield Step(done, total, tally.query_s, rel)
            break
        if done == next_check:
            rel = check()
            if target_ci and rel <= target_ci:
                break
            next_check = min(next_check + batch, total)
        yield Step(done, total, tally.query_s, rel)
    tally.tests, tally.steps, tally.index, tally.t = tests[:done], steps[:done], index[:done], t[:done]
    return tally


def run(steps: Iterator):
    """Step a generator to its end and return its return value (a :func:`measure_steps` generator:
    its :class:`Tally`)."""
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return stop.value


def eye_options(algorithm: str, scene: Scene, origins: str | None, eye, options: dict) -> tuple[str, object, dict]:
    """The origin model (the algorithm's default when None), the eye of the rays (validated; the
    cube's centre by default) and the options with an eye-built algorithm's ``eye`` set to it."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; known: {', '.join(sorted(ALGORITHMS))}")
    model = origins or ALGORITHMS[algorithm].DEFAULT_ORIGINS
    eye_pt = random_rays(scene, 0, model, eye=eye).eye  # validates the model and the eye, draws nothing
    options = dict(options)
    if model == "eye" and "eye" in ALGORITHMS[algorithm].all_options() and options.get("eye") is None:
        options["eye"] = tuple(eye_pt.tolist())
    return model, eye_pt, options


def measure(algorithm: str, scene: Scene, *, rays: int, origins: str | None = None, seed: int = 0, eye=None,
            target_ci: float | None = None, **options) -> dict:
    """Build ``algorithm`` on ``scene``, shoot ``rays`` rays of origin model ``origins`` (the
    algorithm's default when None) and return the record (see :data:`RECORD_KEYS`); with
    ``target_ci``, rays until the relative 95 % half-width of N_I is at most it (``rays`` at most)."""
    model, eye_pt, options = eye_options(algorithm, scene, origins, eye, options)
    check_count(rays)
    check_target(target_ci)
    acc = build(algorithm, scene, **options)
    return measure_structure(acc, scene, rays=rays, origins=model, seed=seed, eye=eye_pt, target_ci=target_ci)


def measure_structure(acc: Accelerator, scene: Scene, *, rays: int, origins: str, seed: int = 0, eye=None,
                      target_ci: float | None = None) -> dict:
    """The record of ``rays`` rays shot at a built (e.g. cached) structure, in one block; with
    ``target_ci``, checked every :data:`CHECK` rays and stopped at the first check meeting it (the
    record's ``rays`` are the rays it took, ``target_ci`` the target)."""
    check_count(rays)
    check_target(target_ci)
    tally = run(measure_steps(acc, scene, origins=origins, seed=seed, count=rays, batch=max(rays, 1), eye=eye,
                              target_ci=target_ci, max_count=rays))
    rec = record(acc, scene, origins, seed, tally)
    if target_ci is not None:
        rec["target_ci"] = target_ci
    return rec


def label(algorithm: str, options: dict, origins: str) -> str:
    """A readable series name: the algorithm, the options that differ from their defaults, the rays."""
    spec = ALGORITHMS[algorithm].all_options()
    changed = [f"{k}={v}" for k, v in sorted(options.items())
               if k in spec and k not in ("eye", "workers", "block") and v != spec[k].default]
    return " ".join([algorithm] + ([", ".join(changed)] if changed else []) + [f"({origins} rays)"])


def check_target(target) -> None:
    """A target relative half-width is None or a number in (0, 1) (NaN fails too)."""
    if target is not None and (isinstance(target, bool) or not isinstance(target, (int, float, np.floating))
                               or not 0 < target < 1):
        raise ValueError(f"target_ci must be a relative half-width in (0, 1), got {target!r}")


def record(acc: Accelerator, scene: Scene, origins: str, seed: int, tally: Tally) -> dict:
    """The record (:data:`RECORD_KEYS`) of a measurement: means with 95 % half-widths (batch means)."""
    m = tally.rays
    ni_mean, ni_ci = mean_ci(tally.tests)
    radii = scene.model.get("radii", sorted(set(scene.radii.tolist()))[:8])
    q = tally.query_s
    return {
        "algorithm": acc.name,
        "backend": acc.backend,
        "options": dict(acc.options),
        "origins": origins,
        "c": scene.c if scene.model.get("kind") != "poisson" else scene.model["c"],
        "rho": scene.rho,
        "r": radii[0] if len(radii) == 1 else radii,
        "proportions": scene.model.get("proportions"),
        "count": scene.model.get("count"),
        "n": scene.n,
        "rays": m,
        "seed": seed,
        "N_I_mean": ni_mean,
        "N_I_ci95": ni_ci,
        "steps_mean": float(tally.steps.mean()) if m else float("nan"),
        "hit_rate": float(np.mean(tally.index >= 0)) if m else float("nan"),
        "memory_bytes": acc.memory_bytes,
        "build_s": acc.build_s,
        "query_s": q,
        "rays_per_s": m / q if q > 0 else (float("inf") if m else 0.0),
    }


def check_count(m) -> None:
    """A ray count is a non-negative integer (the message of :func:`..model.rays.random_rays`)."""
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 0:
        raise ValueError(f"ray count must be a non-negative integer, got {m!r}")


def measure_poisson(algorithm: str, *, c: float, n: int, rays: int, seed: int = 0, r: float = 1.0, radii=None,
                    proportions=None, count: str = "fixed", origins: str | None = None, eye=None,
                    free_eye: bool = False, **options) -> dict:
    """:func:`measure` on a Poisson scene drawn from the same seed (scene and rays independent of
    the algorithm, so records of different algorithms with one seed are paired ray for ray)."""
    scene = poisson_scene(n=n, c=c, r=r, radii=radii, proportions=proportions, count=count, seed=seed)
    if free_eye:  # condition on the eye in free space, as the provocative analysis does
        scene = scene.without_spheres_containing(scene.centre if eye is None else eye)
    rec = measure(algorithm, scene, rays=rays, origins=origins, seed=seed, eye=eye, **options)
    rec["free_eye"] = bool(free_eye)
    return rec
