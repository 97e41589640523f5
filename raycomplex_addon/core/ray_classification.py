"""Ray classification (Arvo and Kirk 1987, "Fast ray tracing by ray classification"; section 4 and
Table 5 of the paper).

Ray space.  A ray is a point of 5D space: the face of the direction cube its dominant axis points to
(6 faces, :mod:`direction_cube`), its origin (x, y, z) and its direction's face coordinates (u, v)
in [-1, 1]^2.  A hypercube is a 3D origin box times a (u, v) rectangle on one face; the rays in it
sweep a beam, {b + t d : b in the box, d in the rectangle's direction pyramid, t >= 0}.

Structure.  One root hypercube per face, origin box = the scene's bounds (every sphere whole), with
every sphere on its candidate list.  Hypercubes are binary trees: a node at depth k splits its
dimension k mod 5 (x, y, z, u, v) at the midpoint.  Subdivision is lazy ("built in a lazy evaluation
fashion" during tracing): a ray landing in a leaf with more than ``max_candidates`` candidates and
depth < ``max_depth`` splits it; all leaves needing it in a round split in one vectorised pass, and
rays descend again.  A child keeps the parent's candidates that pass the beam test, a parent's list
is dropped once split (only leaves keep lists).  Lists are sorted by the lower bound lb_j =
dist(c_j, origin box) - r_j (Arvo's box distance, clamped at 0), the termination rule: test in
order, stop when the next lb exceeds the best hit (ties tested).  N_I = candidates with lb <= t*.

Beam test (conservative).  The beam lies in the Minkowski sum of the origin box's bounding ball
(centre m, radius rho) and the cone (apex 0, the pyramid's bounding cone: axis a, half-angle theta,
:func:`direction_cube.rect_cones`).  A sphere (c, r) can meet the beam only if its distance to the
cone with apex m is <= r + rho, i.e. angle(a, c - m) <= theta + arcsin((r + rho) / |c - m|), or
|c - m| <= r + rho: the ray coherence theorem's cone test, :func:`direction_cube.cone_meets`.

Rays from anywhere.  A ray starting outside the root box is classified at its entry point into the
box (:func:`slab.clip`; every hit lies in the box); a ray missing the box misses every sphere.  Its
lower bounds add the entry distance.  Hit distances are always the kernel's, from the ray's own
origin.  Memory (``memory_bytes``) grows as the structure does: node arrays and the leaves' lists.
Units: lengths in the scene's unit, angles in radians.
"""
from __future__ import annotations

import threading

import numpy as np

from .accelerator import Accelerator, Hits, Option, register
from .direction_cube import cone_meets, face_uv, rect_cones
from .kernel import nearest, pair_hits
from .rays import Rays
from .slab import clip


@register
class RayClassification(Accelerator):
    name = "ray_classification"
    OPTIONS = {
        "max_candidates": Option(96, int, "split a leaf a ray lands in while it has more candidates than this"),
        "max_depth": Option(30, int, "never split a hypercube at this depth (root: 0; dims x,y,z,u,v in turn)"),
    }
    COMMON = {**Accelerator.COMMON, "block": Option(32768, int, "rays per block")}
    DEFAULT_ORIGINS = "volume"

    def _build(self) -> None:
        for key in ("max_candidates", "max_depth"):
            v = self.options[key]
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (1 if key == "max_candidates" else 0):
                raise ValueError(f"ray_classification option {key} must be a {'positive' if key == 'max_candidates' else 'non-negative'} integer, got {key}={v!r}")
        sc = self.scene
        lo, hi = sc.bounds
        if sc.n:
            lo = np.minimum(lo, (sc.centres - sc.radii[:, None]).min(0))
            hi = np.maximum(hi, (sc.centres + sc.radii[:, None]).max(0))
        self.root_lo, self.root_hi = lo.astype(float), hi.astype(float)
        scale = 1.0 + float(np.max(np.abs(np.concatenate([lo, hi]))))
        self.tol = 64.0 * float(np.finfo(self.dtype).eps) * scale
        self.pad = 1e-9 * scale
        self._lock = threading.Lock()
        # nodes: 5D box (x, y, z, u, v), face, depth, first child (-1: leaf), list start and length
        self.lo5 = np.tile(np.r_[lo, -1.0, -1.0], (6, 1))
        self.hi5 = np.tile(np.r_[hi, 1.0, 1.0], (6, 1))
        self.face = np.arange(6, dtype=np.int8)
        self.depth = np.zeros(6, np.int8)
        self.child = np.full(6, -1, np.int32)
        every = np.arange(sc.n, dtype=np.int32)
        self.pool = np.concatenate([self._sorted(every, k) for k in range(6)]) if sc.n else np.zeros(0, np.int32)
        self.start = (np.arange(6) * sc.n).astype(np.int64)
        self.length = np.full(6, sc.n, np.int64)
        self.live = 6 * sc.n

    # -- geometry --------------------------------------------------------------------------------
    def _box_lb(self, sph: np.ndarray, node: np.ndarray, lo5=None, hi5=None) -> np.ndarray:
        """dist(c_j, origin box of node) - r_j, clamped at 0, minus the rounding margin."""
        lo5 = self.lo5 if lo5 is None else lo5
        hi5 = self.hi5 if hi5 is None else hi5
        c = self.scene.centres[sph]
        g = np.maximum(np.maximum(lo5[node, :3] - c, c - hi5[node, :3]), 0.0)
        return np.maximum(np.sqrt(g[:, 0] * g[:, 0] + g[:, 1] * g[:, 1] + g[:, 2] * g[:, 2]) - self.scene.radii[sph], 0.0) - self.tol

    def _sorted(self, sph: np.ndarray, node: int) -> np.ndarray:
        lb = self._box_lb(sph, np.full(sph.size, node))
        return sph[np.lexsort((sph, lb))].astype(np.int32)

    def _beam(self, nodes: np.ndarray):
        """Bounding ball (centre, radius) of the origin boxes and bounding cones of the pyramids."""
        lo, hi = self.lo5[nodes], self.hi5[nodes]
        m = (lo[:, :3] + hi[:, :3]) / 2
        rho = np.linalg.norm(hi[:, :3] - lo[:, :3], axis=1) / 2 * (1 + 1e-12) + self.pad
        a, theta = rect_cones(self.face[nodes], lo[:, 3], lo[:, 4], hi[:, 3], hi[:, 4])
        return m, rho, a, theta

    # -- lazy subdivision ------------------------------------------------------------------------
    def _split(self, parents: np.ndarray) -> None:
        """Split leaves ``parents`` (one pass): two children each, lists filtered by the beam test."""
        k = parents.size
        base = self.child.size
        dim = self.depth[parents].astype(np.int64) % 5
        rows = np.arange(k)
        mid = (self.lo5[parents, dim] + self.hi5[parents, dim]) / 2
        clo = np.repeat(self.lo5[parents], 2, axis=0)
        chi = np.repeat(self.hi5[parents], 2, axis=0)
        chi[2 * rows, dim] = mid
        clo[2 * rows + 1, dim] = mid
        self.lo5 = np.concatenate([self.lo5, clo])
        self.hi5 = np.concatenate([self.hi5, chi])
        self.face = np.concatenate([self.face, np.repeat(self.face[parents], 2)])
        self.depth = np.concatenate([self.depth, np.repeat(self.depth[parents] + 1, 2).astype(np.int8)])
        self.child = np.concatenate([self.child, np.full(2 * k, -1, np.int32)])
        self.child[parents] = base + 2 * rows
        # candidates: every parent entry against both children
        plen = self.length[parents]
        pair_parent = np.repeat(rows, plen)
        entry = np.repeat(self.start[parents], plen) + (np.arange(pair_parent.size) - np.repeat(np.cumsum(plen) - plen, plen))
        sph = self.pool[entry].astype(np.int64)
        kids = base + 2 * np.repeat(pair_parent, 2) + np.tile([0, 1], pair_parent.size)
        sph2 = np.repeat(sph, 2)
        m, rho, a, theta = self._beam(np.arange(base, base + 2 * k))
        loc = kids - base
        w = self.scene.centres[sph2] - m[loc]
        dist = np.sqrt(np.einsum("ij,ij->i", w, w))
        keep = cone_meets(a[loc], theta[loc], w, dist, self.scene.radii[sph2] + rho[loc])
        kids, sph2 = kids[keep], sph2[keep]
        lb = self._box_lb(sph2, kids)
        order = np.lexsort((sph2, lb, kids))
        kids, sph2 = kids[order], sph2[order]
        counts = np.bincount(kids - base, minlength=2 * k)
        self.start = np.concatenate([self.start, self.pool.size + np.cumsum(counts) - counts])
        self.length = np.concatenate([self.length, counts])
        self.pool = np.concatenate([self.pool, sph2.astype(np.int32)])
        self.live += int(counts.sum()) - int(plen.sum())
        self.length[parents] = 0
        if self.pool.size > 2 * self.live + 1024:
            self._compact()

    def _compact(self) -> None:
        """Drop the dead lists of split hypercubes from the pool (new arrays: readers keep theirs)."""
        lens = self.length
        entry = np.repeat(self.start, lens) + (np.arange(int(lens.sum())) - np.repeat(np.cumsum(lens) - lens, lens))
        self.pool = self.pool[entry]
        self.start = np.cumsum(lens) - lens

    def _locate(self, face, pt5, snap):
        """Leaf of each ray point (descend the binary trees: one loop step per depth level)."""
        lo5, hi5, child, depth = snap
        node = face.astype(np.int64)
        while True:
            c = child[node]
            inner = np.flatnonzero(c >= 0)
            if not inner.size:
                return node
            nd = node[inner]
            dim = depth[nd].astype(np.int64) % 5
            mid = (lo5[nd, dim] + hi5[nd, dim]) / 2
            node[inner] = c[inner] + (pt5[inner, dim] >= mid)

    def leaf_count(self) -> int:
        return int(np.sum(self.child < 0))

    def _structure_arrays(self):
        return [self.lo5, self.hi5, self.face, self.depth, self.child, self.pool[: self.pool.size], self.start, self.length]

    def info(self) -> dict:
        out = super().info()
        out.update(nodes=int(self.child.size), leaves=self.leaf_count(), candidates=int(self.live))
        return out

    # -- query -----------------------------------------------------------------------------------
    def _intersect(self, rays: Rays) -> Hits:
        m, sc = len(rays), self.scene
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests, steps = np.zeros(m, np.int64), np.zeros(m, np.int64)
        o, d = rays.origins, rays.directions
        t0, _, inbox = clip(o, d, self.root_lo, self.root_hi)
        sel = np.flatnonzero(inbox) if sc.n else np.zeros(0, np.int64)
        if not sel.size:
            return Hits(best_t, best_i, tests, steps)
        t0 = t0[sel] * (1.0 - 1e-9)  # a lower bound of the entry distance, whatever its rounding
        q = np.clip(o[sel] + t0[:, None] * d[sel], self.root_lo, self.root_hi)
        face, u, v = face_uv(d[sel])
        pt5 = np.column_stack([q, u, v])
        cap, deep = int(self.options["max_candidates"]), int(self.options["max_depth"])
        with self._lock:
            while True:
                snap = (self.lo5, self.hi5, self.child, self.depth)
                leaf = self._locate(face, pt5, snap)
                big = np.unique(leaf[(self.length[leaf] > cap) & (self.depth[leaf] < deep)])
                if not big.size:
                    break
                self._split(big)
            pool, start, length, lo5, hi5 = self.pool, self.start, self.length, self.lo5, self.hi5
        steps[sel] = self.depth[leaf] + 1
        self._scan(rays, sel, t0, leaf, pool, start[leaf], length[leaf], lo5, hi5, best_t, best_i, tests)
        return Hits(best_t, best_i, tests, steps)

    def _scan(self, rays, sel, t0, leaf, pool, start, length, lo5, hi5, best_t, best_i, tests) -> None:
        """Each ray walks its leaf's sorted list in doubling chunks, tests entries whose lower
        bound (entry distance + box lb) is <= its best hit, and retires when the next one is not."""
        sc, own = self.scene, rays.origin_sphere
        pos, size = 0, 8
        active = np.flatnonzero(length > 0)
        tr, tl = [], []
        while active.size:
            take = np.minimum(length[active] - pos, size)
            rl = np.repeat(active, take)
            entry = np.repeat(start[active] + pos, take) + (np.arange(rl.size) - np.repeat(np.cumsum(take) - take, take))
            sph = pool[entry].astype(np.int64)
            lb = t0[rl] * (1.0 - 1e-9) + self._box_lb(sph, leaf[rl], lo5, hi5)
            ray = sel[rl]
            go = (lb <= best_t[ray]) & (sph != own[ray])
            ray, sph, lb = ray[go], sph[go], lb[go]
            t = pair_hits(rays.origins[ray], rays.directions[ray], sc.centres[sph], sc.radii[sph], self.dtype)
            nearest(ray, t, sph, best_t, best_i)
            tr.append(ray), tl.append(lb)
            pos += size
            size *= 2
            nxt = active[length[active] > pos]
            if nxt.size:
                e = pool[start[nxt] + pos].astype(np.int64)
                nxt = nxt[t0[nxt] * (1.0 - 1e-9) + self._box_lb(e, leaf[nxt], lo5, hi5) <= best_t[sel[nxt]]]
            active = nxt
        if tr:
            ray, lb = np.concatenate(tr), np.concatenate(tl)
            np.add.at(tests, ray[lb <= best_t[ray]], 1)
