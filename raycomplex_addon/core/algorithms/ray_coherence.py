"""Ray coherence (Ohta and Maekawa 1987, "Ray coherence theorem and constant time ray tracing
algorithm"; section 4 and Tables 1, 2 and 4 of the paper).

The theorem: a ray leaving a ball (c_i, R_i) that hits a ball (c_j, r_j) makes an angle of at most
arcsin((R_i + r_j) / |c_j - c_i|) with c_j - c_i, and the hit is at least lb = |c_j - c_i| - R_i - r_j
away.  Every origin object (the eye, each sphere) has a direction cube (:mod:`direction_cube`, option
``N``) whose cells list, in order of lb, the spheres whose cone meets the cell.  The eye cube is
stored (soundly truncated); a sphere's cube keeps its ``list_size`` nearest spheres up to a horizon,
and rays past the horizon are finished by the uniform grid (:mod:`grid`, its tests added to N_I).

Invariants: a query tests exactly the list's spheres with lb <= t* (N_I; ties tested), so answers
equal the brute force's; lower bounds carry a margin of 64 eps times the scene's scale; rays must
start on an origin object (``origin_sphere`` i in ball i within 4 eps |c + r n|, -1 at the eye), else
ValueError; the scale is local (``frame.local_origin``), so lists and N_I do not depend on a translation
of the scene.  Lengths in the scene's unit, angles in radians.  Memory and the Table 4 protocol:
docs/algorithms/ray_coherence.md.
"""
from __future__ import annotations

import copy
import itertools
import threading
import weakref

import numpy as np

from .._validate import as_finite_array
from .._optional import scipy_spatial
from ..accelerator import Accelerator, Hits, Option, Trace, choice, parse_bool, parse_point, positive_int, register
from ..geometry.direction_cube import all_cells, cell_cones, cell_of, cone_covers, cone_meets
from ..geometry import frame
from ..geometry.kernel import nearest, pair_hits
from ..jit import runtime as jit_runtime
from ..model.rays import Rays

SPHERE_BLOCK = 4096  # sphere rays answered together (their work arrays are rays x list_size)
NUMBA_SPHERE_BLOCK = 16384  # the same for the compiled backend (the cone tests stay NumPy's)
EYE_GRAIN, SPHERE_GRAIN = 2048, 512  # rays per chunk of the compiled walks (runtime.parallel_for): 0.1-1 ms
EYE_ENTRIES = 4  # spheres per eye-cube cell in the memory estimate (calibrated in a test)
EYE_CHUNK = 1 << 16  # eye-cube entries cone-tested together (elementwise: the chunking changes no bit)
ORIGIN_TOL = 1e-9  # rays from sphere i may start up to this times the scene's scale outside it
CELL_PAD = 1e-4  # [rad] eye_cube=cells: the cheap candidate pass's pad over the exact test (see _eye_cell)
LIST_GRID_OCCUPANCY = 2.0  # centres per cell of the compiled sphere-row build's grid (2 to 4: the same time)
EYE_CELLS_MAX = 1.0 / 64  # eye_cube=cells: a batch needing more than this share of the cells builds them all


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w = b - a
    return np.sqrt(np.einsum("...j,...j->...", w, w))


def _cell_major(key: np.ndarray, b: int, by_lb: np.ndarray, cells: int):
    """CSR of the eye cube from the entries' keys (cell << b) | rank, rank the sphere's place in
    ``by_lb`` (the spheres by lb, then id): each cell's spheres in order of lb, then sphere id (the
    order of ``np.lexsort((sph, lb[sph], cel))``), by one integer sort.  Returns offsets (cells + 1,)
    int64 and the lists (int32, one sentinel entry 0 at the end)."""
    key.sort()
    offsets = np.searchsorted(key, np.arange(cells + 1, dtype=np.int64) << b)
    key &= (1 << b) - 1
    lists = np.zeros(key.size + 1, np.int32)
    np.take(by_lb.astype(np.int32), key, out=lists[:-1], mode="clip")  # in range; "raise" would buffer out
    return offsets, lists


class _Rows:
    """The part of a structure that depends on the scene, ``list_size``, dtype and backend only (not on
    N, the eye or the eye cube's options): the sphere rows, their horizons and the fallback grid."""

    def __init__(self, sphere_lists, horizon, fallback):
        self.sphere_lists, self.horizon, self.fallback = sphere_lists, horizon, fallback


# scene -> {(list_size, dtype, backend): _Rows}, both weak: structures of one scene that differ in N
# (Table 4's N = 100 and N = 50 rows) share their rows while any of them lives, and nothing is kept
# for a scene or rows no structure holds
_SHARED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_SHARED_LOCK = threading.Lock()


def _slack(c: np.ndarray) -> float:
    """Rounding room of a distance between centres ``c`` (a KD-tree's or a cell bound's against d2's):
    relative 1e-9, and 64 eps of the largest coordinate (the differences' rounding)."""
    return 1e-9 + 64.0 * float(np.finfo(np.float64).eps) * float(np.max(np.abs(c)))


def _nearest_keys(c: np.ndarray, rows: np.ndarray, cand: np.ndarray, K: int):
    """For sphere rows ``rows`` and candidate ids ``cand`` (rows, q) (-1: none), the K candidates of
    smallest key (d2, j) other than the row's own sphere: (J, d2), each (rows, K), nearest first."""
    valid = (cand >= 0) & (cand != rows[:, None])
    j = np.where(valid, cand, 0)
    w0, w1, w2 = (c[j, a] - c[rows, a][:, None] for a in range(3))
    d2 = np.where(valid, w0 * w0 + w1 * w1 + w2 * w2, np.inf)
    order = np.lexsort((np.where(valid, cand, np.iinfo(np.int64).max), d2), axis=1)[:, :K]
    return np.take_along_axis(cand, order, 1), np.take_along_axis(d2, order, 1)


@register
class RayCoherence(Accelerator):
    name = "ray_coherence"
    OPTIONS = {
        "N": Option(100, positive_int(), "direction cube cells per face side (the paper's tables: 100)"),
        "eye": Option(None, parse_point, "the eye x,y,z (default: the centre of the scene's cube)"),
        "list_size": Option(48, positive_int(), "spheres kept per sphere cube (its horizon: the first sphere left out)"),
        "lazy": Option(True, parse_bool, "build the eye cube on the first eye ray (else at build time)"),
        "eye_cube": Option("full", choice("full", "cells"), "full: every cell of the eye cube at once; cells: only the "
                           "direction cells eye rays use, each on its first ray (the same lists; for a few rays)"),
    }
    COMMON = {**Accelerator.COMMON, "block": Option(65536, positive_int(), "rays per block (sphere rays: in sub-blocks of 4096)")}
    DEFAULT_ORIGINS = "eye"  # the protocol closest to Table 4 (module docstring); "surface" works too
    ORIGINS = ("surface", "eye")  # rays from an origin object only (a sphere's surface or the eye)
    NEEDS_EYE = True
    BATCH_ONLY = True  # one ray at a time: 0.05 to 0.4 s
    BACKENDS = ("numpy", "numba")  # numba: the queries compiled (core/jit/ray_coherence.py), the same lists
    MEMORY_OPTIONS = ("N", "list_size")

    @classmethod
    def estimate_memory_bytes(cls, scene, opt) -> int:
        """Sphere lists (n K int32 and their horizons; the build's KD query and sort hold about 120 bytes per
        entry) plus the eye cube, built on the first eye ray, counted now: 6 N^2 cells of offsets
        and lists of about EYE_ENTRIES spheres (the coverage truncation), plus the fallback grid."""
        from ..accelerator import ALGORITHMS
        n, N = scene.n, int(opt["N"])
        K = min(int(opt["list_size"]), max(n - 1, 0))
        cells = 6.0 * N * N
        eye = cells * (8 + 4 * EYE_ENTRIES) + 16.0 * n
        fallback = ALGORITHMS["grid"].estimate_memory_bytes(scene, ALGORITHMS["grid"].resolve_options({})) if n else 0
        return int(n * (8 + 120.0 * K) + eye + fallback)
    _truncate_eye = True  # the coverage truncation of the eye cube (tests switch it off to compare)

    # -- build -------------------------------------------------------------------------------------
    def _load_libraries(self) -> None:
        scipy_spatial("ray coherence")

    def _build(self) -> None:
        sc = self.scene
        self.N = int(self.options["N"])
        n = sc.n
        self._ref = frame.local_origin(sc.centres)  # the scale of the rounding is local (module docstring)
        self._reach, world = 0.0, 0.0  # how far the scene reaches from ref
        if n:
            self._reach = float(np.max(np.abs(sc.centres - self._ref))) + float(sc.radii.max())
            world = float(np.max(np.abs(sc.centres))) + float(sc.radii.max())
        # the scale of an eye within the scene's reach of ref (eye_tol: farther eyes), so the sphere
        # cubes and the fallback do not depend on the eye (at_eye shares them)
        scale = 1.0 + 2.0 * self._reach
        self.tol = 64.0 * float(np.finfo(self.dtype).eps) * scale
        self.origin_tol = ORIGIN_TOL * scale + 4.0 * float(np.finfo(np.float64).eps) * world
        self._R = sc.radii + self.origin_tol  # origin balls of the sphere cubes
        self._set_eye(self.options["eye"])
        self._rows = self._shared_rows()
        self.sphere_lists, self.horizon, self.fallback = self._rows.sphere_lists, self._rows.horizon, self._rows.fallback
        if not self.options["lazy"] and self.options["eye_cube"] == "full":
            self._build_eye_cube()

    def _shared_rows(self) -> _Rows:
        """The rows of another live structure of this scene with the same list_size, dtype and
        backend (built the same way from the same inputs), else built now and offered to them."""
        key = (int(self.options["list_size"]), np.dtype(self.dtype).name, self.backend)
        with _SHARED_LOCK:
            rows = _SHARED.setdefault(self.scene, weakref.WeakValueDictionary()).get(key)
        if rows is not None:
            return rows
        self._build_sphere_lists()
        fallback = None
        if self.scene.n:
            from ..accelerator import build
            # the fallback on this structure's backend: the grid's numba build and walk give its
            # NumPy structure and answers bit for bit (tests/core/test_backends.py -k grid)
            fallback = build("grid", self.scene, dtype=self.options["dtype"], workers=1, backend=self.backend)
        rows = _Rows(self.sphere_lists, self.horizon, fallback)
        with _SHARED_LOCK:
            return _SHARED.setdefault(self.scene, weakref.WeakValueDictionary()).setdefault(key, rows)

    def _set_eye(self, eye) -> None:
        """The eye and what depends on it: ``eye_tol`` (``tol``, or for an eye beyond the scene's reach
        of ref the scale of that eye) and an eye cube not built yet."""
        sc = self.scene
        self.eye = sc.centre.astype(float) if eye is None else as_finite_array(eye, "eye", shape=(3,))
        self.options["eye"] = self.eye.tolist()
        far = float(np.max(np.abs(self.eye - self._ref)))
        self.eye_tol = max(self.tol, 64.0 * float(np.finfo(self.dtype).eps) * (1.0 + self._reach + far))
        self._lock = threading.Lock()
        self.eye_offsets = self.eye_lists = self.eye_lb = None
        self._eye_csr = None  # (offsets, lists): replaced whole, so a query reads a consistent pair
        self._eye_cells = None  # eye_cube=cells: {cell: its list} of the cells built so far
        self._eye_memo = None  # eye_cube=cells: the per-sphere terms of the eye (:meth:`_eye_terms`)

    def at_eye(self, eye) -> "RayCoherence":
        """This structure for rays from another ``eye``: the sphere cubes and the fallback grid shared
        (they do not depend on the eye), the eye cube built cell by cell as rays need it
        (eye_cube=cells).  Its answers, N_I and lists are those of a build with ``eye`` and
        eye_cube=cells, which are the full eye cube's (tests/core/test_ray_coherence_cells.py)."""
        self._cones()  # computed once here, shared by every eye
        if self.backend == "numba":
            self._axis_buckets()
        other = copy.copy(self)
        other.options = dict(self.options, eye_cube="cells")
        other._set_eye(eye)
        return other

    def _build_sphere_lists(self) -> None:
        """Each sphere's row: the K = list_size other spheres nearest to it, by the key (d2, j) with d2 =
        dx*dx + dy*dy + dz*dz (in that order, float64) of c_j - c_i, sorted by (lb, j), lb =
        max(sqrt(d2) - R_i - r_j, 0) - tol; and its horizon, from the K-th one's distance (every sphere
        left out is at least that far).  The keys decide every tie, so the compiled build
        (jit.ray_coherence.sphere_rows, backend numba) makes the same arrays.  Here: a KD-tree's K + 2
        nearest, exact for a row whose K-th key is clearly nearer than the last sphere returned;
        the other rows (ties at the K-th distance: lattices, coincident centres) from a ball query."""
        sc, n = self.scene, self.scene.n
        K = min(int(self.options["list_size"]), max(n - 1, 0))
        self.sphere_lists = np.full((n, K), -1, np.int32)
        self.horizon = np.full(n, np.inf)
        if n < 2 or K == 0:
            return
        c = np.ascontiguousarray(sc.centres, np.float64)
        if self.backend == "numba" and self._sphere_rows_numba(c, K):
            return
        tree = scipy_spatial("ray coherence").cKDTree(c)
        q = min(K + 2, n)
        slack = _slack(c)
        step = 20000
        for s in range(0, n, step):
            e = min(s + step, n)
            rows = np.arange(s, e)
            dist, idx = tree.query(c[s:e], k=q)
            dist, idx = dist.reshape(e - s, q), idx.reshape(e - s, q)
            J, d2 = _nearest_keys(c, rows, idx, K)
            if q < n:  # a sphere not returned is at least dist[:, -1] away (the KD-tree's rounding: slack)
                redo = np.flatnonzero(~(np.sqrt(d2[:, -1]) < dist[:, -1] - slack * (1.0 + dist[:, -1])))
                if redo.size:
                    found = tree.query_ball_point(c[rows[redo]], np.sqrt(d2[redo, -1]) + slack * (1.0 + dist[redo, -1]))
                    width = max(map(len, found))
                    cand = np.full((redo.size, width), -1, np.int64)  # (the sphere itself among them)
                    for k, f in enumerate(found):  # rows with ties only: a few, or a lattice's
                        cand[k, :len(f)] = f
                    J[redo], d2[redo] = _nearest_keys(c, rows[redo], cand, K)
            self._finish_rows(rows, J, d2, K < n - 1)

    def _finish_rows(self, rows, J, d2, bounded: bool) -> None:
        """Rows ``rows`` from their K nearest (J, d2), nearest first: sorted by (lb, j), and the horizon
        (``bounded``: some sphere is left out)."""
        sc, R = self.scene, self._R[rows]
        lb = np.maximum(np.sqrt(d2) - R[:, None] - sc.radii[J], 0.0) - self.tol
        order = np.lexsort((J, lb), axis=1)
        self.sphere_lists[rows] = np.take_along_axis(J, order, 1)
        if bounded:
            far = np.sqrt(d2[:, -1]) * (1 - 1e-12) - R - float(sc.radii.max()) - 2 * self.tol
            self.horizon[rows] = np.maximum(far, 0.0) - self.tol

    def _sphere_rows_numba(self, c: np.ndarray, K: int) -> bool:
        """The rows compiled: a uniform grid of the centres (about 2 a cell), each sphere's K nearest
        keys found ring by ring around its cell; False (the NumPy build then) for a grid too uneven to
        pay (one cell holding so many centres that scanning it would cost more than the KD-tree)."""
        sc, n = self.scene, self.scene.n
        lo, hi = c.min(0), c.max(0)
        size = float(np.max(hi - lo))
        if not size > 0:  # every centre at one point: one cell
            size = 1.0
        ext = np.maximum((hi - lo) / size, 1e-9)  # in units of the largest extent
        target = max(n / LIST_GRID_OCCUPANCY, 1.0)
        h = float(np.prod(ext) / target) ** (1.0 / 3.0)
        for _ in range(3):  # flat or thin scenes: one cell across their thin axes
            thin = ext < h
            if not thin.any() or thin.all():
                break
            h = float(np.prod(ext[~thin]) / target) ** (1.0 / (~thin).sum())
        ext, h = ext * size, h * size
        g = np.maximum(np.minimum(np.floor(ext / h), 1 << 10), 1).astype(np.int64)
        ijk = np.minimum(((c - lo) / h).astype(np.int64), g - 1)
        cell = (ijk[:, 0] * g[1] + ijk[:, 1]) * g[2] + ijk[:, 2]
        counts = np.bincount(cell, minlength=int(np.prod(g)))
        if float(counts.max()) * n > 2e9:
            return False
        start = np.zeros(counts.size + 1, np.int64)
        np.cumsum(counts, out=start[1:])
        order = np.argsort(cell, kind="stable").astype(np.int64)
        jit = self._kernels()
        jit_runtime.parallel_for(jit.sphere_rows, n, c, c[order], np.ascontiguousarray(self._R, np.float64),
                                 np.ascontiguousarray(sc.radii, np.float64), float(self.tol), float(sc.radii.max()),
                                 K, K < n - 1, lo, float(h), g, ijk, start, order, _slack(c),
                                 self.sphere_lists, self.horizon, grain=2048)
        return True

    def _cones(self):
        """Bounding cones (axes, half-angles) of all 6 N^2 cells, in cell-id order: computed once per
        structure and shared by its eyes (a cell built alone uses its row of these very arrays)."""
        if getattr(self, "_cell_cones", None) is None:
            self._cell_cones = cell_cones(*all_cells(self.N), self.N)
        return self._cell_cones

    def _eye_terms(self) -> dict:
        """Per sphere, from the eye: w = c - eye, |w|, lb (less ``eye_tol``) and the terms of the sound
        truncation: ``holds`` (meets every cell), ``inside`` (covers every cell), ``r_in``, ``U`` and the
        bound the inside spheres set for every cell.  One function for the full cube and single cells."""
        sc, tol = self.scene, self.eye_tol
        w = sc.centres - self.eye
        dist = _dist(self.eye[None, :], sc.centres) if sc.n else np.zeros(0)
        lb = np.maximum(dist - sc.radii, 0.0) - tol
        holds = dist <= sc.radii  # cone_meets' overlap term: a sphere holding the eye meets every cell
        # radii shrunk by tol: an eye on (or within rounding of) a surface is not "inside" the
        # sphere (an outward ray does not hit it, t > 0), and rounding never breaks a cover
        r_in = sc.radii - tol
        inside = dist + 0.0 <= r_in  # cone_covers' inside term: such a sphere covers every cell
        U = dist + sc.radii + tol  # the farthest hit of a covering sphere
        bound0 = U[inside].min() if inside.any() else np.inf  # (they meet every cell)
        return {"w": w, "dist": dist, "lb": lb, "holds": holds, "r_in": r_in, "inside": inside, "U": U, "bound0": bound0}

    def _met(self, e: dict, axes, delta, s: np.ndarray, c: np.ndarray, bound: np.ndarray):
        """Entries (sphere s, cell c) that pass the cone test, and the covering spheres' U folded
        into ``bound`` (per cell, in place): the exact tests of the full cube and of single cells."""
        sc = self.scene
        meet = e["holds"][s]
        test = np.flatnonzero(~meet)
        if test.size:
            meet[test] = cone_meets(axes[c[test]], delta[c[test]], e["w"][s[test]], e["dist"][s[test]], sc.radii[s[test]])
            s, c = s[meet], c[meet]
        test = np.flatnonzero(~e["inside"][s])  # the inside spheres are in bound already
        if test.size:
            covers = test[cone_covers(axes[c[test]], delta[c[test]], e["w"][s[test]], e["dist"][s[test]], 0.0,
                                      e["r_in"][s[test]])]
            np.minimum.at(bound, c[covers], e["U"][s[covers]])
        return s, c

    def _build_eye_cube(self) -> None:
        """Build the eye's direction cube: per cell, in order of lb, the spheres whose cone meets it.

        For each sphere the cone about w = c_j - eye has half-angle arcsin(r_j / |w|) (every direction when
        the eye is inside it); candidate cells come from a KD-tree of the cells' axes, the exact test is
        :func:`direction_cube.cone_meets`.  Lists are truncated soundly: once a sphere covers the whole cell
        (:func:`direction_cube.cone_covers`), spheres starting beyond min U_j = |c_j - eye| + r_j (+ tol) are
        dropped.  Sets ``eye_offsets`` (6 N^2 + 1), ``eye_lists`` and ``eye_lb`` (lb of every sphere from the
        eye [unit], less ``eye_tol``).  Invariant: a list holds every sphere with lb <= t* for every ray of its
        cell.  :meth:`_eye_cell` builds one cell's list alone, the same."""
        sc, N = self.scene, self.N
        axes, delta = self._cones()
        cells = 6 * N * N
        e = self._eye_terms()
        lb, w, dist = e["lb"], e["w"], e["dist"]
        if sc.n:
            with np.errstate(divide="ignore", invalid="ignore"):
                alpha = np.arcsin(np.clip(np.where(dist > 0, sc.radii / np.where(dist > 0, dist, 1), 1.0), 0, 1))
            ang = np.minimum(alpha + float(delta.max()) + 1e-6, np.pi)
            chord = 2.0 * np.sin(ang / 2.0) + 1e-9
            wide = (dist <= sc.radii) | (ang > 1.0)
            unit = np.where(dist[:, None] > 0, w / np.where(dist > 0, dist, 1)[:, None], 0.0)
            narrow = np.flatnonzero(~wide)
            sph, cel = self._candidates(axes, unit, chord, narrow)
            blocks = [(sph[k:k + EYE_CHUNK], cel[k:k + EYE_CHUNK]) for k in range(0, sph.size, EYE_CHUNK)]
            every = np.arange(cells, dtype=np.int64)
            blocks += [(np.full(cells, j, np.int64), every) for j in np.flatnonzero(wide)]
            # the entries in blocks (a chunk of the narrow spheres' entries, or one wide sphere's cells),
            # so no pass allocates an array of all entries but the final sort key
            bound = np.full(cells, e["bound0"])
            met = [self._met(e, axes, delta, s, c, bound) for s, c in blocks]
            # sound truncation: drop spheres starting beyond min U_j of the cell's covering spheres
            n, b = sc.n, max(int(sc.n - 1).bit_length(), 1)
            if cells << b >= 2**62:  # 6 N^2 cells of offsets would not fit in memory long before
                raise ValueError(f"ray_coherence: an eye cube of {cells} cells for {n} spheres is too large (option N)")
            by_lb = np.lexsort((np.arange(n), lb))  # the spheres in order of lb, then id
            rank = np.empty(n, np.int64)
            rank[by_lb] = np.arange(n)
            keys = []
            for s, c in met:
                if self._truncate_eye:
                    keep = lb[s] <= bound[c]
                    s, c = s[keep], c[keep]
                key = c << b
                key |= rank[s]
                keys.append(key)
            offsets, lists = _cell_major(np.concatenate(keys) if keys else np.zeros(0, np.int64), b, by_lb, cells)
        else:
            offsets, lists = np.zeros(cells + 1, np.int64), np.zeros(1, np.int32)
        self.eye_lb = lb  # per sphere: the lower bound of its hit distance from the eye [scene units]
        self.eye_offsets = offsets.astype(np.int32 if offsets[-1] < 2**31 else np.int64)
        # one sentinel entry (sphere 0) after the last list: the query reads the entry after a list's end
        self.eye_lists = lists
        self._eye_csr = (self.eye_offsets, lists)  # set last: other threads test it to see the cube is built

    def _candidates(self, axes, unit, chord, narrow):
        """(sphere, cell) pairs of the narrow spheres: every cell whose axis is within the sphere's
        ``chord`` of its direction ``unit`` (a superset of the exact test's cells: the chord's 1e-6 rad
        pad).  Candidates only: the lists do not depend on which superset or its order.  A KD-tree
        of the axes, or (backend numba) the compiled :func:`jit.ray_coherence.cap_cells`."""
        if not narrow.size:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        if self.backend != "numba":
            tree = scipy_spatial("ray coherence").cKDTree(axes)
            found = tree.query_ball_point(unit[narrow], chord[narrow], workers=2, return_sorted=False)
            counts = np.fromiter(map(len, found), np.int64, count=len(found))
            cel = np.fromiter(itertools.chain.from_iterable(found), np.int64, count=int(counts.sum()))
            return np.repeat(narrow, counts), cel
        G, start, order, sorted_axes = self._axis_buckets()
        jit = self._kernels()
        counts = np.empty(narrow.size, np.int64)
        args = (np.ascontiguousarray(narrow, np.int64), np.ascontiguousarray(unit), np.ascontiguousarray(chord),
                sorted_axes, G, start, order)
        jit_runtime.parallel_for(jit.cap_cells, narrow.size, *args, np.zeros(0, np.int64), np.zeros(0, np.int64),
                                 counts, grain=4096)
        first = np.zeros(narrow.size, np.int64)
        np.cumsum(counts[:-1], out=first[1:])
        cel = np.empty(int(counts.sum()), np.int64)
        jit_runtime.parallel_for(jit.cap_cells, narrow.size, *args, first, cel, counts, grain=4096)
        return np.repeat(narrow, counts), cel

    def _axis_buckets(self):
        """The cells' axes bucketed in a G^3 grid of [-1, 1]^3 (about 8 axes a bucket on the sphere):
        (G, start, order, the axes in bucket order), made once per structure as :meth:`_cones`."""
        if getattr(self, "_buckets", None) is None:
            axes = self._cones()[0]
            G = max(2, self.N // 2)
            ijk = np.clip(np.floor((axes + 1.0) * (G / 2.0)).astype(np.int64), 0, G - 1)
            b = (ijk[:, 0] * G + ijk[:, 1]) * G + ijk[:, 2]
            start = np.zeros(G ** 3 + 1, np.int64)
            np.cumsum(np.bincount(b, minlength=G ** 3), out=start[1:])
            order = np.argsort(b, kind="stable").astype(np.int64)
            self._buckets = (G, start, order, np.ascontiguousarray(axes[order]))
        return self._buckets

    def _eye_cell(self, cell: int) -> np.ndarray:
        """One cell's list of the eye cube, alone: the full build's exact tests (:meth:`_met`, on this
        cell's row of the same cones), truncation and order (lb, then id) on the spheres of one
        cheap pass instead of the build's KD-tree candidates.  That pass keeps every ball meeting
        the cone of half-angle beta = (the widest cell's) + 1e-6 + CELL_PAD about the cell's axis
        (distance from the centre to that cone at most r): a sphere the exact test keeps meets the
        cell's cone, within 1e-9 rad, so it is kept with CELL_PAD to spare for the pass's rounding;
        the build's candidates hold every sphere the exact test keeps too (their chord's 1e-6 rad
        pad), so both lists are those spheres (tests/core/test_ray_coherence_cells.py).  int32 ids."""
        axes, delta = self._cones()
        if self._eye_memo is None:
            self._eye_memo = self._eye_terms()
        e, sc = self._eye_memo, self.scene
        beta = float(delta.max()) + 1e-6 + CELL_PAD
        if beta < np.pi / 2:
            a, w = axes[cell], e["w"]
            along = w[:, 0] * a[0] + w[:, 1] * a[1] + w[:, 2] * a[2]  # (not BLAS: no thread pool for one cell)
            perp = np.sqrt(np.maximum(e["dist"] ** 2 - along ** 2, 0.0))
            s = np.flatnonzero(perp * np.cos(beta) - along * np.sin(beta) <= sc.radii * (1 + 1e-6) + 1e-9 * e["dist"])
        else:
            s = np.arange(sc.n)
        c = np.full(s.size, cell, np.int64)
        bound = np.full(6 * self.N * self.N, e["bound0"])  # (only this cell's entry is used)
        s, c = self._met(e, axes, delta, s, c, bound)
        if self._truncate_eye:
            s = s[e["lb"][s] <= bound[cell]]
        return s[np.lexsort((s, e["lb"][s]))].astype(np.int32)

    def _eye_cube_for(self, d: np.ndarray):
        """(offsets, lists) of the eye cube holding the cells of directions ``d`` (the eye rays of a
        batch): the full cube (eye_cube=full), or the cells built so far plus the missing ones of
        ``d`` (eye_cube=cells; more than EYE_CELLS_MAX of all cells: the full cube, the same lists)."""
        csr = self._eye_csr
        if csr is not None and self._eye_cells is None:
            return csr
        with self._lock:
            if self.options["eye_cube"] == "full":
                if self._eye_csr is None:
                    self._build_eye_cube()
                return self._eye_csr
            cells, built = 6 * self.N * self.N, self._eye_cells or {}
            need = [int(k) for k in np.unique(cell_of(d, self.N)[0]) if int(k) not in built]
            if not need and self._eye_csr is not None:
                return self._eye_csr
            if len(need) + len(built) > EYE_CELLS_MAX * cells:
                self._eye_cells = None
                self._build_eye_cube()
                return self._eye_csr
            built = dict(built)
            for k in need:
                built[k] = self._eye_cell(k)
            counts = np.zeros(cells, np.int64)
            keys = sorted(built)
            counts[keys] = [built[k].size for k in keys]
            offsets = np.zeros(cells + 1, np.int64)
            np.cumsum(counts, out=offsets[1:])
            lists = np.concatenate([built[k] for k in keys] + [np.zeros(1, np.int32)])
            self.eye_lb = self._eye_memo["lb"] if self._eye_memo is not None else np.zeros(0)
            self.eye_offsets = offsets.astype(np.int32 if offsets[-1] < 2**31 else np.int64)
            self.eye_lists, self._eye_cells = lists, built
            self._eye_csr = (self.eye_offsets, lists)
            return self._eye_csr

    def _structure_arrays(self):
        arrays = [self.sphere_lists, self.horizon]
        if self.eye_lists is not None:
            arrays += [self.eye_lists, self.eye_offsets, self.eye_lb]
        if self.fallback is not None:
            arrays += self.fallback._structure_arrays()
        return arrays

    @property
    def kernel_bytes(self) -> int:
        """The fallback grid's compiled copy of its structure (the lists are read as they are)."""
        return 0 if self.fallback is None else self.fallback.kernel_bytes

    def info(self) -> dict:
        out = super().info()
        out["eye_cube_entries"] = None if self.eye_lists is None else int(self.eye_offsets[-1])
        return out

    # -- query -------------------------------------------------------------------------------------
    def _check_rays(self, rays: Rays) -> None:
        super()._check_rays(rays)
        sc = self.scene
        os_ = rays.origin_sphere
        at_eye = np.all(rays.origins == self.eye, axis=1)
        bad = (os_ < 0) & ~at_eye
        s = np.flatnonzero(os_ >= 0)
        if s.size:
            off = _dist(sc.centres[os_[s]], rays.origins[s]) > self._R[os_[s]]
            bad[s[off]] = True
        if bad.any():
            k = int(np.argmax(bad))
            where = (f"leaves sphere {int(os_[k])} (centre {sc.centres[os_[k]].tolist()}, radius {float(sc.radii[os_[k]])})"
                     if os_[k] >= 0 else f"is not at the eye {self.eye.tolist()}")
            raise ValueError(f"ray_coherence answers rays that start on an origin object only: ray {k} starts at "
                             f"{rays.origins[k].tolist()} and {where}; use the 'surface' or the 'eye' origin model")

    def _intersect(self, rays: Rays, record: list | None = None) -> Hits:
        """``record`` (a one-ray block, :meth:`trace`): the query appends the list it used, (region,
        spheres counted in N_I), and ("fallback", None) when the grid finishes the ray."""
        m = len(rays)
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests, steps = np.zeros(m, np.int64), np.ones(m, np.int64)
        from_sphere = np.flatnonzero(rays.origin_sphere >= 0)
        from_eye = np.flatnonzero(rays.origin_sphere < 0)
        if from_eye.size and self.scene.n:
            self._eye_rays(rays, from_eye, best_t, best_i, tests, record)
        for s in range(0, from_sphere.size, SPHERE_BLOCK):  # sphere rays: (rays, list_size) arrays
            late = self._sphere_rays(rays, from_sphere[s:s + SPHERE_BLOCK], best_t, best_i, tests, record)
            if late.size:
                if record is not None:
                    record.append(("fallback", None))
                self._fall_back(rays, late, best_t, best_i, tests, steps)
        return Hits(best_t, best_i, tests, steps)

    def _fall_back(self, rays: Rays, late: np.ndarray, best_t, best_i, tests, steps) -> None:
        """Rays ``late`` (past their list's horizon) finished by the fallback grid, in place, on this
        structure's backend (the compiled walk inside this batch's launch: the same Hits as the NumPy one)."""
        sub = Rays(rays.origins[late], rays.directions[late], rays.origin_sphere[late], rays.model)
        h = self.fallback._intersect_numba(sub) if self.backend == "numba" else self.fallback._intersect(sub)
        best_t[late], best_i[late] = h.t, h.index
        tests[late] += h.tests
        steps[late] += h.steps

    def _eye_rays(self, rays, sel, best_t, best_i, tests, record=None) -> None:
        """Eye cube, in rounds over list positions: round k tests entry k of every active ray's
        cell list (one gather by CSR offset, one kernel call for all of them), then retires the
        rays whose list ends or whose next entry's lb exceeds their best hit.  So a ray tests
        exactly its list's prefix with lb <= t* (the sequential count, N_I).  The loop runs over
        list positions (at most the longest list), never over rays; the active rays' state (local
        id, position, list end, best hit) travels with them and is compressed when rays retire,
        so no round touches an array of all the block's rays.  ``eye_lists`` ends with one
        sentinel entry, so the next entry of a finished list can be read without a bound check."""
        d = rays.directions[sel]
        offsets, lists = self._eye_cube_for(d)
        sc, lbs, cen, rad = self.scene, self.eye_lb, self.scene.centres, self.scene.radii
        cell = cell_of(d, self.N)[0]
        first = offsets[cell].astype(np.int64)
        stop = offsets[cell + 1].astype(np.int64)
        idx = np.flatnonzero(stop > first)
        pos, stop = first[idx], stop[idx]
        bt, bi = np.full(idx.size, np.inf), np.full(idx.size, -1, np.int64)
        out_t, out_i, out_pos = best_t[sel], best_i[sel], first.copy()
        eye = self.eye[None, :]
        sph = lists[pos]
        while idx.size:
            t = pair_hits(np.broadcast_to(eye, (idx.size, 3)), d[idx], cen[sph], rad[sph], self.dtype)
            better = (t < bt) | ((t == bt) & (sph < bi))
            bt = np.minimum(t, bt)
            bi = np.where(better, sph, bi)
            pos += 1
            sph = lists[pos]
            go = (pos < stop) & (lbs[sph] <= bt)  # the next entry may still beat the best hit (ties tested)
            if not go.all():
                done = ~go
                r = idx[done]
                out_t[r], out_i[r], out_pos[r] = bt[done], bi[done], pos[done]
                idx, pos, stop, sph, bt, bi = idx[go], pos[go], stop[go], sph[go], bt[go], bi[go]
        best_t[sel], best_i[sel] = out_t, out_i
        tests[sel] += out_pos - first
        if record is not None:
            record.append((("eye", int(cell[0])), lists[first[0]:out_pos[0]].astype(np.int64)))

    def _sphere_rows(self, rays, sel):
        """The rows of sphere rays ``sel`` as their cell sees them: origin spheres i, row J (m, K),
        ``member`` (m, K) the cone test of the ray's direction cell, ``lb_m`` (m, K) the lower bound of
        each member (inf for the others and the padding)."""
        sc = self.scene
        i = rays.origin_sphere[sel]
        cell, face, iu, iv = cell_of(rays.directions[sel], self.N)
        a, delta = cell_cones(face, iu, iv, self.N)
        J = self.sphere_lists[i].astype(np.int64)  # (m, K)
        valid = J >= 0
        Jc = np.where(valid, J, 0)
        w = sc.centres[Jc] - sc.centres[i][:, None, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", w, w))
        member = valid & cone_meets(a[:, None, :], delta[:, None], w, dist, self._R[i][:, None] + sc.radii[Jc])
        lb = np.where(valid, np.maximum(dist - self._R[i][:, None] - sc.radii[Jc], 0.0) - self.tol, np.inf)
        return i, cell, J, member, np.where(member, lb, np.inf)

    def _sphere_rays(self, rays, sel, best_t, best_i, tests, record=None) -> np.ndarray:
        """Sphere cubes: the origin's row filtered by the cell's cone test is the cell's list; test
        it in lb order in chunks.  Returns the rays left for the fallback (best hit >= horizon)."""
        sc = self.scene
        K = self.sphere_lists.shape[1]
        if K == 0:
            return sel
        i, cell, J, member, lb_m = self._sphere_rows(rays, sel)
        rest = np.minimum.accumulate(lb_m[:, ::-1], axis=1)[:, ::-1]  # min lb of members from k on
        active = np.arange(sel.size)
        pos, size = 0, 8
        while active.size and pos < K:
            e = min(pos + size, K)
            bt = best_t[sel[active]]
            go = member[active, pos:e] & (lb_m[active, pos:e] <= bt[:, None])  # members only (lb_m inf <= a miss's inf)
            rl, kl = np.nonzero(go)
            ray_l = active[rl]
            ray, sph = sel[ray_l], J[ray_l, pos + kl]
            t = pair_hits(rays.origins[ray], rays.directions[ray], sc.centres[sph], sc.radii[sph], self.dtype)
            nearest(ray, t, sph, best_t, best_i)
            pos, size = e, size * 2
            if pos < K:
                active = active[rest[active, pos] <= best_t[sel[active]]]
        counted = member & (lb_m <= best_t[sel][:, None])  # member: a miss (inf) must not count the rest of the row
        tests[sel] += np.sum(counted, axis=1)
        if record is not None:
            record.append((("sphere", int(i[0]), int(cell[0])), J[0][counted[0]]))
        h = self.horizon[i]
        return sel[(best_t[sel] >= h) & np.isfinite(h)]  # an infinite horizon: the row is complete

    def _intersect_numba(self, rays: Rays) -> Hits:
        """The whole batch on the compiled kernels: eye rays walk the eye cube's lists, sphere rays
        their origin's row (its cone tests from :meth:`_sphere_rows`, in blocks of NUMBA_SPHERE_BLOCK),
        rays past a row's horizon go to the fallback grid as in :meth:`_intersect`."""
        m, sc, dt, jit = len(rays), self.scene, self.dtype, self._kernels()
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        tests, steps = np.zeros(m, np.int64), np.ones(m, np.int64)
        c, r = sc.centres.astype(dt, copy=False), sc.radii.astype(dt, copy=False)
        from_eye = np.flatnonzero(rays.origin_sphere < 0)
        if from_eye.size and sc.n:
            offsets, lists = self._eye_cube_for(rays.directions[from_eye])
            # the whole batch, the sphere rays skipped inside (no gather, no NumPy pass for the cells)
            d64 = np.require(rays.directions, np.float64, "C")
            # one kernel signature for both dtypes: the exact test's eye, directions and spheres in
            # float64, or float32 copies beside empty float64 ones
            single = dt == np.float32
            e64, e32 = np.empty((0, 3)), np.empty((0, 3), np.float32)
            eye64 = np.require(self.eye, np.float64, "C")
            exact = ((eye64, d64, e64, np.empty(0), self.eye.astype(dt), d64.astype(dt), c, r) if single else
                     (eye64, d64, c, r, np.zeros(3, np.float32), e32, e32, np.empty(0, np.float32)))
            jit_runtime.parallel_for(jit.eye_rays, m, *exact, single,
                                     np.require(rays.origin_sphere, np.int64, "C"), int(self.N), offsets, lists, self.eye_lb,
                                     best_t, best_i, tests, grain=EYE_GRAIN)
        from_sphere = np.flatnonzero(rays.origin_sphere >= 0)
        K = self.sphere_lists.shape[1]
        for s in range(0, from_sphere.size, NUMBA_SPHERE_BLOCK):
            sel = from_sphere[s:s + NUMBA_SPHERE_BLOCK]
            late = sel
            if K:
                i, _, J, member, lb_m = self._sphere_rows(rays, sel)
                t, bi, nt = best_t[sel], best_i[sel], np.empty(sel.size, np.int64)
                o_sel, d_sel = rays.origins[sel].astype(dt), rays.directions[sel].astype(dt)
                e64, e32 = np.empty((0, 3)), np.empty((0, 3), np.float32)
                exact = ((e64, e64, e64, np.empty(0), o_sel, d_sel, c, r) if dt == np.float32 else
                         (o_sel, d_sel, c, r, e32, e32, e32, np.empty(0, np.float32)))
                jit_runtime.parallel_for(jit.sphere_rays, sel.size, *exact, dt == np.float32, J, lb_m, member,
                                         t, bi, nt, grain=SPHERE_GRAIN)
                best_t[sel], best_i[sel], tests[sel] = t, bi, tests[sel] + nt
                h = self.horizon[i]
                late = sel[(t >= h) & np.isfinite(h)]
            if late.size:
                self._fall_back(rays, late, best_t, best_i, tests, steps)
        return Hits(best_t, best_i, tests, steps)

    def trace(self, origin, direction, origin_sphere: int = -1) -> Trace:
        """The lists used: the eye cube's cell list or the origin sphere's row (filtered by the cell's
        cone), region ("eye", cell) or ("sphere", i, cell), with the spheres of it counted in N_I, as
        :meth:`_intersect` records them on the one-ray block; then, for a ray past the row's horizon,
        the grid's legs (("grid", cell), from the fallback grid's own trace of the same ray)."""
        rays = self._trace_ray(origin, direction, origin_sphere)
        used: list = []
        h = self._intersect(rays, record=used)
        regions, tested = [], []
        for region, spheres in used:
            if region == "fallback":
                legs = self.fallback.trace(origin, direction, origin_sphere)  # the same input: the same bits
                regions += [("grid", c) for c in legs.regions]
                tested += [[int(j) for j in x] for x in legs.tested]
            else:
                regions.append(region)
                tested.append(spheres.tolist())
        return Trace("lists", regions, tested, int(h.index[0]), float(h.t[0]), int(h.steps[0]))
