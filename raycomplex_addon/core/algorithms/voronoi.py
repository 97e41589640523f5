"""Voronoi-diagram space partitioning (Marton, "Acceleration of ray tracing via Voronoi-diagrams",
Graphics Gems V, 1995, pp. 268-284; the paper's [Mar95a], sections 4 and 5.3, Table 6).

Cells are the Voronoi cells of the distinct sphere centres, from Qhull's Delaunay triangulation
(scipy, imported when a structure is built), closed by eight sentinel sites outside the box; each
lists the spheres meeting it (``cell_test``: ``weak``, the paper's criterion, or ``exact``, see
:mod:`voronoi_cells`).  A ray starts in the cell of the site nearest its box entry and walks from
cell to cell through the first bisector plane it crosses outward.

Invariants: adjacent cells compute the same crossing and zero-length steps cannot cycle, so no cell
is skipped; answers bit-identical to the brute force; N_I counts every sphere on each visited cell's
list (once per ray with ``mailbox``), ``steps`` the cells visited; sites, planes and the walk are local
to ``ref`` (:mod:`geometry.frame`).  ``stop``, ``eye_site``, ``boundary`` and ``cell_test="oopov"``
give Marton's OOPOV protocol.  Lengths in the scene's unit, memory in bytes.  Pads, tie rules, stop
rules and the OOPOV comparison: docs/algorithms/voronoi.md.
"""
from __future__ import annotations

import functools
import hashlib
import threading
import weakref
from dataclasses import dataclass

import numpy as np

from . import voronoi_cells as vc
from .. import _optional
from ..accelerator import Accelerator, Hits, Option, Trace, choice, parse_bool, parse_point, positive_int, register
from ..geometry import frame
from ..geometry.kernel import candidate_pairs, dot3, filter_coordinates, nearest, norm3, pair_hits
from ..geometry.slab import clip
from ..jit import runtime as jit_runtime
from ..model.rays import Rays
from ..traversal import RayState, WorkingSet

CELL_TESTS = ("exact", "weak", "oopov")
OOPOV_EPS = 1e-4  # [unit] global.h's EPS, the tolerance of OOPOV's sphere/half-space test
STOPS = ("early", "box", "walk")  # the walk kernel takes their index
BOUNDARIES = ("cube", "simplex")
SITE_BYTES = 9000  # [bytes per sphere] the build's peak (calibrated in a test)
PAD = 2.0**-30  # list padding, relative to the scene's local scale (frame.local_scale)
SENTINEL = 4.0  # sentinel cube half-side in half-diagonals of the spheres' box
CHUNK = 1 << 20  # (ray, sphere) or (pair, plane) entries processed at once: bounds the working memory
LIST_PAIRS = 1 << 22  # (sphere, cell) candidate pairs per chunk of the compiled list build


def scipy_spatial():
    """``scipy.spatial``, or an ImportError that says the Voronoi method needs it."""
    return _optional.scipy_spatial("the Voronoi method")


def unique_rows(c: np.ndarray):
    """Distinct rows of c (sorted) and, per row of c, the index of its distinct row (a lexsort, not
    np.unique, which is slow for rows in numpy 2)."""
    order = np.lexsort((c[:, 2], c[:, 1], c[:, 0]))
    cs = c[order]
    new = np.ones(len(c), dtype=bool)
    new[1:] = np.any(cs[1:] != cs[:-1], axis=1)
    inverse = np.empty(len(c), dtype=np.int32)
    inverse[order] = np.cumsum(new) - 1
    return cs[new], inverse


def morton_order(sites: np.ndarray, site_of: np.ndarray):
    """Sites renumbered along a Morton curve (10 bits per axis of their box; ties keep their order) and
    ``site_of`` remapped: cells near in space are near in memory, so a walk's consecutive cells (their
    planes, neighbours and lists) share cache lines (the walk is memory-bound: 1.4x faster at n = 10^5)."""
    if len(sites) < 2:
        return sites, site_of
    lo, hi = sites.min(axis=0), sites.max(axis=0)
    q = np.clip(((sites - lo) / np.maximum(hi - lo, 1e-300) * 1024.0).astype(np.int64), 0, 1023)
    code = np.zeros(len(sites), np.int64)
    for b in range(10):
        for a in range(3):
            code |= ((q[:, a] >> b) & 1) << (3 * b + a)
    perm = np.argsort(code, kind="stable")
    rank = np.empty_like(perm)
    rank[perm] = np.arange(perm.size)
    return sites[perm], rank[site_of].astype(np.int32)


def oopov_simplex(sites: np.ndarray) -> np.ndarray:
    """The four vertices of OOPOV's bounding simplex (Graphics Gems V ch. 5.5, ``VORONOI<3>::bound``)
    around ``sites``: face normals (1, 1, 1), (-1, 1, 1), (0, -1, 1), (0, 0, -1) (normalised), each face
    pushed out beyond the farthest site by half the sites' extent along its normal; vertex i is where
    faces i, i + 1, i + 2 (mod 4) meet."""
    nrm = np.array([[1.0, 1.0, 1.0], [-1.0, 1.0, 1.0], [0.0, -1.0, 1.0], [0.0, 0.0, -1.0]])
    nrm /= np.sqrt(np.sum(nrm * nrm, axis=1))[:, None]
    proj = sites @ nrm.T
    dmax, dmin = proj.max(axis=0), proj.min(axis=0)
    dmax = dmax + (dmax - dmin) * 0.5
    rows = [[(i + j) % 4 for j in range(3)] for i in range(4)]
    return np.array([np.linalg.solve(nrm[r], dmax[r]) for r in rows])


def bisector_planes(points: np.ndarray, i: np.ndarray, k: np.ndarray):
    """Unit normals (s_k - s_i) / |s_k - s_i| and offsets n . (s_i + s_k) / 2 of the bisector planes
    of site pairs (i, k): the half-space of site i is n . x <= w."""
    si, sk = points[i], points[k]
    nrm = sk - si
    unit = nrm / norm3(nrm)[:, None]  # fixed-order sums: the same planes under every numpy build
    return unit, dot3(unit, (si + sk) * 0.5)


@dataclass(frozen=True, eq=False)
class SiteDiagram:
    """What a Voronoi build takes from Qhull for its sites (the scene's distinct centres, the extra sites
    and the closing sites, relative to ``ref``), whatever ``cell_test``, ``stop`` or ``mailbox``: the
    Delaunay tetrahedra (``simplices``, ``neighbors``: the exact test's cell edges) and the neighbour
    CSR (``nbr_off``, ``nbr`` int32: neighbours in index order).  Shared read-only by every structure
    built on the same sites (:func:`delaunay_shared`); what is cheap to derive from it (the planes,
    the KD-tree) each build derives itself (:func:`walk_planes`), so a kept diagram costs about
    280 bytes per site."""

    simplices: np.ndarray
    neighbors: np.ndarray
    nbr_off: np.ndarray
    nbr: np.ndarray

    @property
    def nbytes(self) -> int:
        return int(self.simplices.nbytes + self.neighbors.nbytes + self.nbr_off.nbytes + self.nbr.nbytes)


def site_diagram(points: np.ndarray, S: int):
    """The :class:`SiteDiagram` of ``points`` (float64, C order; the first S are real sites, the rest
    closing sites), or None when Qhull fails or a real cell has fewer than 4 planes (then the build
    falls back to one cell)."""
    spatial = scipy_spatial()
    try:
        tri = spatial.Delaunay(points)
    except (spatial.QhullError, ValueError):
        return None
    indptr, indices = tri.vertex_neighbor_vertices
    cnt = np.diff(indptr[:S + 1]).astype(np.int64)
    if cnt.min() < 4:  # a real cell with fewer than 4 planes would be unbounded: Qhull misbehaved
        return None
    row = np.repeat(np.arange(S), cnt)
    nb = indices[:indptr[S]].astype(np.int64)
    order = np.argsort(row * len(points) + nb)  # rows in neighbour order (the walk's tie rule)
    return SiteDiagram(tri.simplices, tri.neighbors, np.concatenate([[0], np.cumsum(cnt)]).astype(np.int64),
                       nb[order].astype(np.int32))


def walk_planes(points: np.ndarray, S: int, diagram: SiteDiagram):
    """From a :class:`SiteDiagram`: the neighbours as int64, the walk planes n . x = h with n = s_k - s_i,
    h = (|s_k|^2 - |s_i|^2) / 2 (exactly antisymmetric: plane ki is bit for bit minus plane ik, so both
    cells compute the same crossing t) and the unit bisector planes (:func:`bisector_planes`)."""
    row = np.repeat(np.arange(S), np.diff(diagram.nbr_off))
    nb = diagram.nbr.astype(np.int64)
    px, py, pz = (np.ascontiguousarray(points[:, a]) for a in range(3))
    q = px * px + py * py + pz * pz
    planes = np.empty((nb.size, 4))
    planes[:, :3] = points[nb] - points[row]
    planes[:, 3] = (q[nb] - q[row]) * 0.5
    unit, w = bisector_planes(points, row, nb)
    return nb, planes, unit, w


SHARED_BYTES = 384 << 20  # [bytes] site diagrams kept, least recently used dropped first (the newest always kept):
# Table 6's 21 scenes need about 310 MB, each scene's cube and simplex diagrams, kept from its rows to its
# effect rows, which run after every scene's rows
_SHARED: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()  # scene -> {key: (points, diagram)}
_SHARED_ORDER: list = []  # [weakref to the scene, key, bytes], least recently used first
_SHARED_LOCK = threading.Lock()


def delaunay_shared(scene, points: np.ndarray, S: int):
    """:func:`site_diagram` of ``points``, computed once while ``scene`` lives: every Voronoi build on
    the same sites (other ``cell_test``, query options, the same ``boundary`` and ``eye_site``) reuses
    it, so Qhull runs once per site set (Table 6 builds each scene with three option sets, two of them
    on OOPOV's simplex).  Keyed by the scene and the exact bytes of the points (a hit is compared in
    full), dropped with its scene or past SHARED_BYTES."""
    key = (S, hashlib.blake2b(points.tobytes(), digest_size=16).digest())
    with _SHARED_LOCK:
        got = _SHARED.get(scene, {}).get(key)
        if got is not None and np.array_equal(got[0], points):
            for e in _SHARED_ORDER:  # most recently used last
                if e[1] == key and e[0]() is scene:
                    _SHARED_ORDER.remove(e)
                    _SHARED_ORDER.append(e)
                    break
            return got[1]
    diagram = site_diagram(points, S)
    with _SHARED_LOCK:
        _SHARED.setdefault(scene, {})[key] = (points.copy(), diagram)
        _SHARED_ORDER.append([weakref.ref(scene), key, points.nbytes + (diagram.nbytes if diagram else 0)])
        live = [e for e in _SHARED_ORDER if e[0]() is not None and e[1] in _SHARED.get(e[0](), ())]  # a dead scene's went with it
        while len(live) > 1 and sum(e[2] for e in live) > SHARED_BYTES:
            ref, old, _ = live.pop(0)
            _SHARED[ref()].pop(old, None)
        _SHARED_ORDER[:] = live
    return diagram


@dataclass(eq=False)
class VoronoiRays(RayState):
    """The walk's state of the active rays (one row per ray): ``ray`` block ids (ascending), ``o``/``d``
    (k, 3) origin (local coordinates) and direction, ``t_cur`` where the ray enters its cell, ``t_out``
    its box exit, ``own`` the sphere it leaves (-1: none), ``cell`` its current cell (site id)."""

    RAY_AXIS = {"o": 0, "d": 0}

    ray: np.ndarray
    o: np.ndarray
    d: np.ndarray
    t_cur: np.ndarray
    t_out: np.ndarray
    own: np.ndarray
    cell: np.ndarray


@register
class Voronoi(frame.WorldBox, Accelerator):
    name = "voronoi"
    BACKENDS = ("numpy", "numba")
    OPTIONS = {
        "cell_test": Option("exact", choice(*CELL_TESTS), "sphere on a cell's list: exact (meets the cell), weak (no bisector plane separates them) "
                                                         "or oopov (weak with OOPOV's test as published, see _weak)"),
        "mailbox": Option(True, parse_bool, "test a sphere at most once per ray", query=True),
        "stop": Option("early", choice(*STOPS), "early: stop in the cell holding the best hit or at the box exit; box: test every "
                                                "visited list until the box exit; walk: until the ray leaves the diagram (Marton's OOPOV)",
                       query=True),
        "eye_site": Option(None, parse_point, "an extra Voronoi site at x,y,z (OOPOV: the eye and its lights are sites; default none)"),
        "boundary": Option("cube", choice(*BOUNDARIES), "closing sites: cube (8 corners, 4 half-diagonals out) or "
                                                        "simplex (OOPOV's bounding tetrahedron, VORONOI<3>::bound)"),
    }
    COMMON = {**Accelerator.COMMON, "block": Option(65536, positive_int(), "rays per block")}

    @classmethod
    def estimate_memory_bytes(cls, scene, opt) -> int:
        """About SITE_BYTES per sphere (twice that at c = 50 %): the Delaunay tetrahedralisation
        (Qhull's and SciPy's arrays, about 6.5 tetrahedra per site) held while the neighbour lists and
        bisector planes are built; denser scenes list more spheres per cell."""
        return int(SITE_BYTES * (1.0 + min(scene.c, 100.0) / 50.0) * scene.n) + 4096
    MAX_STEPS = (4, 64)  # cap a, b: a ray still walking after a S + b steps goes to the brute force
    WORKING_SET = 8192  # active rays per walk step (refilled from the block as rays retire)

    # -- build -------------------------------------------------------------------------------------
    def _load_libraries(self) -> None:
        scipy_spatial()

    def _build(self) -> None:
        """Build the Voronoi structure of the scene's distinct centres (scipy's Qhull and cKDTree).

        Sites are the distinct centres plus eight sentinels (corners of a cube of half-side SENTINEL h about
        the box centre, h the box's half-diagonal), all relative to ``ref``; sets the Delaunay neighbour CSR
        (``nbr_off``, ``nbr``, neighbours in index order), the walk planes ``planes`` (n = s_k - s_i,
        h = (|s_k|^2 - |s_i|^2) / 2; plane ki is bit for bit minus plane ik), the cell lists
        (:meth:`_build_lists`) and the KD-tree of the sites.  Qhull's tetrahedra and the neighbour CSR
        depend on the sites alone: computed once per site set and scene, shared by its builds with other
        options (:func:`delaunay_shared`).  ``pad`` = PAD times the scene's scale [unit].
        Falls back to one cell holding every sphere when Qhull fails or a real cell has fewer than 4 planes."""
        sc = self.scene
        n = sc.n
        self.fallback = False
        self.S = 0
        self.ref = np.zeros(3)
        self._lo = self._hi = np.zeros(3)
        self.pad = self.scale = 0.0
        self._set_points(np.zeros((0, 3)))
        self.nbr_off, self.nbr = np.zeros(1, np.int64), np.zeros(0, np.int32)
        self.planes = np.zeros((0, 4))
        self.list_off, self.lists = np.zeros(1, np.int64), np.zeros(0, np.int32)
        self.site_of = np.zeros(0, np.int32)
        self.tree = None
        self.exact_fallback_cells = 0
        if n == 0:
            return
        self.ref = frame.local_origin(sc.centres)
        c, r = sc.centres - self.ref, sc.radii  # local coordinates
        lo, hi = (c - r[:, None]).min(axis=0), (c + r[:, None]).max(axis=0)
        self.scale = frame.local_scale(lo, hi)
        self.pad = PAD * self.scale
        if self.dtype == np.float32:  # the float32 kernel sees every coordinate rounded (eps32 |x|)
            self.pad = max(self.pad, frame.float32_pad(self.scale, self.ref))
        self._lo, self._hi = lo - self.pad, hi + self.pad
        sites, self.site_of = morton_order(*unique_rows(c))
        rel = np.vstack([sites, self._extra_sites(sites)])  # the eye site last (OOPOV's sites)
        S = self.S = rel.shape[0]
        self._set_points(np.vstack([rel, self._sentinels(rel)]))
        shared = delaunay_shared(sc, self.points, S)  # one Qhull run per site set, whatever the options
        if shared is None:  # Qhull failed, or a real cell with fewer than 4 planes (unbounded): Qhull misbehaved
            self._single_cell()
            return
        self.nbr_off, self.nbr = shared.nbr_off, shared.nbr
        self._nbr64, self.planes, self._unit, self._w = walk_planes(self.points, S, shared)  # _unit, _w: build only
        self._tri = shared  # build only: the tetrahedra, for the exact test's edges
        self._build_lists()
        del self._tri, self._unit, self._w
        self.tree = scipy_spatial().cKDTree(rel)  # the real sites (centres and the eye site)
        if self.backend == "numba":
            self._kernel_structure  # the walk's cell records, laid out once here rather than in the first batch

    def _extra_sites(self, sites: np.ndarray) -> np.ndarray:
        """Option ``eye_site`` in local coordinates, (1, 3), or (0, 3) when unset or equal to a centre
        (OOPOV merges coinciding sites; its lights at the eye merge with it)."""
        eye = self.options.get("eye_site")
        if eye is None:
            return np.zeros((0, 3))
        e = np.asarray(eye, dtype=float) - self.ref
        if np.any(np.all(sites == e, axis=1)):
            return np.zeros((0, 3))
        return e[None, :]

    def _sentinels(self, rel: np.ndarray) -> np.ndarray:
        """The closing sites (option ``boundary``): ``cube``, the corners of a cube of half-side SENTINEL h
        about the centre of the box of the spheres and the extra sites (h its half-diagonal), or ``simplex``,
        OOPOV's bounding tetrahedron of the sites (:func:`oopov_simplex`)."""
        if self.options.get("boundary", "cube") == "simplex":
            return oopov_simplex(rel)
        lo, hi = np.minimum(self._lo, rel.min(axis=0)), np.maximum(self._hi, rel.max(axis=0))
        h = 0.5 * float(np.sqrt(np.sum((hi - lo) ** 2)))
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
        return (lo + hi) * 0.5 + SENTINEL * h * corners

    def _set_points(self, pts: np.ndarray) -> None:
        """Sites (and sentinels) relative to ``ref``: coordinates as separate arrays, |s|^2 (for the walk)."""
        self.points = np.ascontiguousarray(pts, dtype=np.float64)
        self.px, self.py, self.pz = (np.ascontiguousarray(self.points[:, a]) for a in range(3))
        self.q = self.px * self.px + self.py * self.py + self.pz * self.pz

    def _single_cell(self) -> None:
        """Qhull failed: one cell holding every sphere (the brute force), still exact."""
        n = self.scene.n
        self.fallback, self.S = True, 1
        self._set_points(np.zeros((1, 3)))
        self.nbr_off, self.nbr = np.zeros(2, np.int64), np.zeros(0, np.int32)
        self.list_off = np.array([0, n], np.int64)
        self.lists = np.arange(n, dtype=np.int32)
        self.site_of = np.zeros(n, np.int32)

    def cell_planes(self, i: int):
        """Bisector planes of cell i: unit normals (k, 3) and offsets (k,), n . x <= w inside
        (coordinates relative to ``ref``)."""
        a, b = int(self.nbr_off[i]), int(self.nbr_off[i + 1])
        return bisector_planes(self.points, np.full(b - a, i), self.nbr[a:b].astype(np.int64))

    def _pairwise(self, fn, sph, cell, *rest):
        """fn over pairs in chunks of about CHUNK plane entries."""
        step = max(1, CHUNK // 32)
        if sph.size <= step:
            return fn(sph, cell, *rest)
        return np.concatenate([fn(sph[a:a + step], cell[a:a + step], *rest) for a in range(0, sph.size, step)])

    def _weak(self, sph, cell, c_rel):
        """Weak criterion for pairs: max over the cell's planes of n . c - w <= r + pad.

        ``cell_test="oopov"``: a plane also passes when (n . c - w - r - pad) n_y^2 <= OOPOV_EPS, the test
        of OOPOV's code as published (global.h, ``sphere::operator&``: ``(c - n (r + d)) * n <= EPS``
        with ``*`` the componentwise product, which the vector's ``operator double()`` reads as its y
        component): planes nearly parallel to the y axis hardly separate; a superset of ``weak``."""
        return self._pairwise(self._weak_part, sph, cell, c_rel)

    def _oopov_eps(self) -> float:
        """OOPOV_EPS for ``cell_test="oopov"``, else -1 (off)."""
        return OOPOV_EPS if self.options["cell_test"] == "oopov" else -1.0

    def _weak_part(self, sph, cell, c_rel):
        item, ent, cnt = vc.row_expand(cell, self.nbr_off)
        sd = vc.dot3(self._unit[ent], c_rel[sph[item]]) - self._w[ent]
        first = np.cumsum(cnt) - cnt
        eps = self._oopov_eps()
        if eps < 0:
            return np.maximum.reduceat(sd, first) <= self.scene.radii[sph] + self.pad
        rp = (self.scene.radii + self.pad)[sph[item]]
        ny = self._unit[ent, 1]
        ok = (sd <= rp) | ((sd - rp) * (ny * ny) <= eps)
        return np.minimum.reduceat(ok.astype(np.int8), first) > 0

    def _build_lists(self) -> None:
        """Cell lists (``list_off``, ``lists``) by the backend's build: :meth:`_build_lists_numpy`, or
        the compiled one (:meth:`_build_lists_numba`), which gives the same lists."""
        if self.backend == "numba":
            self._build_lists_numba()
        else:
            self._build_lists_numpy()

    def _build_lists_numba(self) -> None:
        """The lists of :meth:`_build_lists_numpy`, compiled and chunked: per sphere (in parallel) the
        same breadth-first search and tests (core/jit/voronoi.py); a first pass counts each sphere's
        weakly reached cells, then spheres are filled and tested in chunks of at most LIST_PAIRS
        candidate pairs, so the working memory beyond the lists is bounded at any n."""
        K = self._kernels()
        sc, S = self.scene, self.S
        n = sc.n
        c_rel = np.ascontiguousarray(sc.centres - self.ref)
        rp = sc.radii + self.pad
        site_of = self.site_of.astype(np.int64)
        nbr = self._nbr64
        eps = self._oopov_eps()
        args = (c_rel, rp, site_of, self.nbr_off, nbr, self._unit, self._w, self.points, S, eps)
        counts, used = np.zeros(n, np.int64), np.zeros(S, dtype=bool)
        jit_runtime.parallel_for(K.list_counts, n, *args, counts, used, grain=K.SPHERE_BLOCK)
        exact = self.options["cell_test"] == "exact"
        if exact:
            edge_off, P, Q = self._edge_csr(np.flatnonzero(used))
        else:
            edge_off, P, Q = np.zeros(S + 1, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
        acc_j, acc_c = [], []
        ends = np.cumsum(counts)
        lo = 0
        while lo < n:  # spheres lo..hi-1: at most LIST_PAIRS candidates (at least one sphere)
            base = ends[lo - 1] if lo else 0
            hi = max(lo + 1, int(np.searchsorted(ends, base + LIST_PAIRS, side="right")))
            off = np.concatenate([[0], ends[lo:hi - 1] - base]).astype(np.int64)
            total = int(ends[hi - 1] - base)
            cells, keep = np.empty(total, np.int64), np.empty(total, dtype=bool)
            jit_runtime.parallel_for(K.list_fill, hi - lo, lo, off, c_rel, rp, self.pad, site_of, self.nbr_off, nbr,
                                     self._unit, self._w, self.points, S, eps, exact, edge_off, P, Q, cells, keep,
                                     grain=K.SPHERE_BLOCK)
            acc_j.append(np.repeat(np.arange(lo, hi, dtype=np.int32), counts[lo:hi])[keep])
            acc_c.append(cells[keep].astype(np.int32))
            del cells, keep
            lo = hi
        sph, cell = np.concatenate(acc_j), np.concatenate(acc_c)
        del acc_j, acc_c
        self.list_off, self.lists = K.csr_by_cell(sph, cell, S)

    def _build_lists_numpy(self) -> None:
        """Cell lists (``list_off``, ``lists``: sphere indices, int32, ascending per cell) by a
        breadth-first search over the Delaunay graph.

        From each sphere's own cell (which it always meets) the search expands, in chunks of about CHUNK
        plane entries, through the neighbours that pass the weak test (no bisector separates the padded
        sphere from the cell); the first round first keeps neighbours with |s_k - c| <= 2 (r + pad).  With
        ``cell_test="exact"`` the found cells other than the own one are then checked by :meth:`_exact`.
        Invariant: every cell the padded sphere meets is listed (the cells it meets are face-connected
        through cells passing the weak test)."""
        sc, S, pad = self.scene, self.S, self.pad
        n = sc.n
        c_rel = sc.centres - self.ref
        rp = sc.radii + pad
        js = np.arange(n, dtype=np.int64)
        cs = self.site_of.astype(np.int64)
        acc_j, acc_c = [js], [cs]
        visited = np.sort(js * S + cs)
        queue = [(js, cs, True)]  # frontier chunks (spheres, cells, from the spheres' own cells)
        step = max(1, CHUNK // 32)
        while queue:
            fj, fc, first = queue.pop()
            if fj.size > step:
                queue.append((fj[step:], fc[step:], first))
                fj, fc = fj[:step], fc[:step]
            item, ent, _ = vc.row_expand(fc, self.nbr_off)
            pk = self.nbr[ent].astype(np.int64)
            pj = fj[item]
            real = pk < S
            pj, pk = pj[real], pk[real]
            if first and self._oopov_eps() < 0:  # k neighbours the sphere's own site (module docstring)
                g = self.points[pk] - c_rel[pj]
                near = vc.dot3(g, g) <= (2.0 * rp[pj]) ** 2 * (1.0 + 1e-9)
                pj, pk = pj[near], pk[near]
            key = np.sort(pj * S + pk)
            fresh = np.ones(key.size, dtype=bool)
            fresh[1:] = key[1:] != key[:-1]
            pos = np.minimum(np.searchsorted(visited, key), visited.size - 1)
            fresh &= visited[pos] != key
            key = key[fresh]
            visited = np.sort(np.concatenate([visited, key]), kind="stable")
            pj, pk = key // S, key % S
            if pj.size:
                ok = self._weak(pj, pk, c_rel)
                pj, pk = pj[ok], pk[ok]
            if pj.size:
                acc_j.append(pj), acc_c.append(pk)
                queue.append((pj, pk, False))
        sph, cell = np.concatenate(acc_j), np.concatenate(acc_c)
        if self.options["cell_test"] == "exact":
            own = cell == self.site_of[sph]
            test = np.flatnonzero(~own)
            keep = own.copy()
            keep[test] = self._exact(sph[test], cell[test], c_rel)
            sph, cell = sph[keep], cell[keep]
        order = np.argsort(cell * n + sph)
        counts = np.bincount(cell, minlength=S)
        self.list_off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.lists = sph[order].astype(np.int32)

    def _exact(self, sph, cell, c_rel):
        edge_off, P, Q = self._edge_csr(np.unique(cell))
        return self._pairwise(lambda a, b: vc.exact_meets(a, b, c_rel, self.scene.radii, self.pad, self.nbr_off,
                                                          self._unit, self._w, edge_off, P, Q), sph, cell)

    def _edge_csr(self, cells):
        """Edge segments of ``cells`` as a CSR over all cells: (edge_off (S + 1,), P (E, 3), Q (E, 3));
        counts the cells whose edges came from their polytopes in ``exact_fallback_cells``."""
        tri = self._tri
        ecell, P, Q, fallback = vc.cell_edges(self.points, tri.simplices, tri.neighbors, self.S, cells)
        if fallback.size:  # cells touching an unresolved flat tetrahedron: edges from their polytopes
            extra_c, extra_p, extra_q = [], [], []
            for i in fallback:
                lo, hi = self.nbr_off[i], self.nbr_off[i + 1]
                verts, _, edges = vc.hull_edges(self._unit[lo:hi], self._w[lo:hi], self.points[i])
                extra_c.append(np.full(len(edges), i)), extra_p.append(verts[edges[:, 0]]), extra_q.append(verts[edges[:, 1]])
            ecell = np.concatenate([ecell] + extra_c)
            P, Q = np.concatenate([P] + extra_p), np.concatenate([Q] + extra_q)
        self.exact_fallback_cells = int(fallback.size)
        order = np.argsort(ecell, kind="stable")
        edge_off = np.concatenate([[0], np.cumsum(np.bincount(ecell, minlength=self.S))])
        return edge_off.astype(np.int64), np.ascontiguousarray(P[order]), np.ascontiguousarray(Q[order])

    def _structure_arrays(self):
        arrays = [self.px, self.py, self.pz, self.nbr_off, self.nbr, self.planes, self.list_off, self.lists]
        if self.tree is not None:
            arrays += [self.tree.data, self.tree.indices]
        return arrays

    # -- statistics --------------------------------------------------------------------------------
    def cell_counts(self) -> np.ndarray:
        """Spheres on each cell's list (S,), cells in the order of the unique sites."""
        return np.diff(self.list_off)

    def info(self) -> dict:
        counts = self.cell_counts()
        return {**super().info(), "sites": self.S, "fallback": self.fallback, "entries": int(self.lists.size),
                "neighbours_mean": float(self.nbr.size / max(self.S, 1)),
                "objects_per_cell_mean": float(counts.mean()) if counts.size else 0.0,
                "objects_per_cell_max": int(counts.max(initial=0)),
                "exact_fallback_cells": getattr(self, "exact_fallback_cells", 0)}

    def cell_geometry(self, cells=None, box=None):
        """Vertices and triangles of cells clipped to ``box`` (default: the scene's bounds); see
        :func:`voronoi_cells.cell_geometry`."""
        return vc.cell_geometry(self, cells, box)

    # -- the walk ----------------------------------------------------------------------------------
    def trace(self, origin, direction, origin_sphere: int = -1) -> Trace:
        """The cells one ray walks (kind ``"sites"``), from the walk that answers batches.

        ``regions`` are the cells walked, by site id (the unique sites' order, ``site_of`` maps spheres
        to them), ``tested[k]`` the spheres tested in cell k (its list less the own sphere and, with
        ``mailbox``, less those tested before); ``boxes`` is None (draw the cells with
        :meth:`cell_geometry`).  A ray handed to the brute force (far origin, or the step cap) ends
        with a region -1 testing every sphere but its own."""
        rays = self._trace_ray(origin, direction, origin_sphere)
        path = []
        hits = self._intersect(rays, path)
        regions, tested = [p[0] for p in path], [p[1] for p in path]
        if hits.tests[0] > sum(len(x) for x in tested):  # the brute force
            regions.append(-1), tested.append(np.setdiff1d(np.arange(self.scene.n), [int(rays.origin_sphere[0])]))
        return Trace("sites", regions, tested, int(hits.index[0]), float(hits.t[0]), int(hits.steps[0]))

    def _intersect(self, rays: Rays, path: list | None = None) -> Hits:
        """First hits of ``rays`` by the Voronoi walk, over a working set of ``WORKING_SET`` active rays.

        Rays are clipped to the box holding every sphere; a ray starts in the cell of the site nearest its
        entry point and, per step, tests its cell's list (the own sphere excluded; with ``mailbox`` each
        sphere once per ray, by sorted (ray, sphere) keys), then leaves through the first bisector crossed
        outward (:meth:`_exit`).  It stops when its best hit lies in the cell (t_best <= t_exit), when the exit
        lies beyond the box exit, at a sentinel cell, or hands over to the brute force at the step cap
        MAX_STEPS (4 S + 64).  State: :class:`VoronoiRays` in a :class:`traversal.WorkingSet`.  ``path``
        (a one-ray block, :meth:`trace`): (cell, spheres tested) is appended per step.

        Returns :class:`Hits`: t [unit], sphere index (-1: miss), ``tests`` = N_I, ``steps`` = cells visited.
        Invariant: answers bit-identical to the brute force."""
        m, n = len(rays), self.scene.n
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests, steps = np.zeros(m, np.int64), np.zeros(m, np.int64)
        if n == 0 or m == 0:
            return Hits(best_t, best_i, tests, steps)
        d_all = rays.directions + 0.0
        origins = rays.origins
        o_local = origins - self.ref  # the walk's coordinates (geometry.frame)
        t0, t1, inside = clip(o_local, d_all, self._lo, self._hi)
        far = frame.far_rays(o_local, self.scale, ref=self.ref, dtype=self.dtype)
        if far.any():  # beyond the pad's cover: the brute force
            ids = np.flatnonzero(far)
            tests[ids] = frame.brute_force(origins, d_all, rays.origin_sphere, self.scene.centres, self.scene.radii,
                                           self.ref, self.dtype, ids, best_t, best_i)
            inside &= ~far
        mailbox = bool(self.options["mailbox"])
        stop = self.options["stop"]
        seen = np.zeros(0, np.int64)
        centres, radii, S = self.scene.centres, self.scene.radii, self.S
        cap = self.MAX_STEPS[0] * S + self.MAX_STEPS[1]

        def enter(new):
            o_new, d_new, t_new = o_local[new], d_all[new], t0[new]
            if self.fallback:
                c_new = np.zeros(new.size, np.int64)
            else:
                c_new = self.tree.query(o_new + t_new[:, None] * d_new, k=1, workers=1)[1].astype(np.int64)
            return VoronoiRays(ray=new, o=o_new, d=d_new, t_cur=t_new, t_out=t1[new], own=rays.origin_sphere[new], cell=c_new)

        work = WorkingSet(np.flatnonzero(inside), self.WORKING_SET, enter)
        while work.refill():
            W = work.state
            ray, cell = W.ray, W.cell
            step_tested = []  # (path only) the spheres tested in this step's cell
            for part in self._chunks(cell):
                item, ent, _ = vc.row_expand(cell[part], self.list_off)
                if item.size == 0:
                    continue
                item = item + part.start
                sph = self.lists[ent].astype(np.int64)
                keep = sph != W.own[item]
                if mailbox:
                    key = ray[item] * n + sph  # sorted: rays ascend, lists ascend
                    if seen.size:
                        pos = np.minimum(np.searchsorted(seen, key), seen.size - 1)
                        keep &= seen[pos] != key
                    seen = np.sort(np.concatenate([seen, key[keep]]), kind="stable")  # a merge of two runs
                if not keep.all():
                    item, sph = item[keep], sph[keep]
                if path is not None:
                    step_tested.append(sph)
                if item.size:
                    t = pair_hits(origins[ray[item]], W.d[item], centres[sph], radii[sph], self.dtype)
                    nearest(ray[item], t, sph, best_t, best_i)
                    tests[ray] += np.bincount(item, minlength=ray.size)
            if path is not None:
                path.append((int(cell[0]), np.concatenate(step_tested or [np.zeros(0, np.int64)])))
            steps[ray] += 1
            if self.fallback:
                go = np.zeros(ray.size, dtype=bool)
            else:
                t_exit, nxt = self._exit(cell, W.o, W.d, W.t_cur)
                go = nxt < S
                if stop != "walk":  # box: stop past the box; early: also in the cell holding the best hit
                    go &= t_exit < W.t_out
                if stop == "early":
                    go &= best_t[ray] > t_exit
                capped = go & (steps[ray] >= cap)
                if capped.any():
                    self._brute(rays, ray[capped], best_t, best_i, tests)
                    go &= ~capped
            if not go.all():
                if mailbox and seen.size:  # forget the retired rays' keys
                    alive = np.zeros(m, dtype=bool)
                    alive[ray[go]] = True
                    seen = seen[alive[seen // n]]
                W = work.keep(go)
                if self.fallback:
                    continue
                t_exit, nxt = t_exit[go], nxt[go]
            W.t_cur, W.cell = t_exit, nxt
        return Hits(best_t, best_i, tests, steps)

    def _intersect_numba(self, rays: Rays) -> Hits:
        """:meth:`_intersect` compiled (core/jit/voronoi.py): one pass forms what the NumPy walk forms
        before it walks (the clip, the far-ray rule, the entry points; ``prepare``), rays are ordered
        by the Morton code of their entry point (``ray_order``), start cells found (``locate``; the same
        KD-tree for near-ties), then one kernel walks the batch (``walk``).  Both dtypes run through
        one compiled signature (float64 arrays, rounded to float32 in the kernel where ``f32``)."""
        m, n = len(rays), self.scene.n
        if n == 0:
            return Hits(np.full(m, np.inf), np.full(m, -1, np.int64), np.zeros(m, np.int64), np.zeros(m, np.int64))
        K = self._kernels()
        origins = np.ascontiguousarray(rays.origins, dtype=np.float64)
        directions = np.ascontiguousarray(rays.directions, dtype=np.float64)
        f32 = self.dtype == np.float32
        world = 2.0 * (float(np.max(np.abs(self.ref))) + self.scale) if f32 else np.inf  # frame.far_rays
        t0, t1, mode = np.empty(m), np.empty(m), np.empty(m, np.int8)
        p0, code = np.empty((m, 3)), np.empty(m, np.int64)
        inv = 1.0 / np.maximum(self._hi - self._lo, 1e-300)
        jit_runtime.parallel_for(K.prepare, m, origins, directions, self.ref, self._lo, self._hi, inv,
                                 frame.FAR * self.scale, world, t0, t1, mode, p0, code, grain=K.RAY_BLOCK)
        order = np.empty(m, np.int64)
        walking = K.ray_order(code, order)
        start = np.empty(m, np.int64)
        if walking and not self.fallback:
            jit_runtime.parallel_for(K.locate, walking, order, p0, self.nbr_off, self._nbr64, self.points, self.S,
                                     1e-12 * self.scale * self.scale, start, grain=K.RAY_BLOCK)
            walk = order[:walking]
            unclear = walk[start[walk] < 0]
            if unclear.size:  # near-ties: the KD-tree's answer, as the NumPy walk takes it
                start[unclear] = self.tree.query(p0[unclear], k=1, workers=1)[1]
        elif walking:
            start[:] = 0
        cap = self.MAX_STEPS[0] * self.S + self.MAX_STEPS[1]
        ks = self._kernel_structure
        best_t, best_i, tests, steps = np.empty(m), np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64)
        c, r = (np.ascontiguousarray(a, dtype=np.float64) for a in (self.scene.centres, self.scene.radii))
        jit_runtime.parallel_for(K.walk, m, order, origins, directions, self.ref, c, r,
                                 np.ascontiguousarray(rays.origin_sphere, dtype=np.int64), t0, t1, mode, start,
                                 ks["roff"], ks["rec"], ks["faces_max"], self.px, self.py, self.pz, cap,
                                 bool(self.options["mailbox"]), STOPS.index(self.options["stop"]), bool(self.fallback),
                                 f32, best_t, best_i, tests, steps, grain=K.RAY_BLOCK)
        return Hits(best_t, best_i, tests, steps)

    @functools.cached_property
    def _kernel_structure(self) -> dict:
        """The structure in the compiled walk's layout (core/jit/voronoi.py ``cell_records``), made once
        on the first numba batch: one float64 array of cell records in site (Morton) order, each its
        header, its faces (the walk planes, bit for bit, each with the neighbour's record offset) and its
        list (the spheres' x, y, z, r, float64 for both dtypes, and index), so a walk step reads one run of
        memory instead of gathering offsets, planes, neighbours, lists and spheres from six arrays.  A
        copy kept beside the structure (:attr:`kernel_bytes`), not in :attr:`memory_bytes` (the
        structure both backends share)."""
        K = self._kernels()
        S = self.S
        nf, nl = np.diff(self.nbr_off), np.diff(self.list_off)
        size = K.HEAD + K.FACE * nf + K.ENTRY * nl
        roff = np.concatenate([[0], np.cumsum(size)[:-1]]).astype(np.int64)
        rec = np.empty(int(size.sum()), np.float64)
        c, r = (np.ascontiguousarray(a, dtype=np.float64) for a in (self.scene.centres, self.scene.radii))
        jit_runtime.parallel_for(K.cell_records, S, self.nbr_off, self._nbr64, self.planes, self.list_off, self.lists,
                                 c, r, S, roff, rec, grain=K.CELL_BLOCK)
        return {"roff": roff, "rec": rec, "faces_max": int(nf.max(initial=0))}

    @property
    def kernel_bytes(self) -> int:
        """Bytes of the compiled walk's copy of the structure (0 before the first numba batch)."""
        k = self.__dict__.get("_kernel_structure")
        return 0 if k is None else int(k["roff"].nbytes + k["rec"].nbytes)

    @functools.cached_property
    def _nbr64(self) -> np.ndarray:
        """The neighbour ids as int64 (the compiled kernels' index type)."""
        return self.nbr.astype(np.int64)

    def _chunks(self, cell):
        """Slices of the active rays whose cell lists hold at most CHUNK entries together (one slice
        when they fit: worst-case scenes have lists of O(n) spheres)."""
        cnt = self.list_off[cell + 1] - self.list_off[cell]
        total = int(cnt.sum())
        if total <= CHUNK:
            return [slice(0, cell.size)]
        cut = np.searchsorted(np.cumsum(cnt), np.arange(CHUNK, total, CHUNK), side="left")
        bounds = np.unique(np.concatenate([[0], np.maximum(cut, 1), [cell.size]]))
        return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]

    def _exit(self, cell, o, d, t_in):
        """First outward bisector crossing of each ray beyond t_in (module docstring): (t, next cell).

        Plane e of cell i (n = s_k - s_i, h = (|s_k|^2 - |s_i|^2) / 2) is crossed outward (n . d > 0)
        at t = (h - n . o) / (n . d)."""
        start = self.nbr_off[cell]
        cnt = self.nbr_off[cell + 1] - start
        first = np.cumsum(cnt) - cnt
        ent = np.arange(int(cnt.sum()), dtype=np.int64) + np.repeat(start - first, cnt)
        pl = np.take(self.planes, ent, axis=0)
        dr = [np.repeat(d[:, a], cnt) for a in range(3)]
        orr = [np.repeat(o[:, a], cnt) for a in range(3)]
        nd = pl[:, 0] * dr[0] + pl[:, 1] * dr[1] + pl[:, 2] * dr[2]
        num = pl[:, 3] - (pl[:, 0] * orr[0] + pl[:, 1] * orr[1] + pl[:, 2] * orr[2])
        with np.errstate(divide="ignore", invalid="ignore"):
            tk = num / nd
        tk[nd <= 0] = np.inf  # inward or parallel: never crossed outward
        ti = np.repeat(t_in, cnt)
        low = np.flatnonzero(tk <= ti)
        if low.size:  # crossed at (or, by rounding, before) t_in: a zero-length step if d . s grows
            row = np.searchsorted(first, low, side="right") - 1
            k = self.nbr[ent[low]]
            dl = d[row]
            rise = self._phi(k, dl) > self._phi(cell[row], dl)
            tk[low] = np.where(rise, ti[low], np.inf)
        t_exit = np.minimum.reduceat(tk, first)
        hit = np.flatnonzero(tk == np.repeat(t_exit, cnt))
        choice = hit[np.searchsorted(hit, first)]  # the first tied entry of each row
        return t_exit, self.nbr[ent[choice]].astype(np.int64)

    def _phi(self, k, d):
        """d . s_k in a fixed operation order (the same bits for the same site and direction)."""
        return self.px[k] * d[:, 0] + self.py[k] * d[:, 1] + self.pz[k] * d[:, 2]

    def _brute(self, rays, ray, best_t, best_i, tests):
        """The brute force for rays still walking at the step cap."""
        sc = self.scene
        o, d = rays.origins[ray], rays.directions[ray]
        ri, si = candidate_pairs(filter_coordinates(o, self.ref, self.dtype), d,
                                 filter_coordinates(sc.centres, self.ref, self.dtype), sc.radii, self.dtype)
        keep = si != rays.origin_sphere[ray][ri]
        ri, si = ri[keep], si[keep]
        t = pair_hits(o[ri], d[ri], sc.centres[si], sc.radii[si], self.dtype)
        nearest(ray[ri], t, si, best_t, best_i)
        tests[ray] += sc.n - (rays.origin_sphere[ray] >= 0)
