"""One interface for every ray-shooting algorithm (pbrt's Primitive/Aggregate split, in NumPy).

An algorithm is built once from a scene and options (``build``), then answers batches of rays
(``intersect``) with a :class:`Hits`: first-hit distance, sphere index (-1 for a miss) and the two
per-ray counters the paper measures, N_I (ray-sphere intersection tests) and traversal steps.  The
structure reports its own memory (bytes of the arrays it keeps) and its build time [s].

Counters are part of the answer, not of the logic: an algorithm returns them, and statistics over
them live in :mod:`measure`.  Batches are split into blocks answered in a thread pool (NumPy
releases the GIL in its loops and in BLAS), so every algorithm uses all cores the same way.
"""
from __future__ import annotations

import os
import time
from abc import ABC, abstractmethod
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .model.rays import Rays
from .model.scene import Scene

ALGORITHMS: dict[str, type["Accelerator"]] = {}


@dataclass(frozen=True)
class Option:
    """A build option: its default, its type (a callable parsing a CLI string) and what it does."""

    default: Any
    type: Any
    help: str
    choices: tuple | None = None


@dataclass(eq=False)
class Hits:
    """Answers for m rays: ``t`` (m,) first-hit distance (inf: miss), ``index`` (m,) sphere (-1: miss),
    ``tests`` (m,) N_I, the ray-sphere tests the algorithm makes, ``steps`` (m,) traversal steps."""

    t: np.ndarray
    index: np.ndarray
    tests: np.ndarray
    steps: np.ndarray

    @classmethod
    def empty(cls, m: int) -> "Hits":
        return cls(np.full(m, np.inf), np.full(m, -1, np.int64), np.zeros(m, np.int64), np.zeros(m, np.int64))

    @classmethod
    def concat(cls, parts: list["Hits"]) -> "Hits":
        if not parts:
            return cls.empty(0)
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("t", "index", "tests", "steps")))


def register(cls):
    """Class decorator adding an algorithm to :data:`ALGORITHMS` under ``cls.name``."""
    ALGORITHMS[cls.name] = cls
    return cls


def build(name: str, scene: Scene, **options) -> "Accelerator":
    """Build algorithm ``name`` (see :data:`ALGORITHMS`) on ``scene`` with ``options``."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(sorted(ALGORITHMS))}")
    return ALGORITHMS[name](scene, **options)


class Accelerator(ABC):
    """Base class: subclasses set ``name``, ``OPTIONS``, and implement ``_build`` and ``_intersect``.

    Options common to all: ``dtype`` ("float64" or "float32", the kernel's precision), ``workers``
    (threads; 0 = all cores) and ``block`` (rays per block)."""

    name: ClassVar[str] = ""
    OPTIONS: ClassVar[dict[str, Option]] = {}
    COMMON: ClassVar[dict[str, Option]] = {
        "dtype": Option("float64", str, "precision of the ray-sphere kernel", ("float64", "float32")),
        "workers": Option(0, int, "threads answering ray blocks (0: all cores)"),
        "block": Option(2048, int, "rays per block"),
    }
    DEFAULT_ORIGINS: ClassVar[str] = "volume"

    def __init__(self, scene: Scene, **options):
        self.scene = scene
        self.options = self._resolve(options)
        self.dtype = np.dtype(self.options["dtype"]).type
        self._load_libraries()  # outside the build timer: a first import of scipy is not build work
        start = time.perf_counter()
        self._build()
        self.build_s = time.perf_counter() - start

    @classmethod
    def all_options(cls) -> dict[str, Option]:
        return {**cls.COMMON, **cls.OPTIONS}

    def _resolve(self, options: dict) -> dict:
        spec = self.all_options()
        unknown = set(options) - set(spec)
        if unknown:
            raise ValueError(f"unknown option(s) for {self.name}: {', '.join(sorted(unknown))}; known: {', '.join(spec)}")
        out = {}
        for key, opt in spec.items():
            value = options.get(key, opt.default)
            if opt.choices is not None and value not in opt.choices:
                raise ValueError(f"{self.name} option {key} must be one of {opt.choices}, got {value!r}")
            out[key] = value
        for key in ("workers", "block"):
            if not isinstance(out[key], (int, np.integer)) or out[key] < (0 if key == "workers" else 1):
                raise ValueError(f"option {key} must be a {'non-negative' if key == 'workers' else 'positive'} integer, got {out[key]!r}")
        return out

    # -- the interface ---------------------------------------------------------------------------
    @property
    def memory_bytes(self) -> int:
        """Bytes of the arrays the structure keeps (not the scene, not the rays)."""
        return int(sum(a.nbytes for a in self._structure_arrays()))

    def intersect(self, rays: Rays) -> Hits:
        """First hits of ``rays``, with per-ray N_I and steps; blocks of rays answered in parallel."""
        self._check_rays(rays)
        m, block = len(rays), int(self.options["block"])
        if m == 0:
            return Hits.empty(0)
        spans = [slice(s, min(s + block, m)) for s in range(0, m, block)]
        workers = int(self.options["workers"]) or (os.cpu_count() or 1)
        if workers == 1 or len(spans) == 1:
            return Hits.concat([self._intersect(rays[s]) for s in spans])
        with ThreadPoolExecutor(max_workers=min(workers, len(spans))) as pool:
            return Hits.concat(list(pool.map(lambda s: self._intersect(rays[s]), spans)))

    def info(self) -> dict:
        return {"algorithm": self.name, "options": dict(self.options), "memory_bytes": self.memory_bytes, "build_s": self.build_s}

    # -- for subclasses --------------------------------------------------------------------------
    def _load_libraries(self) -> None:
        """Import optional libraries the build needs (a clear ImportError if one is missing)."""

    def _build(self) -> None:
        pass

    def _structure_arrays(self) -> list[np.ndarray]:
        return []

    def _check_rays(self, rays: Rays) -> None:
        if np.any(rays.origin_sphere >= self.scene.n):
            i = int(np.argmax(rays.origin_sphere >= self.scene.n))
            raise ValueError(f"ray {i} leaves sphere {int(rays.origin_sphere[i])}, but the scene has {self.scene.n} spheres")

    @abstractmethod
    def _intersect(self, rays: Rays) -> Hits:
        """Answer one block of rays (called from worker threads: no shared mutable state)."""
