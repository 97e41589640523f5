"""Flatland analogues of the heuristics the paper compares with (section 5), O(n) storage each:

``FlatProvocative``  section 5.1: objects sorted once by the distance of their nearest point from a
                     fixed eye; a ray from the eye tests them in that order and stops before the
                     first object starting beyond its best hit (the corrected stop rule of the core's
                     provocative module); O(n) storage, O(n log n) preprocessing;
``FlatGrid``         a uniform grid of about ``density`` n cells over the scene's bounds, objects
                     listed in every cell their bounding box meets (the weak criterion), traversed
                     cell by cell (Amanatides and Woo); a ray stops in a cell once its best hit lies
                     inside it.  Storage O(n) for bounded object sizes.

Both answer through :func:`flatscene.object_hits` and agree with the brute force (tie rule included)
because every object that could be the nearest is tested.  ``query`` returns (t, index, tests).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .flatscene import FlatRays, FlatScene, object_hits


def _fold(q, obj, t, best_t, best_i):
    """Fold (query, object, t) triples into best_t/best_i: smallest t, then lowest index."""
    hit = np.isfinite(t)
    if not hit.any():
        return
    q, obj, t = q[hit], obj[hit], t[hit]
    order = np.lexsort((obj, t, q))
    q, obj, t = q[order], obj[order], t[order]
    first = np.append(True, q[1:] != q[:-1])
    q, obj, t = q[first], obj[first], t[first]
    better = (t < best_t[q]) | ((t == best_t[q]) & (obj < best_i[q]))
    best_t[q[better]] = t[better]
    best_i[q[better]] = obj[better]


def _near_distance(scene: FlatScene, eye: np.ndarray) -> np.ndarray:
    """Distance from the eye to each object's nearest point (0 if the eye is inside or on it)."""
    w = eye - scene.P
    e = scene.E
    ee = np.maximum((e * e).sum(1), 1e-300)
    lam = np.where(scene.kind == 1, np.clip((w * e).sum(1) / ee, 0.0, 1.0), 0.0)
    dist = np.sqrt(((w - lam[:, None] * e) ** 2).sum(1)) - scene.R
    return np.maximum(dist, 0.0) * (1 - 1e-12)  # a hair lower: a lower bound whatever the rounding


class FlatProvocative:
    def __init__(self, scene: FlatScene, eye):
        start = time.perf_counter()
        self.scene, self.eye = scene, np.asarray(eye, float).reshape(2)
        lower = _near_distance(scene, self.eye)
        self.order = np.argsort(lower, kind="stable").astype(np.int64)
        self.lower = np.append(lower[self.order], np.inf)
        self.build_s = time.perf_counter() - start

    @property
    def memory_bytes(self) -> int:
        return int(self.order.nbytes + self.lower.nbytes)

    def query(self, rays: FlatRays, first_chunk: int = 8):
        """Rays from the eye only (ValueError otherwise)."""
        if len(rays) and np.any(rays.origins != self.eye):
            raise ValueError(f"FlatProvocative answers rays from its eye {self.eye.tolist()} only")
        m, n = len(rays), self.scene.n
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        active, s, size = np.arange(m), 0, first_chunk
        while s < n and active.size:
            e = min(s + size, n)
            q = np.repeat(active, e - s)
            obj = np.tile(self.order[s:e], active.size)
            t, _, _ = object_hits(self.scene, rays.origins[q], rays.directions[q], obj)
            _fold(q, obj, t, best_t, best_i)
            active = active[best_t[active] >= self.lower[e]]
            s, size = e, 2 * size
        tests = np.searchsorted(self.lower[:n], best_t, side="right").astype(np.int64)  # the sequential count
        return best_t, best_i, tests


class FlatGrid:
    def __init__(self, scene: FlatScene, density: float = 1.0):
        start = time.perf_counter()
        self.scene = scene
        lo, hi = scene.bounds() if scene.n else (np.zeros(2), np.ones(2))
        ext = np.maximum(hi - lo, 1e-9)
        cells = max(1.0, density * max(scene.n, 1))
        a = math.sqrt(ext[0] * ext[1] / cells)
        self.res = np.maximum(1, np.ceil(ext / a)).astype(np.int64)
        self.lo, self.cell = lo, ext / self.res
        blo = np.where(scene.kind[:, None] == 0, scene.P - scene.R[:, None], np.minimum(scene.P, scene.P + scene.E))
        bhi = np.where(scene.kind[:, None] == 0, scene.P + scene.R[:, None], np.maximum(scene.P, scene.P + scene.E))
        c0 = np.clip(np.floor((blo - lo) / self.cell).astype(np.int64), 0, self.res - 1)
        c1 = np.clip(np.floor((bhi - lo) / self.cell).astype(np.int64), 0, self.res - 1)
        nx, ny = c1[:, 0] - c0[:, 0] + 1, c1[:, 1] - c0[:, 1] + 1
        cnt = nx * ny
        obj = np.repeat(np.arange(scene.n), cnt)
        k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        ix = np.repeat(c0[:, 0], cnt) + k % np.repeat(nx, cnt)
        iy = np.repeat(c0[:, 1], cnt) + k // np.repeat(nx, cnt)
        cid = ix * self.res[1] + iy
        srt = np.lexsort((obj, cid))
        self.entries = obj[srt].astype(np.int32)
        self.offsets = np.zeros(int(self.res.prod()) + 1, np.int64)
        np.cumsum(np.bincount(cid, minlength=int(self.res.prod())), out=self.offsets[1:])
        self.build_s = time.perf_counter() - start

    @property
    def memory_bytes(self) -> int:
        return int(self.entries.nbytes + self.offsets.nbytes)

    def query(self, rays: FlatRays):
        sc = self.scene
        m = len(rays)
        o, d = rays.origins, rays.directions
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests = np.zeros(m, np.int64)
        if m == 0 or sc.n == 0:
            return best_t, best_i, tests
        hi = self.lo + self.res * self.cell
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t0 = np.where(d != 0, (self.lo - o) * inv, -np.inf)
            t1 = np.where(d != 0, (hi - o) * inv, np.inf)
            inside = (o >= self.lo) & (o <= hi)
            t0 = np.where((d == 0) & ~inside, np.inf, t0)
        tn = np.maximum(np.minimum(t0, t1).max(1), 0.0)
        tf = np.maximum(t0, t1).min(1)
        act = np.flatnonzero(tn <= tf)
        p = o[act] + tn[act, None] * d[act]
        cell = np.clip(np.floor((p - self.lo) / self.cell).astype(np.int64), 0, self.res - 1)
        step = np.where(d[act] > 0, 1, -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            nxt = self.lo + (cell + (step > 0)) * self.cell
            tmax = np.where(d[act] != 0, (nxt - o[act]) / d[act], np.inf)
            tdel = np.where(d[act] != 0, self.cell / np.abs(d[act]), np.inf)
        while act.size:
            cid = cell[:, 0] * self.res[1] + cell[:, 1]
            s, e = self.offsets[cid], self.offsets[cid + 1]
            cnt = e - s
            q = np.repeat(act, cnt)
            obj = self.entries[np.repeat(s, cnt) + np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)].astype(np.int64)
            t, _, _ = object_hits(sc, o[q], d[q], obj)
            _fold(q, obj, t, best_t, best_i)
            tests[act] += cnt
            texit = tmax.min(1)
            axis = np.argmin(tmax, 1)
            rows = np.arange(act.size)
            cell[rows, axis] += step[rows, axis]
            tmax[rows, axis] += tdel[rows, axis]
            go = (best_t[act] > texit) & np.all((cell >= 0) & (cell < self.res), axis=1)
            act, cell, step, tmax, tdel = act[go], cell[go], step[go], tmax[go], tdel[go]
        return best_t, best_i, tests
