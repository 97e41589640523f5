"""The complementer plane algorithm in 2D flatland (section 4.7, Figures 5 to 8), queries in O(log n).

A ray is (theta, s0 = o . p), p the unit normal of its direction (Figure 5).  Objects project onto
intervals of the complementer line; the sorted breakpoints cut it into territories, each listing the
objects covering it front to back (Figure 6).  The diagram changes only at event directions (common
tangents and lines through endpoints, Figures 7, 8; closer than ``MERGE_RAD`` merged); between them it
is stored once, metrically unevaluated: O(n^3) storage in the worst case.  A query is three binary
searches (event angle, territory, list), vectorised over a batch.

Invariants: answers equal :func:`flatscene.brute_force` bit for bit on every ray, degenerate ones
included, by two guards (territories within ``TOL`` (scale + |o|) of s0, and near-tie neighbours
tested and folded with the brute force's tie rule); every test counts in ``depth``.
The representation and the guards' cost: docs/algorithms/complementer_plane.md.
"""
from __future__ import annotations

import time

import numpy as np

from ..jit import runtime as jit_runtime
from .flatscene import FlatRays, FlatScene, object_hits

TOL = 1e-9
MERGE_RAD = 1e-12  # [rad]
TWO_PI = 2.0 * np.pi


def _tokens(scene: FlatScene):
    """Breakpoint tokens (x (B, 2), rho (B,)) and, per object, its two tokens (N, 2)."""
    nd = scene.n_discs
    X = [np.repeat(scene.centres, 2, axis=0)]
    rho = [np.ravel(np.stack([-scene.radii, scene.radii], axis=1))]
    obj_tok = [np.arange(2 * nd).reshape(nd, 2)]
    if scene.seg_a.shape[0]:
        pts = np.concatenate([scene.seg_a, scene.seg_b])
        uniq, inv = np.unique(pts, axis=0, return_inverse=True)  # shared endpoints: one breakpoint
        inv = np.asarray(inv).reshape(-1)
        X.append(uniq)
        rho.append(np.zeros(uniq.shape[0]))
        ns = scene.seg_a.shape[0]
        obj_tok.append(2 * nd + np.stack([inv[:ns], inv[ns:]], axis=1))
    return np.concatenate(X), np.concatenate(rho), np.concatenate(obj_tok).astype(np.int64)


def event_angles(X: np.ndarray, rho: np.ndarray, same: np.ndarray | None = None) -> np.ndarray:
    """Sorted distinct angles theta in [0, 2 pi) where two tokens' breakpoints coincide:
    w . p(theta) = k with w = x_u - x_v, k = rho_v - rho_u; w . p = |w| cos(theta - phi),
    phi = atan2(-w_x, w_y), so theta = phi +- acos(k / |w|) when |k| <= |w|.  ``same`` (B,) marks
    tokens of one disc (its two sides never coincide)."""
    B = X.shape[0]
    u, v = np.triu_indices(B, 1)
    if same is not None:
        keep = same[u] != same[v]
        u, v = u[keep], v[keep]
    w = X[u] - X[v]
    k = rho[v] - rho[u]
    D = np.sqrt(w[:, 0] ** 2 + w[:, 1] ** 2)
    ok = (np.abs(k) <= D) & (D > 0)
    phi = np.arctan2(-w[ok, 0], w[ok, 1])
    a = np.arccos(np.clip(k[ok] / D[ok], -1.0, 1.0))
    ang = np.mod(np.concatenate([phi + a, phi - a]), TWO_PI)
    ang = np.unique(np.where(ang >= TWO_PI, 0.0, ang))
    if ang.size > 1:  # events closer than MERGE_RAD are one event split by rounding
        keep = np.append(True, np.diff(ang) > MERGE_RAD)
        ang = ang[keep]
        if ang.size > 1 and ang[-1] > TWO_PI - MERGE_RAD + ang[0]:
            ang = ang[:-1]
    return ang


def _bisect(count: int, size: int, go):
    """Binary search of ``count`` queries at once over positions [0, size): per query the first
    position at which ``go`` (of one midpoint a query, clamped to size - 1) is false, and the
    comparisons made (the depth the paper counts)."""
    lo, hi = np.zeros(count, np.int64), np.full(count, size, np.int64)
    steps = np.zeros(count, np.int64)
    while True:
        act = lo < hi
        if not act.any():
            break
        mid = (lo + hi) >> 1
        go_ = go(np.minimum(mid, size - 1))
        lo = np.where(act & go_, mid + 1, lo)
        hi = np.where(act & ~go_, mid, hi)
        steps += act
    return lo, steps


class ComplementerPlane:
    """The 2D complementer plane structure on a :class:`FlatScene` (see the module docstring).

    ``backend``: ``numba`` builds the diagrams incrementally in compiled code (core/jit/complementer.py:
    the token order carried from interval to interval, one swap per simple event; territories swept
    once), ``numpy`` sorts and lists each diagram in full (the reference; ``batch`` diagrams at a time,
    memory of the build ~ batch x list entries), ``auto`` numba where it imports.  Both give the
    same arrays.  Attributes after the build: ``events`` (E,), ``tokens`` (E, B), ``offsets``
    (E, B + 2) relative to ``base`` (E + 1,), ``entries`` (sum of list lengths,), ``build_s`` [s],
    ``backend``, ``swaps`` (numba: token swaps between consecutive diagrams; None for numpy)."""

    def __init__(self, scene: FlatScene, batch: int | None = None, backend: str = "auto"):
        if backend not in jit_runtime.BACKENDS:
            raise ValueError(f"complementer plane backend={backend!r}: must be one of {', '.join(jit_runtime.BACKENDS)}")
        if backend == "numba" and not jit_runtime.available():
            raise ValueError(f"complementer plane backend='numba': numba cannot be imported ({jit_runtime.import_error()}); "
                             f"use backend=numpy")
        self.scene = scene
        self.backend = "numba" if backend != "numpy" and jit_runtime.available() else "numpy"
        self.swaps = None
        start = time.perf_counter()
        self._build(batch)
        self.build_s = time.perf_counter() - start

    # -- preprocessing ---------------------------------------------------------------------------
    def _build(self, batch):
        sc = self.scene
        self.X, self.rho, self.obj_tok = _tokens(sc)
        B, N = self.X.shape[0], sc.n
        same = np.concatenate([np.repeat(np.arange(sc.n_discs), 2), -1 - np.arange(B - 2 * sc.n_discs)])
        ev = event_angles(self.X, self.rho, same)
        self.events = ev if ev.size else np.zeros(1)
        E = self.events.size
        nxt = np.append(self.events[1:], self.events[0] + TWO_PI)
        self.samples = 0.5 * (self.events + nxt)  # one direction inside each interval
        tok_dtype = np.int16 if B < 2**15 else np.int32
        ent_dtype = np.int16 if N < 2**15 else np.int32
        self.B, self.E = B, E
        if self.backend == "numba":
            self._build_compiled(tok_dtype, ent_dtype)
            return
        if batch is None:
            batch = max(1, int(4e6 // max(1, B * max(1, N) // 4 + B)))
        toks, offs, ents, totals = [], [], [], []
        for s in range(0, E, batch):
            t, o, e = self._diagrams(self.samples[s:s + batch])
            toks.append(t.astype(tok_dtype))
            offs.append(o)
            ents.append(e.astype(ent_dtype))
            totals.append(o[:, -1].astype(np.int64))
        self.tokens = np.concatenate(toks) if toks else np.zeros((E, B), tok_dtype)
        off = np.concatenate(offs)
        self.offsets = off.astype(np.uint16) if off.max(initial=0) < 2**16 else off.astype(np.uint32)
        self.base = np.concatenate([[0], np.cumsum(np.concatenate(totals))]).astype(np.int64)
        self.entries = np.concatenate(ents) if ents else np.zeros(0, ent_dtype)

    def _build_compiled(self, tok_dtype, ent_dtype):
        """The same arrays as the NumPy build, incrementally (core/jit/complementer.py): token orders
        first (they give each diagram's entry count, so every array is allocated once, at its final
        type), then the territory lists, diagrams in parallel chunks."""
        sc, B, E, N = self.scene, self.B, self.E, self.scene.n
        kern = jit_runtime.kernels("complementer")
        d0, d1 = np.cos(self.samples), np.sin(self.samples)
        p0, p1 = -d1, d0
        starts = np.unique(np.linspace(0, E, min(E, 64) + 1).astype(np.int64))
        self.tokens = np.empty((E, B), tok_dtype)
        totals, swaps = np.empty(E, np.int64), np.empty(starts.size - 1, np.int64)
        flat = self.obj_tok.ravel()
        tok_obj = np.repeat(np.arange(N, dtype=np.int64), 2)[np.argsort(flat, kind="stable")]
        tok_ptr = np.concatenate([[0], np.cumsum(np.bincount(flat, minlength=B))]).astype(np.int64)
        with jit_runtime.launch():
            # one diagram chunk per call (a chunk is many diagrams' work: ms, not the grain's concern)
            jit_runtime.parallel_for(kern.token_orders, starts.size - 1, self.X, self.rho, p0, p1, self.obj_tok, starts,
                                     self.tokens, totals, swaps, grain=1)
            self.base = np.concatenate([[0], np.cumsum(totals)]).astype(np.int64)
            self.offsets = np.empty((E, B + 2), np.uint16 if totals.max(initial=0) < 2**16 else np.uint32)
            self.entries = np.empty(int(self.base[-1]), ent_dtype)
            jit_runtime.parallel_for(kern.territory_lists, starts.size - 1, self.X, self.rho, p0, p1, d0, d1, self.tokens,
                                     self.obj_tok, tok_ptr, tok_obj, sc.kind, sc.P, sc.E, starts, self.base, self.offsets,
                                     self.entries, grain=1)
        self.swaps = int(swaps.sum())

    def _diagrams(self, theta: np.ndarray):
        """Token order, per-territory offsets and ordered lists of the diagrams at directions theta."""
        sc = self.scene
        K, B, N = theta.size, self.X.shape[0], sc.n
        d0, d1 = np.cos(theta), np.sin(theta)
        p0, p1 = -d1, d0
        V = p0[:, None] * self.X[None, :, 0] + p1[:, None] * self.X[None, :, 1] + self.rho[None, :]
        order = np.argsort(V, axis=1, kind="stable")
        SV = np.take_along_axis(V, order, axis=1)
        rank = np.empty_like(order)
        np.put_along_axis(rank, order, np.broadcast_to(np.arange(B), (K, B)), axis=1)
        rt = rank[:, self.obj_tok[:, 0]], rank[:, self.obj_tok[:, 1]]  # (K, N) each
        r_lo, r_hi = np.minimum(*rt), np.maximum(*rt)
        count = (r_hi - r_lo).ravel()
        total = int(count.sum())
        kk = np.repeat(np.repeat(np.arange(K), N), count)
        ob = np.repeat(np.tile(np.arange(N), K), count)
        first = np.repeat(np.cumsum(count) - count, count)
        terr = np.repeat(r_lo.ravel() + 1, count) + (np.arange(total) - first)
        # depth along d of the object on the territory's middle line: c.d for a disc (the chord's
        # middle); for a segment, the point of the segment whose projection is the territory's middle
        P, Ev = sc.P[ob], sc.E[ob]
        dk0, dk1, pk0, pk1 = d0[kk], d1[kk], p0[kk], p1[kk]
        key = P[:, 0] * dk0 + P[:, 1] * dk1
        seg = sc.kind[ob] == 1
        if seg.any():
            sm = 0.5 * (SV[kk[seg], terr[seg] - 1] + SV[kk[seg], terr[seg]])
            ep = Ev[seg, 0] * pk0[seg] + Ev[seg, 1] * pk1[seg]
            lam = (sm - (P[seg, 0] * pk0[seg] + P[seg, 1] * pk1[seg])) / ep
            key[seg] += lam * (Ev[seg, 0] * dk0[seg] + Ev[seg, 1] * dk1[seg])
        cell = kk * (B + 1) + terr
        srt = np.lexsort((ob, key, cell))
        entries = ob[srt]
        per = np.bincount(cell, minlength=K * (B + 1)).reshape(K, B + 1)
        offsets = np.zeros((K, B + 2), np.int64)
        np.cumsum(per, axis=1, out=offsets[:, 1:])
        return order, offsets, entries

    # -- storage ---------------------------------------------------------------------------------
    def arrays(self) -> dict:
        return {"events": self.events, "tokens": self.tokens, "offsets": self.offsets, "base": self.base,
                "entries": self.entries, "token_x": self.X, "token_rho": self.rho}

    @property
    def memory_bytes(self) -> int:
        return int(sum(a.nbytes for a in self.arrays().values()))

    def storage(self) -> dict:
        """Counts of the structure: diagrams, territories (E (B + 1)), list entries, bytes."""
        return {"n": self.scene.n, "diagrams": int(self.E), "breakpoints": int(self.B),
                "territories": int(self.E * (self.B + 1)), "list_entries": int(self.entries.size),
                "max_list": int(np.max(np.diff(self.offsets.astype(np.int64), axis=1), initial=0)),
                "memory_bytes": self.memory_bytes, "build_s": self.build_s}

    def territory_list(self, k: int, t: int) -> np.ndarray:
        """Object ids of territory t of diagram k, front to back."""
        s = self.base[k]
        return self.entries[s + int(self.offsets[k, t]): s + int(self.offsets[k, t + 1])].astype(np.int64)

    # -- queries ---------------------------------------------------------------------------------
    def locate_direction(self, theta: np.ndarray):
        """Interval index of each angle (binary search; (index, comparisons))."""
        ev = self.events
        lo, steps = _bisect(theta.size, ev.size, lambda mid: ev[mid] <= theta)
        return np.mod(lo - 1, ev.size), steps

    def _lower_bound(self, k, p0, p1, x):
        """First sorted position j of diagram k with breakpoint value >= x, evaluated lazily."""
        def below(mid):
            tok = self.tokens[k, mid]
            return p0 * self.X[tok, 0] + p1 * self.X[tok, 1] + self.rho[tok] < x

        return _bisect(k.size, self.B, below)

    def query(self, rays: FlatRays):
        """First hits: (t (m,), index (m,) with -1 for a miss, depth (m,) comparisons made: direction
        search + territory search + list-search tests)."""
        o, d = rays.origins, rays.directions
        m = len(rays)
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        depth = np.zeros(m, np.int64)
        if m == 0 or self.scene.n == 0:
            return best_t, best_i, depth
        theta = np.mod(np.arctan2(d[:, 1], d[:, 0]), TWO_PI)
        k, steps = self.locate_direction(theta)
        depth += steps
        p0, p1 = -d[:, 1], d[:, 0]
        s0 = o[:, 0] * p0 + o[:, 1] * p1
        tol = TOL * (self.scene.scale + np.max(np.abs(o), axis=1))
        t_a, st_a = self._lower_bound(k, p0, p1, s0 - tol)
        t_b, st_b = self._lower_bound(k, p0, p1, s0 + tol)
        depth += st_a + st_b
        extra = t_b - t_a
        for w in range(int(extra.max(initial=0)) + 1):
            q = np.flatnonzero(extra >= w)
            self._search_list(q, k[q], t_a[q] + w, o, d, tol, best_t, best_i, depth)
        return best_t, best_i, depth

    def _test(self, q, obj, o, d, best_t, best_i, depth):
        """One ray-object test per query q (q distinct), folded into best_t/best_i; (near, far)."""
        t, near, far = object_hits(self.scene, o[q], d[q], obj)
        better = np.isfinite(t) & ((t < best_t[q]) | ((t == best_t[q]) & (obj < best_i[q])))
        best_t[q[better]] = t[better]
        best_i[q[better]] = obj[better]
        depth[q] += 1
        return near, far

    def _search_list(self, q, k, terr, o, d, tol, best_t, best_i, depth):
        """Figure 6's binary search in the list of territory ``terr`` of diagram ``k``, for queries q:
        the first object not behind the origin (far >= 0), then the near-tie guard (module docstring).

        ``o``, ``d`` are the queries' origins and unit directions, ``tol`` their guard width [unit]; every
        object tested goes through ``_test`` (exact :func:`flatscene.object_hits`), is folded into
        ``best_t``/``best_i`` with the brute force's tie rule and counted in ``depth``.  Invariant: the
        answer equals the brute force's for the territory's objects: O(log n) tests plus one per near tie."""
        start = self.base[k] + self.offsets[k, terr].astype(np.int64)
        length = self.offsets[k, terr + 1].astype(np.int64) - self.offsets[k, terr].astype(np.int64)
        lo, hi = np.zeros(q.size, np.int64), length.copy()
        far_behind = np.full(q.size, -np.inf)  # far of the object at lo - 1 (the last one behind)
        far_front = np.full(q.size, np.inf)  # far of the object at lo (the answer)
        while True:
            act = np.flatnonzero(lo < hi)
            if not act.size:
                break
            mid = (lo[act] + hi[act]) >> 1
            obj = self.entries[start[act] + mid].astype(np.int64)
            _, far = self._test(q[act], obj, o, d, best_t, best_i, depth)
            behind = far < 0
            lo[act] = np.where(behind, mid + 1, lo[act])
            hi[act] = np.where(behind, hi[act], mid)
            far_behind[act] = np.where(behind, far, far_behind[act])
            far_front[act] = np.where(behind, far_front[act], far)
        tq = tol[q]
        # backward: objects before lo - 1 can only be hit if lo - 1 ends within tol of the origin
        j = lo - 2
        act = np.flatnonzero((far_behind >= -tq) & (j >= 0))
        while act.size:
            obj = self.entries[start[act] + j[act]].astype(np.int64)
            _, far = self._test(q[act], obj, o, d, best_t, best_i, depth)
            j[act] -= 1
            act = act[(far >= -tq[act]) & (j[act] >= 0)]
        # forward: objects after lo can only tie with (or, by rounding, beat) the answer if the answer
        # ends within tol of the best hit (or nothing was hit: the answer was grazed)
        j = lo + 1
        act = np.flatnonzero((j < length) & (~np.isfinite(best_t[q]) | (far_front <= best_t[q] + 2 * tq)))
        while act.size:
            obj = self.entries[start[act] + j[act]].astype(np.int64)
            near, _ = self._test(q[act], obj, o, d, best_t, best_i, depth)
            qa = q[act]
            keep = ~np.isfinite(best_t[qa]) | (near <= best_t[qa] + tq[act])
            j[act] += 1
            act = act[keep & (j[act] < length[act])]
