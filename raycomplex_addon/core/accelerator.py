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

import copy
import math
import os
import time
from abc import ABC, abstractmethod
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from . import memory
from .jit import runtime as jit_runtime
from .memory import MemoryLimitError
from .model.rays import ORIGIN_MODELS, Rays, make_rays
from .model.scene import Scene

ALGORITHMS: dict[str, type["Accelerator"]] = {}


class OptionError(ValueError):
    """A bad option value: one line naming the algorithm, the option, the value and what is allowed
    (``detail``: the "must be ..." part alone)."""

    def __init__(self, message: str, detail: str | None = None):
        super().__init__(message)
        self.detail = detail or message


# -- the option vocabulary: parsers taking a CLI string or a Python (TOML) value ----------------------
# Each parser returns the parsed value or raises ValueError(what is allowed); Option.parse adds the
# algorithm, the option and the value.  ``allowed`` says the range in the messages and in --help.
class Parser(ABC):
    allowed = "a value"
    choices = None

    @abstractmethod
    def __call__(self, v):
        """The parsed value of ``v`` (a CLI string or a Python value), or ValueError(what is allowed)."""

    def __repr__(self) -> str:
        return f"<{self.allowed}>"


class Integer(Parser):
    """An integer in [lo, hi] (hi None: no upper bound); CLI strings like "16"; no bool, no float."""

    def __init__(self, lo: int, hi: int | None = None):
        self.lo, self.hi = lo, hi
        self.allowed = f"an integer >= {lo}" if hi is None else f"an integer in [{lo}, {hi}]"

    def __call__(self, v):
        if isinstance(v, str):
            try:
                v = int(v.strip())
            except ValueError:
                raise ValueError(self.allowed) from None
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise ValueError(self.allowed)
        if v < self.lo or (self.hi is not None and v > self.hi):
            raise ValueError(f"{self.allowed} (out of range)")
        return int(v)


class Number(Parser):
    """A real number in [lo, hi] (``open``: lo excluded); NaN refused, inf only with ``inf=True``."""

    # parallel to Integer above (range text, string parsing, type and range checks): the rules differ
    def __init__(self, lo: float, hi: float | None = None, *, open_lo: bool = False, inf: bool = False):
        self.lo, self.hi, self.open_lo, self.inf = lo, hi, open_lo, inf
        low = f"> {lo:g}" if open_lo else f">= {lo:g}"
        self.allowed = (f"a finite number {low}" if hi is None else
                        f"a number in {'(' if open_lo else '['}{lo:g}, {hi:g}]")
        if inf:
            self.allowed = self.allowed.replace("a finite number", "a number") + " (inf allowed)"

    def __call__(self, v):
        if isinstance(v, str):
            try:
                v = float(v.strip())
            except ValueError:
                raise ValueError(self.allowed) from None
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ValueError(self.allowed)
        v = float(v)
        if math.isnan(v) or (math.isinf(v) and not (self.inf and v > 0)):
            raise ValueError(self.allowed)
        if v < self.lo or (self.open_lo and v == self.lo) or (self.hi is not None and v > self.hi):
            raise ValueError(f"{self.allowed} (out of range)")
        return v


class Boolean(Parser):
    """True or false, strictly: Python/TOML booleans, CLI strings "true"/"false" (any case)."""

    allowed = "true or false"

    def __call__(self, v):
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
        if isinstance(v, str) and v.strip().lower() in ("true", "false"):
            return v.strip().lower() == "true"
        raise ValueError(self.allowed)


class Choice(Parser):
    """One of a few strings."""

    def __init__(self, *values: str):
        self.choices = tuple(values)
        self.allowed = "one of " + ", ".join(values)

    def __call__(self, v):
        if not isinstance(v, str) or v not in self.choices:
            raise ValueError(self.allowed)
        return v


class Point(Parser):
    """A point x,y,z: a CLI string "x,y,z" or three finite numbers."""

    allowed = "three finite numbers x,y,z"

    def __call__(self, v):
        if isinstance(v, str):
            try:
                v = [float(x) for x in v.split(",")]
            except ValueError:
                raise ValueError(self.allowed) from None
        try:
            p = tuple(float(x) for x in v)
        except (TypeError, ValueError):
            raise ValueError(self.allowed) from None
        if len(p) != 3 or any(isinstance(x, (bool, np.bool_)) for x in v) or not all(map(math.isfinite, p)):
            raise ValueError(self.allowed)
        return p


class Bytes(Parser):
    """A size in bytes >= 1: an integer or a string with a binary suffix K, M, G, T ("4G", "512M")."""

    allowed = "a size in bytes >= 1, e.g. 4G, 512M or 1000000"
    UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}

    def __call__(self, v):
        if isinstance(v, str):
            text = v.strip().upper().removesuffix("B").removesuffix("I")
            unit = text[-1:] if text[-1:] in self.UNITS else ""
            try:
                num = float(text[: len(text) - len(unit)])
            except ValueError:
                raise ValueError(self.allowed) from None
            v = num * self.UNITS[unit]
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ValueError(self.allowed)
        if not math.isfinite(v) or v < 1:
            raise ValueError(f"{self.allowed} (out of range)")
        return int(v)


def positive_int(hi: int | None = None) -> Integer:
    return Integer(1, hi)


def nonnegative_int(hi: int | None = None) -> Integer:
    return Integer(0, hi)


def positive_float(lo: float = 0.0, hi: float | None = None, *, inf: bool = False) -> Number:
    """A number > lo (lo = 0: strictly positive) or >= lo (lo > 0), up to hi."""
    return Number(lo, hi, open_lo=lo == 0.0, inf=inf)


parse_bool = Boolean()
parse_point = Point()
parse_bytes = Bytes()
choice = Choice


@dataclass(frozen=True)
class Option:
    """A build option: its default, its parser (one of the vocabulary above, or any callable taking a
    CLI string or a Python value and raising ValueError) and what it does.  A default of None means
    "derived from the scene" (None is then accepted as a value).  ``query``: the option changes how
    rays are answered, never what is built, so one built structure serves all its values
    (:meth:`Accelerator.with_options`; the structure cache keys on the other options only)."""

    default: Any
    type: Any
    help: str
    choices: tuple | None = None
    query: bool = False

    def parse(self, algorithm: str, key: str, value):
        """``value`` parsed and range-checked, or an :class:`OptionError` naming what is allowed."""
        if value is None and self.default is None:
            return None
        if self.choices is not None and not isinstance(self.type, Choice):
            if value not in self.choices:
                detail = f"must be one of {', '.join(map(str, self.choices))}"
                raise OptionError(f"{algorithm} option {key}={value!r}: {detail}", detail)
            return value
        try:
            return self.type(value)
        except (TypeError, ValueError, OverflowError) as exc:
            what = getattr(self.type, "allowed", None) or str(exc)
            detail = str(exc) if isinstance(self.type, Parser) else what
            raise OptionError(f"{algorithm} option {key}={value!r}: must be {detail}", f"must be {detail}") from None

    @property
    def allowed(self) -> str:
        return getattr(self.type, "allowed", "")

    @property
    def values(self) -> tuple | None:
        """The allowed values of a choice option (for argparse), else None."""
        return self.choices or getattr(self.type, "choices", None)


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


@dataclass(eq=False)
class Trace:
    """What one ray's query did, as the structure reports it (what the Blender visuals draw).

    ``kind`` names the regions: ``"cells"`` (grid: flat cell ids), ``"nodes"`` (octree: node ids),
    ``"sites"`` (Voronoi: the cells walked, by site), ``"order"`` (provocative: one step per sphere
    tested, in test order), ``"lists"`` (ray coherence / classification: the lists used, one per leg),
    ``"scene"`` (naive: one region, every sphere).
    ``regions[k]`` is the k-th region visited and ``tested[k]`` the spheres tested there, counted as
    N_I; ``boxes`` (k, 2, 3) the regions' [lo, hi] corners in world coordinates where regions are
    boxes (grid, octree), else None; ``hit_t`` where reported (provocative), parallel to ``tested``,
    the hit distance of each tested sphere (inf: missed).  ``"order"`` reports them as arrays (regions
    (K,), tested and hit_t (K, 1)), since a miss tests every sphere.  Invariants, tested per algorithm: ``tests``
    and ``steps`` equal the ray's :class:`Hits` counters, and ``index``/``t`` its answer."""

    kind: str
    regions: list
    tested: list
    index: int
    t: float
    steps: int
    boxes: np.ndarray | None = None
    hit_t: list | None = None

    @property
    def tests(self) -> int:
        """N_I: the spheres tested over all regions."""
        if isinstance(self.tested, np.ndarray):
            return int(self.tested.size)
        return int(sum(len(x) for x in self.tested))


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
    """Base class: subclasses set ``name``, ``OPTIONS``, their capabilities, and implement ``_build``,
    ``_intersect`` and ``estimate_memory_bytes``.

    Options common to all: ``backend`` (``numba``: compiled kernels, ``numpy``: the vectorised
    reference, ``auto``: numba where it imports and the algorithm declares kernels in ``BACKENDS``;
    both give the same answers and counters), ``dtype`` ("float64" or "float32", the kernel's precision), ``workers``
    (threads; 0 = all cores), ``block`` (rays per block) and ``max_memory`` (bytes a structure may
    take; default :func:`memory.default_limit`).  Every option is parsed and range-checked once, by
    its declaration (:meth:`resolve_options`), before anything is built.

    Capabilities (declared, never probed): ``ORIGINS`` the origin models whose rays it answers,
    ``NEEDS_EYE`` whether it is built around a fixed eye (option ``eye``: rays of the ``eye`` model
    must start there), ``BATCH_ONLY`` whether it answers bundles of coherent rays only (one ray at a
    time is slow: the Blender panel leaves it out unless named)."""

    name: ClassVar[str] = ""
    OPTIONS: ClassVar[dict[str, Option]] = {}
    COMMON: ClassVar[dict[str, Option]] = {
        "backend": Option("auto", choice(*jit_runtime.BACKENDS),
                          "traversal code: numba (compiled kernels), numpy (vectorised reference), auto (numba if it imports)"),
        "dtype": Option("float64", choice("float64", "float32"), "precision of the ray-sphere kernel"),
        "workers": Option(0, nonnegative_int(), "threads answering ray blocks (0: all cores)"),
        "block": Option(2048, positive_int(), "rays per block"),
        "max_memory": Option(None, parse_bytes, "refuse to build a structure estimated above this many bytes "
                                                "(e.g. 4G; default: half the memory available)"),
    }
    DEFAULT_ORIGINS: ClassVar[str] = "volume"
    ORIGINS: ClassVar[tuple[str, ...]] = ORIGIN_MODELS
    NEEDS_EYE: ClassVar[bool] = False
    BATCH_ONLY: ClassVar[bool] = False
    BACKENDS: ClassVar[tuple[str, ...]] = ("numpy",)  # "numba" too where core/jit has its kernels
    MEMORY_OPTIONS: ClassVar[tuple[str, ...]] = ()  # the options the memory estimate grows with (named when refused)

    def __init__(self, scene: Scene, **options):
        self.scene = scene
        self.options = self.resolve_options(options)
        self.check_memory(scene, self.options)
        self.dtype = np.dtype(self.options["dtype"]).type
        try:
            self.backend = jit_runtime.resolve_backend(self.name, self.options["backend"], self.BACKENDS)
        except ValueError as exc:
            raise OptionError(str(exc), str(exc).split(": ", 1)[1]) from None
        self._load_libraries()  # outside the build timer: a first import of scipy is not build work
        start = time.perf_counter()
        self._build()
        self.build_s = time.perf_counter() - start

    @classmethod
    def all_options(cls) -> dict[str, Option]:
        return {**cls.COMMON, **cls.OPTIONS}

    @classmethod
    def query_options(cls) -> frozenset[str]:
        """The options declared ``query`` (answering, not building: :class:`Option`)."""
        return frozenset(k for k, o in cls.all_options().items() if o.query)

    def with_options(self, **changes) -> "Accelerator":
        """This structure answering with other values of its query options: a shallow copy sharing
        every built array (self when nothing changes); a build option is a ValueError."""
        spec = self.all_options()
        build_opts = sorted(set(changes) - self.query_options())
        if build_opts:
            raise OptionError(f"{self.name} option(s) {', '.join(build_opts)} change the structure; build it anew "
                              f"(query options: {', '.join(sorted(self.query_options())) or 'none'})")
        parsed = {k: spec[k].parse(self.name, k, v) for k, v in changes.items()}
        if all(self.options[k] == v for k, v in parsed.items()):
            return self
        view = copy.copy(self)
        view.options = {**self.options, **parsed}
        type(self).check_options(view.options)
        return view

    @classmethod
    def resolve_options(cls, options: dict) -> dict:
        """Every option parsed by its declaration (defaults filled in), then :meth:`check_options`;
        an :class:`OptionError` names the first bad one.  Needs no scene and builds nothing."""
        spec = cls.all_options()
        unknown = set(options) - set(spec)
        if unknown:
            raise OptionError(f"unknown option(s) for {cls.name}: {', '.join(sorted(unknown))}; known: {', '.join(spec)}")
        out = {key: opt.parse(cls.name, key, options[key]) if key in options else opt.default
               for key, opt in spec.items()}
        cls.check_options(out)
        return out

    @classmethod
    def check_options(cls, options: dict) -> None:
        """Checks across options (e.g. one needs another); raise :class:`OptionError`."""

    @classmethod
    def estimate_memory_bytes(cls, scene: Scene, options: dict) -> int:
        """An upper-ish estimate of :attr:`memory_bytes` from the scene and the resolved options,
        computed without allocating the structure (tests check it against the real figure)."""
        return 0

    @classmethod
    def check_memory(cls, scene: Scene, options: dict) -> int:
        """The estimate, or a :class:`MemoryLimitError` if it is above the ``max_memory`` limit."""
        est = int(cls.estimate_memory_bytes(scene, options))
        cap = memory.limit(options.get("max_memory"))
        if est > cap:
            named = ", ".join(f"{k}={options[k]!r}" for k in cls.MEMORY_OPTIONS if k in options)
            raise MemoryLimitError(f"{cls.name} on n={scene.n} spheres{' with ' + named if named else ''} would need about "
                                   f"{memory.human(est)}, above the memory limit {memory.human(cap)} "
                                   f"(max_memory / --max-memory); choose smaller options or raise the limit")
        return est

    # -- the interface ---------------------------------------------------------------------------
    @property
    def memory_bytes(self) -> int:
        """Bytes of the arrays the structure keeps (not the scene, not the rays)."""
        return int(sum(a.nbytes for a in self._structure_arrays()))

    @property
    def kernel_bytes(self) -> int:
        """Bytes of a compiled backend's own copy of the structure, laid out for its kernels and kept
        beside :attr:`memory_bytes` (0 where the kernels read the structure's arrays themselves)."""
        return 0

    def intersect(self, rays: Rays) -> Hits:
        """First hits of ``rays``, with per-ray N_I and steps; blocks of rays answered in parallel."""
        self._check_rays(rays)
        m, block = len(rays), int(self.options["block"])
        if m == 0:
            return Hits.empty(0)
        if self.backend == "numba":  # one launch over the whole batch, parallel over rays inside
            with jit_runtime.launch(int(self.options["workers"])):
                return self._intersect_numba(rays)
        spans = [slice(s, min(s + block, m)) for s in range(0, m, block)]
        workers = int(self.options["workers"]) or (os.cpu_count() or 1)
        if workers == 1 or len(spans) == 1:
            return Hits.concat([self._intersect(rays[s]) for s in spans])
        with ThreadPoolExecutor(max_workers=min(workers, len(spans))) as pool:
            return Hits.concat(list(pool.map(lambda s: self._intersect(rays[s]), spans)))

    @abstractmethod
    def trace(self, origin, direction, origin_sphere: int = -1) -> Trace:
        """The path of one ray through the structure (see :class:`Trace`), from the same traversal
        that answers batches (every algorithm reports its path: the Blender visuals draw it)."""

    def _trace_ray(self, origin, direction, origin_sphere: int = -1) -> Rays:
        """The one-ray block a trace answers: validated and normalised as :func:`make_rays` does for a
        batch (so the trace of (o, d) and the batch answer for (o, d) see the same bits), then checked."""
        rays = make_rays(np.asarray(origin, float)[None], np.asarray(direction, float)[None], [origin_sphere])
        self._check_rays(rays)
        return rays

    def info(self) -> dict:
        return {"algorithm": self.name, "options": dict(self.options), "backend": self.backend, "memory_bytes": self.memory_bytes, "build_s": self.build_s}

    # -- for subclasses --------------------------------------------------------------------------
    def _kernels(self):
        """This algorithm's compiled-kernel module (core/jit/<name>.py), compiled on first use."""
        return jit_runtime.kernels(self.name)

    def _intersect_numba(self, rays: Rays) -> Hits:
        """Answer a whole batch with the compiled kernels (algorithms declaring "numba" in BACKENDS)."""
        raise TypeError(f"{self.name} declares no numba kernels")  # unreachable: resolve_backend checks BACKENDS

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
