"""Demand-driven results: each value is computed once per key, the key being what it depends on.

Three levels, each keyed by exactly its inputs (canonical JSON strings):

``scene``      the core :class:`~..core.Scene`, keyed by the scene spec (model, n, c or rho, radii,
               count, seed, origin; or the digest of a user's bounding spheres);
``structure``  a built algorithm, keyed by the scene key, the algorithm and its options;
``shot``       the answer for one ray (hit, N_I, steps, time), keyed by the structure key and the ray.

So changing the ray re-shoots only, changing a grid option rebuilds only the grid, and nothing is
recomputed that did not change. ``counters`` counts the real computations (``scene``,
``build:<algorithm>``, ``shoot:<algorithm>``, ``visual:<name>``) and the hits of the cache
(``hit:<level>``); the tests read them. The cache holds NumPy data only, never Blender data, so it
survives undo and file loads unchanged (keys, not objects, tie it to the scene). Entries are kept
least-recently-used, a few per level (a structure for 10^6 spheres takes tens of MB).
"""

from __future__ import annotations

import json
from collections import Counter, OrderedDict

LIMITS = {"scene": 4, "structure": 16, "shot": 256, "visual": 32}


def key(obj) -> str:
    """Canonical key of a JSON-like value (tuples as lists, NumPy scalars as numbers)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_plain)


def _plain(x):
    if isinstance(x, tuple):
        return list(x)
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"not a key value: {x!r}")


class Cache:
    def __init__(self):
        self.counters = Counter()
        self._store = {level: OrderedDict() for level in LIMITS}

    def get(self, level: str, k: str, compute, counter: str):
        """The value under ``k`` at ``level``; ``compute()`` it (counting ``counter``) when absent."""
        store = self._store[level]
        if k in store:
            store.move_to_end(k)
            self.counters[f"hit:{level}"] += 1
            return store[k]
        value = compute()
        self.counters[counter] += 1
        store[k] = value
        while len(store) > LIMITS[level]:
            store.popitem(last=False)
        return value

    def clear(self):
        for store in self._store.values():
            store.clear()
        self.counters.clear()

    def __len__(self):
        return sum(len(s) for s in self._store.values())


CACHE = Cache()


def counters() -> dict:
    """A copy of the counters (what was really computed since the last reset)."""
    return dict(CACHE.counters)


def reset():
    """Drop every cached value and zero the counters."""
    CACHE.clear()
