"""The structure cache: each scene and each built structure computed once per key, on demand.

Levels are least-recently-used stores, each bounded by a number of entries and, optionally, by
bytes (what a structure holds, :func:`held_bytes`: its :attr:`~..accelerator.Accelerator.memory_bytes`
and its compiled backend's copy, ``kernel_bytes``; the newest entry is always kept).  Keys are canonical JSON: a scene by its scene key (today the canonical JSON of the scene
settings, :func:`key`), a structure by (scene key, algorithm, options but ``workers``, which changes
how fast, never what, it answers).  ``counters`` counts the real computations (``scene``,
``build:<algorithm>``, or the counter a caller names) and the hits (``hit:<level>``).
The cache holds NumPy data only, so the Blender layer keeps it across undo and file loads.
"""
from __future__ import annotations

from collections import Counter, OrderedDict
from typing import Callable

from ..accelerator import ALGORITHMS, build
from ..model.spec import canonical


key = canonical  # the one canonical JSON (tuples as lists, NumPy scalars and arrays as numbers)


def structure_key(scene_key: str, algorithm: str, options: dict) -> str:
    """The key of ``algorithm`` built with ``options`` on the scene of ``scene_key``: its build
    options only (not ``workers``, nor the options it declares ``query``)."""
    skip = ALGORITHMS[algorithm].query_options() if algorithm in ALGORITHMS else frozenset()
    return key({"scene": scene_key, "algorithm": algorithm,
                "options": {k: v for k, v in options.items() if k != "workers" and k not in skip}})


def held_bytes(value) -> int:
    """Bytes a cached value holds: ``memory_bytes`` (the structure, as the paper counts it) plus
    ``kernel_bytes`` (a compiled backend's own copy, made at its first query: the grid's is about 2.5
    times its structure); 0 for values without them."""
    return int(getattr(value, "memory_bytes", 0)) + int(getattr(value, "kernel_bytes", 0))


class Cache:
    """LRU levels: ``limits`` {level: max entries}, ``max_bytes`` {level: byte bound} with
    ``sizes`` {level: value -> bytes} (default: :func:`held_bytes`)."""

    def __init__(self, limits: dict[str, int], max_bytes: dict[str, int] | None = None,
                 sizes: dict[str, Callable] | None = None):
        self.limits = dict(limits)
        self.max_bytes = dict(max_bytes or {})
        self.sizes = dict(sizes or {})
        self.counters: Counter = Counter()
        self._store = {level: OrderedDict() for level in self.limits}

    def get(self, level: str, k: str, compute: Callable, counter: str):
        """The value under ``k`` at ``level``; ``compute()`` it (counting ``counter``) when absent."""
        store = self._store[level]
        if k in store:
            store.move_to_end(k)
            self.counters[f"hit:{level}"] += 1
            return store[k]
        value = compute()
        self.counters[counter] += 1
        store[k] = value
        self._evict(level)
        return value

    def _evict(self, level: str) -> None:
        store, cap = self._store[level], self.max_bytes.get(level)
        size = self.sizes.get(level, held_bytes)
        while len(store) > 1 and (len(store) > self.limits[level] or
                                  (cap is not None and sum(size(v) for v in store.values()) > cap)):
            store.popitem(last=False)

    def contains(self, level: str, k: str) -> bool:
        return k in self._store[level]

    # -- the two levels every caller shares ------------------------------------------------------
    def scene(self, scene_key: str, make: Callable):
        """The scene of ``scene_key``, ``make()`` when absent (counted as ``scene``)."""
        return self.get("scene", scene_key, make, "scene")

    def structure(self, scene_key: str, algorithm: str, scene, options: dict) -> tuple[object, bool]:
        """``algorithm`` with ``options`` on ``scene`` (whose key is ``scene_key``): cached, else built
        (counted as ``build:<algorithm>``).  Returns (structure, built_now).  Lists in the options
        are passed to the build as tuples; a ``workers`` option is applied to a cached structure,
        and query options (e.g. Voronoi's ``stop``) give a view of it (:meth:`with_options`)."""
        k = structure_key(scene_key, algorithm, options)
        built = not self.contains("structure", k)
        build_opts = {o: (tuple(v) if isinstance(v, list) else v) for o, v in options.items()}
        acc = self.get("structure", k, lambda: build(algorithm, scene, **build_opts), f"build:{algorithm}")
        if not built and "workers" in options:
            acc.options["workers"] = options["workers"]
        wanted = acc.resolve_options(build_opts)
        # a view answers with the asked (or default) values of the query options; the cached one keeps its own
        return acc.with_options(**{o: wanted[o] for o in acc.query_options()}), built

    def clear(self, counters: bool = False) -> None:
        """Drop every value (and zero the counters when ``counters``)."""
        for store in self._store.values():
            store.clear()
        if counters:
            self.counters.clear()

    def __len__(self) -> int:
        return sum(len(s) for s in self._store.values())
