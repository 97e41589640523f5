"""The bridge from the scene settings to the core: scene specs, algorithm options, rays and shots.

No algorithm lives here: scenes come from :func:`..core.model.spec.make_scene` of a scene spec,
answers from each algorithm's ``intersect`` (so the numbers are the core's and the command line's),
and every result goes through :mod:`.cache`, keyed by what it depends on. This module does not
import bpy: ``settings`` is any object with the attributes of :class:`.props.RAYCOMPLEX_PG_settings`,
which keeps it testable and fast to import.
"""

from __future__ import annotations

import time

import numpy as np

from ..core import ALGORITHMS, make_rays, random_rays
from ..core.measure import loop
from ..core.measure.loop import check_count, eye_options
from ..core.model.spec import SceneSpec, make_scene
from .cache import CACHE, key


def _numbers(text: str, name: str) -> list[float]:
    try:
        values = [float(x) for x in text.replace(";", ",").split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{name} must be comma-separated numbers, got {name}={text!r}") from None
    if not values:
        raise ValueError(f"{name} must not be empty, got {name}={text!r}")
    return values


# --------------------------------------------------------------------------- scenes
# A scene spec here is the plain data of a :class:`..core.model.spec.SceneSpec` (its ``to_dict()``):
# JSON on the spheres object, and the key of the scene cache.
def poisson_spec(settings) -> dict:
    """The scene spec of the panel's Poisson settings."""
    density = {"c": float(settings.c)} if settings.density == "OCCUPANCY" else {"rho": float(settings.rho)}
    if settings.radius_mode == "MIX":
        radii = {"radii": tuple(_numbers(settings.radii, "radii")),
                 "proportions": tuple(_numbers(settings.proportions, "proportions"))}
    else:
        radii = {"radii": (float(settings.radius),)}
    return SceneSpec(kind="poisson", n=int(settings.n), count=settings.count.lower(), seed=int(settings.seed),
                     origin=tuple(float(v) for v in settings.origin), **density, **radii).to_dict()


def worst_spec(case: str, n: int, seed: int = 0) -> dict:
    """The scene spec of section 2's worst case ``case`` with n spheres."""
    return SceneSpec(kind="worst", case=case, n=int(n), seed=int(seed)).to_dict()


def user_spec(centres: np.ndarray, radii: np.ndarray, name: str) -> dict:
    """A user's scene spec: the collection's name and a digest of its bounding spheres; the scene
    itself is put in the cache (it is not recomputable from the spec alone)."""
    spec = SceneSpec.user(centres, radii, collection=name)
    data = spec.to_dict()
    CACHE.get("scene", key(data), lambda: make_scene(spec), "scene")
    return data


def scene_from_spec(spec: dict, rebuild=None):
    """The core scene of a spec (cached). ``rebuild()`` recomputes a user's scene after eviction."""
    def compute():
        typed = SceneSpec.from_dict(spec)
        if typed.kind == "user":
            if rebuild is None:
                raise ValueError(f"the user scene of collection {typed.collection!r} is no longer cached; "
                                 "run 'Use my scene' again")
            return rebuild()
        return make_scene(typed)

    return CACHE.get("scene", key(spec), compute, "scene")


# --------------------------------------------------------------------------- algorithms
# Algorithms declaring BATCH_ONLY answer bundles of coherent rays; one ray at a time takes them
# 0.05 to 0.4 s: shot when listed.
SHOT_CHUNK = 1 << 17  # naive's spheres per chunk for a single ray (one dense pass up to 131072 spheres)


def algorithm_names(settings) -> list[str]:
    """The algorithms to run: the settings' comma-separated list, or every registered one except
    the bundle algorithms (``BATCH_ONLY`` declared; name them in the list to include them)."""
    text = settings.algorithms.strip()
    if not text:
        return [a for a in sorted(ALGORITHMS) if not ALGORITHMS[a].BATCH_ONLY]
    names = [x.strip() for x in text.split(",") if x.strip()]
    unknown = [x for x in names if x not in ALGORITHMS]
    if unknown:
        raise ValueError(f"unknown algorithm(s) {', '.join(unknown)}; known: {', '.join(sorted(ALGORITHMS))}")
    return names


def algorithm_options(settings, name: str, eye=None) -> dict:
    """Options of ``name`` from the settings (the grid's panel options); the provocative algorithm
    gets the ray's origin as its eye (it answers rays from its eye only, section 5.1)."""
    opts: dict = {}
    if name == "grid":
        opts = {"resolution": settings.grid_resolution, "cell_test": settings.grid_cell_test,
                "mailbox": bool(settings.grid_mailbox)}
        if settings.grid_resolution == "proportional":
            opts["k"] = float(settings.grid_k)
        if settings.grid_resolution == "explicit":
            opts["cells"] = int(settings.grid_cells)
    if eye is not None and ALGORITHMS[name].NEEDS_EYE:
        opts["eye"] = tuple(float(v) for v in eye)
    return opts


def structure(spec: dict, name: str, options: dict, rebuild=None):
    """The built algorithm (cached by scene spec, algorithm and options)."""
    scene = scene_from_spec(spec, rebuild)
    return CACHE.structure(key(spec), name, scene, options)[0]


# --------------------------------------------------------------------------- measurements
def measure_steps(spec: dict, settings, rays: int, seed: int = 0, names=None, origins: str | None = None,
                  rebuild=None):
    """Each algorithm (``names``, default the settings' selection) on the spec's scene with ``rays``
    rays of ``origins`` (each algorithm's default when None), the structure from the cache: a
    generator yielding (algorithm, :class:`..core.measure.loop.Step`) per sub-batch, returning the
    records of ``scripts/sweep.py -- measure`` (same numbers)."""
    scene = scene_from_spec(spec, rebuild)
    check_count(rays)
    out = []
    for name in (algorithm_names(settings) if names is None else names):
        model, eye, options = eye_options(name, scene, origins, None, algorithm_options(settings, name))
        acc = structure(spec, name, options, rebuild)
        gen = loop.measure_steps(acc, scene, origins=model, seed=seed, count=rays, batch=max(rays, 1), eye=eye)
        while True:
            try:
                yield name, next(gen)
            except StopIteration as stop:
                out.append(loop.record(acc, scene, model, seed, stop.value))
                break
    return out


def measure(spec: dict, settings, rays: int, seed: int = 0, names=None, origins: str | None = None,
            rebuild=None) -> list[dict]:
    """:func:`measure_steps` run to its end: one record per algorithm."""
    return loop.run(measure_steps(spec, settings, rays, seed, names, origins, rebuild))


# --------------------------------------------------------------------------- rays and shots
def random_ray(scene, model: str, seed: int):
    """One ray of an origin model (the first ray of ``random_rays(scene, m, model, seed=seed)``)."""
    rays = random_rays(scene, 1, model, seed=seed)
    return rays.origins[0].copy(), rays.directions[0].copy(), int(rays.origin_sphere[0])


def shoot(spec: dict, settings, origin, direction, origin_sphere: int = -1, rebuild=None) -> list[dict]:
    """Shoot one ray with every selected algorithm; one dict per algorithm: N_I (``tests``),
    ``steps``, ``hit`` (sphere index, -1: miss), ``t`` (distance, inf: miss), ``ms`` (query time) and
    ``backend`` (numba or numpy)."""
    rays = make_rays(np.asarray(origin, float)[None], np.asarray(direction, float)[None], [origin_sphere])
    o, d = rays.origins[0].tolist(), rays.directions[0].tolist()
    out = []
    for name in algorithm_names(settings):
        options = algorithm_options(settings, name, eye=o)
        if name == "naive":  # one ray: the whole scene in one chunk (how, never what, it answers)
            options["chunk"] = SHOT_CHUNK
        acc = structure(spec, name, options, rebuild)

        def run(acc=acc):
            start = time.perf_counter()
            hits = acc.intersect(rays)
            ms = 1000.0 * (time.perf_counter() - start)
            return {"algorithm": acc.name, "backend": acc.backend, "tests": int(hits.tests[0]), "steps": int(hits.steps[0]),
                    "hit": int(hits.index[0]), "t": float(hits.t[0]), "ms": ms}

        k = key({"scene": spec, "algorithm": name, "options": options, "ray": [o, d, origin_sphere]})
        out.append(dict(CACHE.get("shot", k, run, f"shoot:{name}")))
    return out
