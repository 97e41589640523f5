"""One measurement: build an algorithm on a scene, shoot rays, and summarise the counters.

The record is the stable interface of ``scripts/sweep.py -- measure --format json``: the keys in
:data:`RECORD_KEYS` are always present.  Means come with 95 % half-widths from :mod:`stats`.
"""
from __future__ import annotations

import time

import numpy as np

from ..accelerator import build
from ..model.rays import random_rays
from ..model.scene import Scene, poisson_scene
from .stats import mean_ci

RECORD_KEYS = ("algorithm", "options", "origins", "c", "rho", "r", "n", "rays", "seed", "N_I_mean", "N_I_ci95",
               "steps_mean", "hit_rate", "memory_bytes", "build_s", "query_s", "rays_per_s")


def measure(algorithm: str, scene: Scene, *, rays: int, origins: str | None = None, seed: int = 0, eye=None,
            **options) -> dict:
    """Build ``algorithm`` on ``scene``, shoot ``rays`` rays of origin model ``origins`` (the
    algorithm's default when None) and return the record (see :data:`RECORD_KEYS`)."""
    from ..accelerator import ALGORITHMS

    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; known: {', '.join(sorted(ALGORITHMS))}")
    model = origins or ALGORITHMS[algorithm].DEFAULT_ORIGINS
    batch = random_rays(scene, rays, model, seed=seed, eye=eye)
    if model == "eye" and "eye" in ALGORITHMS[algorithm].all_options() and options.get("eye") is None:
        options["eye"] = tuple(batch.eye.tolist())
    acc = build(algorithm, scene, **options)
    start = time.perf_counter()
    hits = acc.intersect(batch)
    query_s = time.perf_counter() - start
    ni_mean, ni_ci = mean_ci(hits.tests)
    radii = scene.model.get("radii", sorted(set(scene.radii.tolist()))[:8])
    return {
        "algorithm": algorithm,
        "options": dict(acc.options),
        "origins": model,
        "c": scene.c if scene.model.get("kind") != "poisson" else scene.model["c"],
        "rho": scene.rho,
        "r": radii[0] if len(radii) == 1 else radii,
        "proportions": scene.model.get("proportions"),
        "count": scene.model.get("count"),
        "n": scene.n,
        "rays": len(batch),
        "seed": seed,
        "N_I_mean": ni_mean,
        "N_I_ci95": ni_ci,
        "steps_mean": float(hits.steps.mean()) if len(batch) else float("nan"),
        "hit_rate": float(np.mean(hits.index >= 0)) if len(batch) else float("nan"),
        "memory_bytes": acc.memory_bytes,
        "build_s": acc.build_s,
        "query_s": query_s,
        "rays_per_s": len(batch) / query_s if query_s > 0 else float("inf"),
    }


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
