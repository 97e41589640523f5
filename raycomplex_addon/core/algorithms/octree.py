"""The octree (Glassner 1984; section 5.2 of the paper) with the parametric top-down traversal of
Revelles, Urena and Lastra, "An efficient parametric algorithm for octree traversal" (WSCG 2000).

A node holding more than ``leaf_size`` spheres below ``max_depth`` is split into its 8 octants
(Glassner's rule; ``max_growth`` refuses splits that copy instead of sort); leaves list the spheres
meeting them (``cell_test`` ``exact``, Arvo's test, or ``weak``, the paper's criterion).  Rays run in
lock step, one leaf per iteration, by Revelles' first_node/new_node rules (section 3 of that paper).
Coordinates: build and traversal are local to ``ref`` (:mod:`geometry.frame`), so the margin and N_I do not
depend on where the scene sits; origins beyond ``frame.FAR_OCTREE`` sizes get the brute force.

Invariants: every plane is one float, cen + half (i 2^(1-L) - 1), whatever level names it, and lists
use a radius padded by 2^-40 of the root's size, so rounding never loses a sphere; answers
bit-identical to the brute force (:func:`kernel.pair_hits`, :func:`kernel.nearest`); a ray stops in the
leaf holding its best hit; N_I counts the spheres of each leaf entered (once per ray with ``mailbox``),
``Hits.steps`` the nodes entered (internal + leaves).  Lengths in the scene's unit, memory in bytes.
Storage, traversal and the Table 1 erratum of Revelles et al.: docs/algorithms/octree.md.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..accelerator import (Accelerator, Hits, Option, Trace, choice, nonnegative_int, parse_bool, positive_float,
                           positive_int, register)
from ..accelerator import Integer
from ..geometry import frame
from ..geometry.kernel import line_disc, nearest, pair_hits
from ..geometry.slab import GAMMA3, clip
from ..jit import runtime as jit_runtime
from ..model.rays import Rays
from ..traversal import RayState, WorkingSet

MAX_DEPTH_LIMIT = 40  # beyond ~50 halvings a float64 box stops shrinking
REF_BYTES = 1500  # [bytes per sphere] the build's peak at the default max_growth (calibrated in a test)
MAX_REFS_PER_SPHERE = 200  # a build beyond this many references per sphere is refused (memory)
_BITS = np.array([1, 2, 4], dtype=np.uint8)
_CHILD_BITS = ((np.arange(8)[:, None] >> np.arange(3)[None, :]) & 1).astype(bool)  # (8, 3): bit k of j


def _index_dtype(largest: int):
    return np.int32 if largest < 2**31 - 1 else np.int64


@dataclass(eq=False)
class OctreeRays(RayState):
    """Revelles' traversal state of the active rays (one column per ray; (3, k) arrays per axis).

    ``ray`` block ids (ascending), ``o``/``d``/``inv_d`` origin (local coordinates), direction and 1/d,
    ``t_cur`` the parameter where the ray enters its current node, ``ijk`` the node's integer
    coordinates at ``level``, ``node`` its id, ``own`` the sphere the ray leaves (-1: none), and the
    counters ``tests`` (N_I), ``leaves`` and ``internal`` (nodes entered); with ``mailbox`` the spheres
    tested so far, ``hist`` (k, width) padded with -1, and their number ``hcount``."""

    RAY_AXIS = {"hist": 0}

    # fields parallel to grid.GridRays' (each traversal's own state; the shared rules are RayState's)
    ray: np.ndarray
    o: np.ndarray
    d: np.ndarray
    inv_d: np.ndarray
    t_cur: np.ndarray
    ijk: np.ndarray
    level: np.ndarray
    node: np.ndarray
    own: np.ndarray
    tests: np.ndarray
    leaves: np.ndarray
    internal: np.ndarray
    hist: np.ndarray | None = None
    hcount: np.ndarray | None = None

    def concat(self, other: "OctreeRays") -> "OctreeRays":
        if self.hist is not None:  # the histories padded to one width
            w = max(self.hist.shape[1], other.hist.shape[1])
            pad = lambda h: h if h.shape[1] == w else np.pad(h, ((0, 0), (0, w - h.shape[1])), constant_values=-1)
            self.hist, other.hist = pad(self.hist), pad(other.hist)
        return super().concat(other)


@register
class Octree(Accelerator):
    name = "octree"
    BACKENDS = ("numpy", "numba")
    OPTIONS = {
        "leaf_size": Option(8, nonnegative_int(), "split a node while it holds more than this many spheres"),
        "max_depth": Option(12, nonnegative_int(MAX_DEPTH_LIMIT), "never split a node at this depth (root: depth 0)"),
        "max_growth": Option(4.0, positive_float(inf=True), "refuse a split whose children hold more than this many times the node's "
                                                           "references (inf: Glassner's rule alone)"),
        "cell_test": Option("exact", choice("exact", "weak"), "sphere/cell criterion: exact (Arvo) or weak (bounding boxes overlap)"),
        # off by default, unlike the grid and Voronoi (whose mailboxes are exact with no per-ray memory):
        # the octree's needs a per-ray history of tested spheres, which costs time on every leaf
        "mailbox": Option(False, parse_bool, "test each sphere at most once per ray (a per-ray history of tested spheres)",
                          query=True),
        "in_flight": Option(32768, Integer(2), "rays traversed in lock step per block (refilled as rays finish)"),
    }
    COMMON = {**Accelerator.COMMON, "block": Option(131072, positive_int(), "rays per block")}
    MEMORY_OPTIONS = ("leaf_size", "max_depth", "max_growth")

    @classmethod
    def estimate_memory_bytes(cls, scene, opt) -> int:
        """About REF_BYTES per sphere: the build's per-level (node, sphere) pairs and child masks
        dominate (the finished tree keeps about a tenth of it); the references per sphere grow with
        the occupancy (twice at c = 50 %) and the growth cap up to min(max_growth, 8) (see the calibration test)."""
        growth = min(float(opt["max_growth"]), 8.0)
        return int(scene.n * REF_BYTES * (1.0 + min(scene.c, 100.0) / 50.0) * max(growth, 1.0) / 4.0) + 4096

    # -- build -------------------------------------------------------------------------------------
    def _build(self) -> None:
        """Build the octree level by level, vectorised over the nodes and (node, sphere) pairs of a level.

        The root is the box holding every sphere whole, centred on the scene's box (``cen``, ``half``: planes
        cen + half (i 2^(1-L) - 1)); a node is split into its 8 octants while it holds more than ``leaf_size``
        spheres below ``max_depth``, unless its children would hold more than ``max_growth`` times its
        references; a sphere goes to the octants its ball (``exact``) or box (``weak``), grown by ``margin``
        (2^-40 of the root's size), meets.  Sets ``first_child``, ``parent``, ``depth``, the leaves' CSR lists
        (``offsets``, ``spheres``), the float32 filter copies ``entry`` (4, entries) and the dense top.
        Raises ValueError when a level would hold more than MAX_REFS_PER_SPHERE references per sphere."""
        sc = self.scene
        n = sc.n
        self.ref = frame.local_origin(sc.centres)
        c_local = sc.centres - self.ref if np.any(self.ref) else sc.centres
        lo, hi = (np.asarray(b, dtype=np.float64) - self.ref for b in sc.bounds)
        if n:
            lo = np.minimum(lo, (c_local - sc.radii[:, None]).min(axis=0))
            hi = np.maximum(hi, (c_local + sc.radii[:, None]).max(axis=0))
        size = float(max(np.max(hi - lo), np.max(np.abs(lo)), np.max(np.abs(hi)), 1e-300))
        self.local_scale = frame.local_scale(lo, hi)
        self.margin = size * 2.0**-40
        if self.dtype == np.float32:  # the float32 kernel sees every coordinate rounded (eps32 |x|)
            self.margin = max(self.margin, frame.float32_pad(self.local_scale, self.ref))
        # planes are cen + half * (i 2^(1 - level) - 1): the root's mid-planes pass exactly through
        # the centre of the scene's box (an eye there lies on them, and gains no degenerate cells)
        self.cen = ((np.asarray(sc.box_lo, np.float64) - self.ref) + (np.asarray(sc.box_hi, np.float64) - self.ref)) * 0.5
        self.half = np.maximum(self.cen - lo, hi - self.cen) + self.margin
        self._root_lo, self._root_hi = self._plane(np.zeros(3), 0), self._plane(np.full(3, 2), 1)
        self.rmax = float(sc.radii.max()) if n else 0.0
        leaf_size, max_depth = int(self.options["leaf_size"]), int(self.options["max_depth"])
        growth, exact = float(self.options["max_growth"]), self.options["cell_test"] == "exact"
        centres, radii = c_local, sc.radii + self.margin

        level_fc, level_parent, level_leaf_node, level_leaf_sph, level_leaf_lo, level_ijk = [], [], [], [], [], []
        ijk = np.zeros((1, 3), dtype=np.int64)  # integer coordinates of the level's nodes
        parent = np.full(1, -1, dtype=np.int64)
        pn = np.zeros(n, dtype=np.int64)  # (node, sphere) pairs of the current level, sorted by node
        ps = np.arange(n, dtype=np.int64)
        base, depth = 0, 0
        while True:
            k = ijk.shape[0]
            cnt = np.bincount(pn, minlength=k)
            split = (cnt > leaf_size) if depth < max_depth else np.zeros(k, dtype=bool)
            cell_lo = self._plane(ijk, depth)
            if split.any():
                on = split[pn]
                cpn, cps = pn[on], ps[on]
                cell_hi = self._plane(ijk + 1, depth)
                mid = self._plane(2 * ijk + 1, depth + 1)
                mask = self._child_mask(cell_lo.take(cpn, axis=0), mid.take(cpn, axis=0), cell_hi.take(cpn, axis=0),
                                        centres.take(cps, axis=0), radii.take(cps), exact)
                child_refs = np.bincount(cpn, weights=self._row_counts(mask), minlength=k)
                if growth != np.inf:
                    split &= child_refs <= growth * cnt
            fc = np.full(k, -1, dtype=np.int64)
            rank = np.cumsum(split) - 1
            next_base = base + k
            fc[split] = next_base + 8 * rank[split]
            level_fc.append(fc)
            level_parent.append(parent)
            leaf_pair = ~split[pn]
            level_leaf_node.append(pn[leaf_pair] + base)
            level_leaf_sph.append(ps[leaf_pair])
            level_leaf_lo.append(cell_lo.take(pn[leaf_pair], axis=0))
            level_ijk.append(ijk)
            if not split.any():
                break
            # the 8 children of each split node, consecutive, child index = x | y << 1 | z << 2
            sp = np.flatnonzero(split)
            ijk = (2 * ijk[sp][:, None, :] + _CHILD_BITS[None, :, :]).reshape(-1, 3)
            parent = np.repeat(sp + base, 8)
            acc = split[cpn]
            refs = int(mask[acc].sum())
            if refs > MAX_REFS_PER_SPHERE * n + 10**6:
                raise ValueError(f"octree: depth {depth + 1} would hold {refs} sphere references for n={n} (more than "
                                 f"{MAX_REFS_PER_SPHERE} per sphere); raise leaf_size={leaf_size} or lower "
                                 f"max_depth={max_depth} or max_growth={growth}")
            pair_i, child_j = np.nonzero(mask[acc])
            child = 8 * rank[cpn[acc][pair_i]] + child_j
            order = np.argsort(child, kind="stable")  # spheres stay in index order inside a node
            pn, ps = child[order], cps[acc][pair_i][order]
            base, depth = next_base, depth + 1

        nodes = base + k
        idx = _index_dtype(max(nodes, n))
        self.first_child = np.concatenate(level_fc).astype(idx)
        self.parent = np.concatenate(level_parent).astype(idx)
        self.depth = np.concatenate([np.full(len(f), d, np.uint8) for d, f in enumerate(level_fc)])
        leaf_node = np.concatenate(level_leaf_node)
        self.offsets = np.zeros(nodes + 1, dtype=_index_dtype(leaf_node.size))
        np.cumsum(np.bincount(leaf_node, minlength=nodes), out=self.offsets[1:])
        sph = np.concatenate(level_leaf_sph)
        self.spheres = sph.astype(_index_dtype(n))
        # the float32 filter's copy of each entry: centre relative to its leaf's lower corner, r^2
        self.entry = np.empty((4, sph.size), dtype=np.float32)  # axis-major, like the ray state
        self.entry[:3] = (centres.take(sph, axis=0) - np.concatenate(level_leaf_lo)).T
        self.entry[3] = sc.radii[sph] ** 2
        self.tree_depth = depth
        self._scale = np.ldexp(1.0, 1 - np.arange(depth + 2))  # 2^(1 - level)
        self._diag = float(np.sqrt(np.sum(self.half**2))) * self._scale  # cell diagonal per level
        self._build_top(level_ijk, level_fc, nodes)

    def _build_top(self, level_ijk, level_fc, nodes) -> None:
        """The dense top: for each cell of the regular 2^D0 grid (D0 the deepest level with 8^D0 <= the
        node count), the deepest node at depth <= D0 holding it.  It starts a ray at the node the first
        descent of Revelles' traversal reaches, in one step instead of D0 (see ``_start``)."""
        d0 = 0
        while d0 < self.tree_depth and 8 ** (d0 + 1) <= nodes:
            d0 += 1
        side = 1 << d0
        top = np.zeros(side**3, dtype=self.first_child.dtype)
        base = 0
        for lev in range(d0 + 1):
            ijk, fc = level_ijk[lev], level_fc[lev]
            ids = np.arange(base, base + fc.size)
            base += fc.size
            pick = np.ones(fc.size, bool) if lev == d0 else fc < 0
            s_ = 1 << (d0 - lev)
            g = np.arange(s_)
            sub = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
            cell = ijk[pick][:, None, :] * s_ + sub[None, :, :]
            top[((cell[..., 0] * side + cell[..., 1]) * side + cell[..., 2]).ravel()] = np.repeat(ids[pick], sub.shape[0])
        self.top, self.top_depth = top, d0

    @property
    def root_lo(self) -> np.ndarray:
        """The root's lower corner in world coordinates (rounded outward)."""
        return frame.to_world(self._root_lo, self.ref, lower=True)

    @property
    def root_hi(self) -> np.ndarray:
        return frame.to_world(self._root_hi, self.ref, lower=False)

    def plane(self, i, level) -> np.ndarray:
        """:meth:`_plane` in world coordinates."""
        return self._plane(i, level) + self.ref

    def _plane(self, i, level) -> np.ndarray:
        """Local coordinates of the planes with integer index ``i`` at ``level``: cen + half (i 2^(1-level) - 1).

        i 2^(1-level) - 1 is exact, so a plane has one float whatever level names it (the mid-plane of
        a node is its children's face); the build and the traversal both use this formula."""
        s = np.ldexp(1.0, 1 - np.asarray(level))
        u = np.asarray(i, dtype=np.float64) * (s if np.ndim(s) == 0 else s[:, None])
        return self.cen + self.half * (u - 1.0)

    @staticmethod
    def _child_mask(plo, mid, phi, c, r, exact: bool) -> np.ndarray:
        """(P, 8) which octants of each pair's node the sphere meets (closed cells); column j is the
        child x | y << 1 | z << 2 (built as a (P, z, y, x) array)."""
        if exact:  # Arvo: per-axis squared distance from the centre to each half, summed
            half = []
            for a in range(3):
                ca = c[:, a]
                dl = np.maximum(np.maximum(plo[:, a] - ca, ca - mid[:, a]), 0.0)
                du = np.maximum(np.maximum(mid[:, a] - ca, ca - phi[:, a]), 0.0)
                half.append(np.stack([dl * dl, du * du], axis=1))
            d2 = half[0][:, None, None, :] + half[1][:, None, :, None] + half[2][:, :, None, None]
            return (d2 <= (r * r)[:, None, None, None]).reshape(-1, 8)
        side = [np.stack([c[:, a] - r <= mid[:, a], c[:, a] + r >= mid[:, a]], axis=1) for a in range(3)]
        return (side[0][:, None, None, :] & side[1][:, None, :, None] & side[2][:, :, None, None]).reshape(-1, 8)

    @staticmethod
    def _row_counts(mask: np.ndarray) -> np.ndarray:
        """Number of True per row of a C-contiguous (P, 8) bool mask (the bytes of one uint64, summed
        by a multiply: each byte is 0 or 1, so no carry crosses a byte)."""
        v = np.ascontiguousarray(mask).view(np.uint64).ravel()
        return ((v * np.uint64(0x0101010101010101)) >> np.uint64(56)).astype(np.int64)

    def _structure_arrays(self):
        return [self.first_child, self.parent, self.depth, self.offsets, self.spheres, self.entry, self.top]

    # -- statistics of the tree -------------------------------------------------------------------
    def depth_histogram(self) -> np.ndarray:
        """Leaves per depth (index: depth, root 0)."""
        return np.bincount(self.depth[self.first_child < 0], minlength=self.tree_depth + 1)

    def structure_stats(self) -> dict:
        leaf = self.first_child < 0
        occ = np.diff(self.offsets)[leaf]
        return {"nodes": int(leaf.size), "leaves": int(leaf.sum()), "internal": int((~leaf).sum()),
                "depth": int(self.tree_depth), "depth_histogram": self.depth_histogram().tolist(),
                "references": int(self.spheres.size), "refs_per_sphere": self.spheres.size / max(self.scene.n, 1),
                "leaf_occupancy_mean": float(occ.mean()), "leaf_occupancy_max": int(occ.max(initial=0)),
                "empty_leaves": int((occ == 0).sum()), "memory_bytes": self.memory_bytes}

    def info(self) -> dict:
        return {**super().info(), "structure": self.structure_stats()}

    # -- queries ----------------------------------------------------------------------------------
    def _intersect(self, rays: Rays) -> Hits:
        return self._answer(rays)[0]

    def trace(self, origin, direction, origin_sphere: int = -1) -> Trace:
        """The leaves one ray enters (kind ``"nodes"``), from the traversal that answers batches.

        ``regions`` are the leaves' node ids in entering order, ``boxes`` their [lo, hi] in world
        coordinates, ``tested[k]`` the spheres tested in leaf k (its list less the own sphere and, with
        ``mailbox``, less the spheres tested before).  ``steps`` is ``Hits.steps``: the leaves plus the
        internal nodes entered on the way down to them, so ``steps - len(regions)`` internal nodes (see
        :meth:`intersect_stats`).  A ray beyond the margin's cover gets the brute force: one region -1
        (the root's box) testing every sphere but its own."""
        rays = self._trace_ray(origin, direction, origin_sphere)
        path = []
        hits = self._answer(rays, path)[0]
        regions = [p[0] for p in path]
        tested = [p[1] for p in path]
        boxes = np.zeros((len(path), 2, 3))
        for j, (node, _, ijk, level) in enumerate(path):
            boxes[j, 0] = frame.to_world(self._plane(ijk, level), self.ref, lower=True)
            boxes[j, 1] = frame.to_world(self._plane(ijk + 1, level), self.ref, lower=False)
        if hits.tests[0] and not path:  # the brute force (far origin)
            own = int(rays.origin_sphere[0])
            regions, tested = [-1], [np.setdiff1d(np.arange(self.scene.n), [own])]
            boxes = np.stack([self.root_lo, self.root_hi])[None]
        return Trace("nodes", regions, tested, int(hits.index[0]), float(hits.t[0]), int(hits.steps[0]), boxes)

    def intersect_stats(self, rays: Rays) -> tuple[Hits, dict]:
        """Like ``intersect``, plus per-ray counters: ``leaf_steps`` (leaves visited) and
        ``internal_steps`` (internal nodes entered); ``Hits.steps`` is their sum."""
        self._check_rays(rays)
        if self.backend == "numba":
            with jit_runtime.launch(int(self.options["workers"])):
                hits, leaf_steps, internal_steps = self._answer_numba(rays)
            return hits, {"leaf_steps": leaf_steps, "internal_steps": internal_steps}
        m, block = len(rays), int(self.options["block"])
        spans = [slice(s, min(s + block, m)) for s in range(0, m, block)]
        workers = int(self.options["workers"]) or (os.cpu_count() or 1)
        if workers == 1 or len(spans) <= 1:
            parts = [self._answer(rays[s]) for s in spans]
        else:
            with ThreadPoolExecutor(max_workers=min(workers, len(spans))) as pool:
                parts = list(pool.map(lambda s: self._answer(rays[s]), spans))
        hits = Hits.concat([p[0] for p in parts])
        cat = (lambda i: np.concatenate([p[i] for p in parts])) if parts else (lambda i: np.zeros(0, np.int64))
        return hits, {"leaf_steps": cat(1), "internal_steps": cat(2)}

    def _answer(self, rays: Rays, path: list | None = None):
        """Answer one block: (Hits, leaf steps, internal steps) per ray (see the module docstring);
        ``path`` (a one-ray block, :meth:`trace`) gets (leaf, spheres tested, ijk, level) per leaf."""
        m = len(rays)
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        counts = np.zeros((3, m), np.int64)  # N_I, leaf steps, internal steps
        if m and self.scene.n:
            self._run(rays, best_t, best_i, counts, path)
        tests, leaf_steps, internal_steps = counts
        return Hits(best_t, best_i, tests, leaf_steps + internal_steps), leaf_steps, internal_steps

    def _intersect_numba(self, rays: Rays) -> Hits:
        return self._answer_numba(rays)[0]

    def _answer_numba(self, rays: Rays):
        """:meth:`_answer` for a whole batch by the compiled traversal (core/jit/octree.py: the same
        nodes, tests and steps per ray, rays in parallel); origins beyond the margin's cover get the
        brute force here, as in :meth:`_run`."""
        m, n, dt = len(rays), self.scene.n, self.dtype
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        counts = np.zeros((3, m), np.int64)  # N_I, leaf steps, internal steps
        if m and n:
            far = np.zeros(m, dtype=bool)
            scale = self.local_scale / 2.0  # as in _run's frame.far_rays
            world_limit = 2.0 * (float(np.max(np.abs(self.ref))) + scale)
            mailbox = bool(self.options["mailbox"])
            # rays per chunk: about 0.1-1 ms of traversal; with the mailbox each chunk clears n stamps, so
            # a chunk has at least n / 16 rays (the clearing a small part of its work)
            grain = max(256, n // 16) if mailbox else 256
            c64 = lambda a, t=np.float64: np.ascontiguousarray(a, dtype=t)  # one layout: one compiled signature
            # the exact test's spheres in float64, or rays and spheres in float32 (one signature for both
            # dtypes: the unused arrays empty)
            single = self.dtype == np.float32
            none = lambda *shape, t=np.float64: np.empty((0,) + shape, t)
            exact = ((none(3), none(), c64(rays.origins, dt), c64(rays.directions, dt), c64(self.scene.centres, dt),
                      c64(self.scene.radii, dt)) if single else
                     (c64(self.scene.centres), c64(self.scene.radii), none(3, t=np.float32), none(3, t=np.float32),
                      none(3, t=np.float32), none(t=np.float32)))
            jit_runtime.parallel_for(
                self._kernels().intersect, m,
                c64(rays.origins), c64(rays.directions), *exact, single, c64(rays.origin_sphere, np.int64),
                c64(self.ref), frame.FAR_OCTREE * scale, world_limit, single,
                self._root_lo, self._root_hi, 2.0 * GAMMA3, self.cen, self.half, self._scale, self.first_child,
                self.parent, self.depth, self.offsets, self.spheres, self.top, self.top_depth, mailbox, n,
                best_t, best_i, counts[0], counts[1], counts[2], far, grain=grain)
            if far.any():
                ids = np.flatnonzero(far)
                counts[0, ids] = frame.brute_force(rays.origins, rays.directions, rays.origin_sphere, self.scene.centres,
                                                   self.scene.radii, self.ref, self.dtype, ids, best_t, best_i)
        tests, leaf_steps, internal_steps = counts
        return Hits(best_t, best_i, tests, leaf_steps + internal_steps), leaf_steps, internal_steps

    def _fresh(self, rays, new, t_in, mailbox) -> "OctreeRays":
        """State of fresh rays, placed at the node the first descent reaches at depth <= D0."""
        k = new.size
        o = np.ascontiguousarray((rays.origins[new] - self.ref).T)  # local coordinates
        d = np.ascontiguousarray(rays.directions[new].T)
        with np.errstate(divide="ignore"):
            inv = 1.0 / d
        S = OctreeRays(ray=new, o=o, d=d, inv_d=inv, t_cur=t_in[new], ijk=np.zeros((3, k), np.int64),
                       level=np.zeros(k, np.int64), node=np.zeros(k, np.int64), own=rays.origin_sphere[new],
                       tests=np.zeros(k, np.int64), leaves=np.zeros(k, np.int64), internal=np.zeros(k, np.int64))
        if mailbox:
            S.hist, S.hcount = np.full((k, 16), -1, dtype=self.spheres.dtype), np.zeros(k, np.int64)
        self._start(S)
        S.internal = S.level.copy()  # the ancestors entered on the way down
        return S

    def _run(self, rays, best_t, best_i, counts, path=None) -> None:
        """Revelles' parametric traversal of the rays ``rays`` in lock step, one leaf per iteration.

        A :class:`traversal.WorkingSet` of ``in_flight`` rays (state :class:`OctreeRays`) is refilled from
        the rays meeting the root as others finish; each iteration descends every ray to the leaf holding it
        at t_cur (:meth:`_descend`), tests the leaf's list (float32 :meth:`_filter`, then
        :func:`kernel.pair_hits`, folded by :func:`kernel.nearest`), and pops to the next node through the
        leaf's mirrored far face (new_node).  ``path``: see :meth:`_answer`.

        Writes into ``best_t`` [unit], ``best_i`` (-1: miss) and ``counts`` (3, m: N_I, leaves, internal
        nodes entered) in place.  Invariant: a ray stops only when its best hit lies in the current leaf
        (t_best <= t_exit) or it leaves the root; with ``mailbox`` a sphere is tested at most once per ray."""
        o_local = rays.origins - self.ref
        t_in, _, enter = clip(o_local, rays.directions, self._root_lo, self._root_hi)
        far = frame.far_rays(o_local, self.local_scale / 2.0, frame.FAR_OCTREE, ref=self.ref, dtype=self.dtype)  # local_scale <= 2 size
        if far.any():  # beyond the margin's cover: the brute force
            ids = np.flatnonzero(far)
            counts[0, ids] = frame.brute_force(rays.origins, rays.directions, rays.origin_sphere, self.scene.centres,
                                               self.scene.radii, self.ref, self.dtype, ids, best_t, best_i)
            enter &= ~far
        queue = np.flatnonzero(enter)  # rays that meet the root, started in order as others finish
        has_own = bool((rays.origin_sphere[queue] >= 0).any())
        mailbox = bool(self.options["mailbox"])
        offs, sph_all, entry = self.offsets, self.spheres, self.entry
        centres, radii, origins = self.scene.centres, self.scene.radii, rays.origins  # raw: the exact test
        cen, half = self.cen[:, None], self.half[:, None]
        scale, diag = self._scale, self._diag
        work = WorkingSet(queue, int(self.options["in_flight"]), lambda new: self._fresh(rays, new, t_in, mailbox))
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            # a zero (or subnormal) component: the ray is parallel to that axis's planes
            has_zero = not bool(np.isfinite(1.0 / rays.directions[queue]).all())
            while work.refill():
                S = work.state
                k = len(S)
                # descend to the leaf holding the ray at t_cur (Revelles' first_node)
                inner = np.flatnonzero(self.first_child.take(S.node) >= 0)
                if inner.size:
                    self._descend(S, inner, has_zero)
                o, d, inv, tcur, ijk, level, node = S.o, S.d, S.inv_d, S.t_cur, S.ijk, S.level, S.node
                # the leaf: its box, and its exit through the mirrored far face (Revelles' new_node:
                # the smallest exit parameter); -0.0 is not negative, a zero component never mirrored
                neg = d < 0
                sc = scale.take(level)
                leaf_lo = cen + half * (ijk * sc - 1.0)
                t1 = (cen + half * ((ijk + ~neg) * sc - 1.0) - o) * inv
                if has_zero:
                    t1[~np.isfinite(inv)] = np.inf
                t_exit = np.minimum(np.minimum(t1[0], t1[1]), t1[2])
                axis = np.where(t1[0] == t_exit, 0, np.where(t1[1] == t_exit, 1, 2))
                rows = np.arange(k)
                # test every sphere on the leaf's list
                start = offs.take(node)
                cnt = (offs.take(node + 1) - start).astype(np.int64)
                total = int(cnt.sum())
                S.leaves += 1
                tested = np.zeros(0, np.int64)
                if total:
                    cum = np.cumsum(cnt)
                    pos = np.arange(total) + np.repeat(start - (cum - cnt), cnt)
                    passed = self._filter(o, d, tcur, leaf_lo, diag.take(level), cnt, entry, pos)
                    ntest, sph = cnt, None
                    if has_own or mailbox or path is not None:  # the own sphere is excluded, mailboxed ones skipped
                        pr = np.repeat(rows, cnt)
                        sph = sph_all.take(pos).astype(np.int64)
                        keep = sph != S.own.take(pr) if has_own else np.ones(total, dtype=bool)
                        if mailbox:
                            keep &= ~self._seen(S.hist, S.hcount, pr, sph)
                            S.hist = self._remember(S.hist, S.hcount, pr[keep], sph[keep], k)
                        if not keep.all():
                            ntest = np.bincount(pr[keep], minlength=k)
                            passed &= keep
                        tested = sph[keep]
                    S.tests += ntest
                    cand = np.flatnonzero(passed)
                    if cand.size:
                        pc = np.searchsorted(cum, cand, side="right")
                        sc_ = sph.take(cand) if sph is not None else sph_all.take(pos.take(cand)).astype(np.int64)
                        t = pair_hits(origins.take(S.ray.take(pc), axis=0), d.take(pc, axis=1).T, centres.take(sc_, axis=0),
                                      radii.take(sc_), self.dtype)
                        nearest(S.ray.take(pc), t, sc_, best_t, best_i)
                if path is not None:
                    path.append((int(node[0]), tested, ijk[:, 0].copy(), int(level[0])))
                # pop (Revelles' new_node, returning while the exit bit is set): the stack of mirrored
                # child indices is the binary expansion of the coordinate XOR a, so the levels to pop
                # are the trailing ones of the mirrored coordinate on the exit axis
                flat = axis * k + rows  # (axis, ray) in the (3, k) arrays, flattened
                i_ax = ijk.reshape(-1).take(flat)
                step = 1 - 2 * neg.reshape(-1).take(flat).astype(np.int64)
                nxt = i_ax + step
                # stop: the best hit lies in this leaf (t_best <= t_exit), or the ray leaves the root
                go = (best_t.take(S.ray) > t_exit) & (nxt >= 0) & (nxt < (np.int64(1) << level))
                if not go.all():
                    done = np.flatnonzero(~go)
                    out = S.ray.take(done)
                    for r, v in enumerate((S.tests, S.leaves, S.internal)):
                        counts[r, out] = v.take(done)
                    keep_i = np.flatnonzero(go)
                    S = work.keep(go)
                    i_ax, nxt, step, axis, t_exit = (v.take(keep_i) for v in (i_ax, nxt, step, axis, t_exit))
                    k = keep_i.size
                    rows = np.arange(k)
                up = np.frexp((i_ax ^ nxt).astype(np.float64))[1] - 1  # levels above the leaf
                node = S.node.copy()
                for s_ in range(int(up.max(initial=0))):
                    sel = np.flatnonzero(up > s_)
                    node[sel] = self.parent.take(node.take(sel))
                S.ijk >>= up
                S.ijk.reshape(-1)[axis * k + rows] = nxt >> up
                S.level -= up
                S.node = node + (step << axis)
                S.t_cur = t_exit

    def _descend(self, S, inner, has_zero) -> None:
        """Take the rays ``inner`` (at internal nodes) down to the leaf holding them at t_cur, one
        level per pass (Revelles' first_node): bit k of the mirrored child index is set iff the
        mid-plane parameter t_mk <= t_cur, i.e. the actual child bit is (t_mk <= t_cur) XOR (d_k < 0);
        a zero component takes the side of the origin (on the plane: the lower child)."""
        fc_all, cen, half, scale = self.first_child, self.cen[:, None], self.half[:, None], self._scale
        o, d, inv = (np.take(v, inner, axis=1) for v in (S.o, S.d, S.inv_d))
        tc = S.t_cur.take(inner)
        neg = d < 0
        zero = ~np.isfinite(inv) if has_zero else None
        ijk, lev, node = np.take(S.ijk, inner, axis=1), S.level.take(inner), S.node.take(inner)
        lev0, idx = lev, inner
        fcn = fc_all.take(node)
        while True:
            i2 = 2 * ijk + 1
            mid = cen + half * (i2 * scale.take(lev + 1) - 1.0)
            bit = ((mid - o) * inv <= tc) ^ neg
            if has_zero:
                bit = np.where(zero, o > mid, bit)
            ijk = i2 - 1 + bit
            node = fcn + bit[0] + 2 * bit[1] + 4 * bit[2]
            lev = lev + 1
            fcn = fc_all.take(node)
            more = fcn >= 0
            if more.all():
                continue
            out = np.flatnonzero(~more)
            at = idx.take(out)
            for r in range(3):
                S.ijk[r, at] = ijk[r].take(out)
            S.level[at] = lev.take(out)
            S.node[at] = node.take(out)
            S.internal[at] += (lev - lev0).take(out)  # internal nodes entered
            if out.size == more.size:
                return
            keep = np.flatnonzero(more)
            o, inv, neg, ijk = (np.take(v, keep, axis=1) for v in (o, inv, neg, ijk))
            if has_zero:
                zero = np.take(zero, keep, axis=1)
            tc, lev, lev0, node, idx, fcn = (v.take(keep) for v in (tc, lev, lev0, node, idx, fcn))

    def _start(self, S) -> None:
        """Place fresh rays (state S at the root) at the node Revelles' first descent reaches at
        their entry parameter t_cur, stopping at depth D0 (the dense top): per axis the descent is a
        binary search, child bit = the ray is past the mid-plane, (t_m <= t_cur) XOR (d < 0), or the
        origin is above it for a zero component.  That predicate is monotone over the 2^D0 - 1 planes
        of depth D0, which are the same floats as the mid-planes of every level above (``plane``),
        so the cell index is the number of planes it holds for: estimated from the entry point and
        corrected until the predicate agrees at both neighbouring planes.  The ancestors entered on
        the way are counted as internal steps by the caller (the level of the node)."""
        d0 = self.top_depth
        if d0 == 0:
            return
        side = np.int64(1) << d0
        sc = self._scale[d0]
        cell = np.zeros(len(S), dtype=np.int64)
        for a in range(3):
            o, d, inv, tcur = S.o[a], S.d[a], S.inv_d[a], S.t_cur
            neg, zero = d < 0, ~np.isfinite(inv)
            c, h = self.cen[a], self.half[a]
            est = np.floor((o + tcur * d - (c - h)) / (2.0 * h) * side)
            i = np.clip(np.nan_to_num(est, nan=0.0), 0, side - 1).astype(np.int64)

            def past(j):  # the ray is past plane j of depth d0 (on its upper side)
                pl = c + h * (j * sc - 1.0)
                return np.where(zero[j_rows], o[j_rows] > pl, ((pl - o[j_rows]) * inv[j_rows] <= tcur[j_rows]) ^ neg[j_rows])

            todo = np.arange(i.size)
            while todo.size:
                j_rows = todo
                ii = i[todo]
                down = (ii >= 1) & ~past(ii)
                up = (ii + 1 <= side - 1) & past(np.minimum(ii + 1, side - 1))
                i[todo] = ii - down + up
                todo = todo[down | up]
            S.ijk[a] = i
            cell = cell * side + i
        node = self.top[cell].astype(np.int64)
        lev = self.depth[node].astype(np.int64)
        S.ijk >>= d0 - lev
        S.level = lev
        S.node = node

    def _filter(self, o, d, tcur, leaf_lo, diag, cnt, entry, pos) -> np.ndarray:
        """Which pairs the exact kernel may call a hit, by a float32 filter (one flag per pair).

        From q = o + t_cur d - leaf corner (a point of the ray near the leaf) and the entry's centre e
        relative to that corner, a hit needs r^2 - |f|^2 + (f.d)^2 >= 0 with f = e - q (the squared
        distance from the centre to the ray's line).  The pair is kept when that is >= -margin, with
        margin = 64 eps32 R^2 + 64 eps64 S^2 (R >= |f| + r: the float32 rounding of the casts and
        products; S bounds the coordinates: the float64 rounding of q and of the kernel's own disc),
        a few times the worst-case rounding, so no hit the kernel finds is dropped."""
        eps32, eps64 = float(np.finfo(np.float32).eps), float(np.finfo(np.float64).eps)
        q = o + tcur * d - leaf_lo
        reach = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]) + diag + 2.0 * self.rmax
        big = np.abs(o).sum(axis=0) + np.abs(tcur) + np.abs(leaf_lo).sum(axis=0) + reach
        margin = (64.0 * eps32) * reach * reach + (64.0 * eps64) * big * big
        if self.dtype == np.float32:  # r^2 - |l|^2 moves by < 2 (reach + shift) shift when inputs shift
            shift = frame.float32_shift(self.local_scale, self.ref)
            margin = margin + 4.0 * (reach + shift) * shift
        q32, d32 = q.astype(np.float32), d.astype(np.float32)
        fx = entry[0].take(pos) - np.repeat(q32[0], cnt)
        fy = entry[1].take(pos) - np.repeat(q32[1], cnt)
        fz = entry[2].take(pos) - np.repeat(q32[2], cnt)
        b = fx * np.repeat(d32[0], cnt)
        b += fy * np.repeat(d32[1], cnt)
        b += fz * np.repeat(d32[2], cnt)
        b = line_disc(fx, fy, fz, b, entry[3].take(pos))
        return b >= -np.repeat(margin.astype(np.float32), cnt)

    @staticmethod
    def _seen(hist, hcount, pr, sph) -> np.ndarray:
        """Which (ray, sphere) pairs were tested before (the mailbox): compare with each ray's history."""
        width = int(hcount[pr].max(initial=0))
        if width == 0:
            return np.zeros(pr.size, dtype=bool)
        return (hist[pr, :width] == sph[:, None]).any(axis=1)

    @staticmethod
    def _remember(hist, hcount, pr, sph, k):
        """Append the tested pairs to their rays' histories (pairs come grouped by ray)."""
        new = np.bincount(pr, minlength=k)
        need = int((hcount + new).max())
        if need > hist.shape[1]:
            grown = np.full((hist.shape[0], max(need, 2 * hist.shape[1])), -1, dtype=hist.dtype)
            grown[:, :hist.shape[1]] = hist
            hist = grown
        first = np.flatnonzero(np.r_[True, pr[1:] != pr[:-1]])
        rank = np.arange(pr.size) - np.repeat(first, np.diff(np.r_[first, pr.size]))
        hist[pr, hcount[pr] + rank] = sph
        hcount += new
        return hist
