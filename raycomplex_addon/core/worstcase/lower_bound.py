"""Section 4.1's lower bound made tangible: outcomes against the depth of the decision path used.

A ray-shooting algorithm has at least n + 1 outcomes (any object first hit, or no hit), so its
decision tree has at least n + 1 leaves and depth at least log2(n + 1).  For the 2D complementer
plane structure we count, over many random rays, the distinct outcomes actually observed and the
comparisons each query made (direction search + territory search + list-search tests, the ``depth``
of :meth:`flatland.ComplementerPlane.query`): its worst path must be at least ceil(log2(outcomes)),
and it is O(log n).
"""
from __future__ import annotations

import math

import numpy as np

from .flatland import ComplementerPlane
from .flatscene import flat_rays
from .scenes2d import random_discs, random_flat_rays


def outcomes_and_depth(scene, rays: int = 20000, seed: int = 0, structure: ComplementerPlane | None = None) -> dict:
    """Distinct outcomes observed over ``rays`` random rays and the decision depth of the queries."""
    cp = structure or ComplementerPlane(scene)
    o, d = random_flat_rays(scene, rays, seed=seed)
    _, idx, depth = cp.query(flat_rays(o, d))
    out = int(np.unique(idx).size)
    return {"n": scene.n, "rays": rays, "outcomes": out, "possible": scene.n + 1,
            "log2_outcomes": math.log2(out), "log2_n1": math.log2(scene.n + 1),
            "depth_mean": float(depth.mean()), "depth_max": int(depth.max()),
            "depth_over_log2": float(depth.mean() / math.log2(scene.n + 1)) if scene.n else float("nan")}


def lower_bound_table(ns=(2, 4, 8, 16, 32, 64), c: float = 10.0, rays: int = 20000, seed: int = 0) -> list[dict]:
    """:func:`outcomes_and_depth` on random disc scenes of growing n."""
    return [outcomes_and_depth(random_discs(n, c, seed=seed + n), rays, seed) for n in ns]
