"""The unbounded Poisson scene (section 5's model without walls), generated lazily where rays go.

Space is cut into cubic *field cells* of side ``b = (MEAN_PER_CELL / rho)^(1/3)`` (a property of the
field, fixed by rho; never of a cache or an algorithm).  Cell (i, j, k) holds N ~ Poisson(rho b^3)
centres uniform in it, drawn from Philox4x64-10 (Salmon et al., SC 2011) keyed by the scene seed
with the cell coordinates as the counter: counts first, positions only when asked.  Disjoint cells
of a Poisson process are independent Poisson counts with uniform points: the paper's model exactly
(the draw's layout and tail cut: docs/model.md).

Invariants: every centre is a pure function of (seed, rho, r, cell): the field is the same whatever
the ray order, the cache's block size or the algorithm looking at it; sphere ids pack (cell, rank)
into one int64 (:func:`sphere_ids`), the tie rule's "lowest index"; :class:`BlockCache` keeps
materialised blocks of ``block^3`` cells in an LRU bounded by ``max_bytes``.  Rays end at the
declared ``horizon`` [unit]: no hit closer is a miss, counted and reported by the measure.
Lengths in the scene's unit, rho in 1/unit^3.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .._validate import check_positive
from ..geometry.kernel import norm3
from ..jit import runtime
from .scene import check_seed, mean_free_path, rho_from_c

MEAN_PER_CELL = 8.0  # expected centres per field cell (trades count draws inside a shell against positions on it)
HORIZON_PATHS = 40.0  # default horizon in mean free paths: a ray misses it with probability e^-40
REGION_PATHS = 1000.0  # default side of the origins' region in mean free paths (far-apart eyes: independent rays)
COORD_BITS, RANK_BITS = 18, 9  # sphere id: three 18-bit cell coordinates and a 9-bit rank (63 bits)
COORD_LIMIT = 1 << (COORD_BITS - 1)  # |cell coordinate| < 2^17
_KEY_COUNT, _KEY_POSITION = 0x636F756E74, 0x706F736974  # the two streams' second key words ("count", "posit")
_M0, _M1 = np.uint64(0xD2E7470EE14C6C93), np.uint64(0xCA5A826395121157)
_W0, _W1 = 0x9E3779B97F4A7C15, 0xBB67AE8584CAA73B
_LO32, _S32, _S11 = np.uint64(0xFFFFFFFF), np.uint64(32), np.uint64(11)
_MASK64 = (1 << 64) - 1
_M0L, _M0H, _M1L, _M1H = _M0 & _LO32, _M0 >> _S32, _M1 & _LO32, _M1 >> _S32


PHILOX_CHUNK = 16384  # counters per pass (arrays stay in cache; in-place arithmetic)
_DRAWS = runtime.DrawBackend("the unbounded field", "unbounded")  # core/jit/unbounded.py, the same bits
draws_on = _DRAWS.on  # draws_on(backend): the field's draws of the block with backend
_jit = _DRAWS.kernels  # the compiled draws, or None for the NumPy path


def _parallel(kernel, n: int, *args, grain: int) -> None:
    """``kernel(lo, hi, *args)`` over [0, n) in chunks of ``grain`` items on all threads
    (``runtime.parallel_for`` inside ``runtime.launch``); a grain keeps a chunk about 0.1-1 ms."""
    with runtime.launch(0):
        runtime.parallel_for(kernel, n, *args, grain=grain)


def _mulhilo(a, m: np.uint64, m_lo: np.uint64, m_hi: np.uint64, t1, t2, lo, hi) -> None:
    """lo, hi = the low and high 64 bits of the 128-bit product a * m, from 32-bit halves (in place)."""
    np.bitwise_and(a, _LO32, out=t1)
    np.right_shift(a, _S32, out=t2)
    np.multiply(a, m, out=lo)
    np.multiply(t1, m_lo, out=hi)
    hi >>= _S32  # (a_lo m_lo) >> 32
    t1 *= m_hi  # a_lo m_hi
    hilo = t2 * m_lo
    hi += hilo & _LO32
    hi += t1 & _LO32
    hi >>= _S32  # the carry out of the middle word
    hi += hilo >> _S32
    hi += t1 >> _S32
    t2 *= m_hi
    hi += t2


def philox4x64(c0, c1, c2, c3, k0: int, k1: int):
    """Philox4x64-10 of counters (c0, c1, c2, c3) (uint64 arrays) under key (k0, k1): four uint64 words.

    The same function as NumPy's ``Philox`` bit generator (whose n-th block is this of counter + n)."""
    cs = [np.asarray(x, dtype=np.uint64).ravel() for x in (c0, c1, c2, c3)]
    n = cs[0].size
    jit = _jit()
    if jit is not None:
        out = np.empty((4, n), np.uint64)
        _parallel(jit.philox4x64, n, *cs, np.uint64(int(k0) & _MASK64), np.uint64(int(k1) & _MASK64), out,
                  grain=1 << 14)  # about 30 ns a counter
        return tuple(out)
    out = [np.empty(n, np.uint64) for _ in range(4)]
    tmp = [np.empty(min(n, PHILOX_CHUNK), np.uint64) for _ in range(8)]
    for s in range(0, n, PHILOX_CHUNK):
        e = min(n, s + PHILOX_CHUNK)
        x0, x1, x2, x3 = (c[s:e].copy() for c in cs)
        t = [q[:e - s] for q in tmp]
        a, b = int(k0) & _MASK64, int(k1) & _MASK64
        for _ in range(10):
            _mulhilo(x0, _M0, _M0L, _M0H, t[0], t[1], t[2], t[3])  # lo0, hi0 = t[2], t[3]
            _mulhilo(x2, _M1, _M1L, _M1H, t[4], t[5], t[6], t[7])  # lo1, hi1 = t[6], t[7]
            np.bitwise_xor(t[7], x1, out=x0)
            x0 ^= np.uint64(a)
            x1[:] = t[6]
            np.bitwise_xor(t[3], x3, out=x2)
            x2 ^= np.uint64(b)
            x3[:] = t[2]
            a, b = (a + _W0) & _MASK64, (b + _W1) & _MASK64
        for o, x in zip(out, (x0, x1, x2, x3)):
            o[s:e] = x
    return tuple(out)


def _uniform(w: np.ndarray) -> np.ndarray:
    """[0, 1) doubles from 64-bit words (their top 53 bits, as NumPy's random())."""
    return (w >> _S11).astype(np.float64) * 2.0**-53


def _u64(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.int64).astype(np.uint64)  # two's complement: negative cells are keys too


def sphere_ids(cells: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """One int64 per sphere: its cell's coordinates (each + 2^17, 18 bits) and its rank in the cell."""
    u = (np.asarray(cells, np.int64) + COORD_LIMIT)
    return (((u[:, 0] << COORD_BITS | u[:, 1]) << COORD_BITS | u[:, 2]) << RANK_BITS) | np.asarray(rank, np.int64)


@dataclass(frozen=True)
class PoissonField:
    """Spheres of radius ``r`` whose centres are a Poisson process of intensity ``rho`` in all space
    (module doc); ``horizon`` [unit] is how far a ray looks before it is a miss."""

    rho: float
    r: float = 1.0
    seed: int = 0
    horizon: float | None = None

    def __post_init__(self):
        check_positive(self.rho, "rho")
        check_positive(self.r, "r")
        check_seed(self.seed)
        if self.horizon is None:
            object.__setattr__(self, "horizon", HORIZON_PATHS * self.mean_free_path)
        if (isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, float, np.integer, np.floating))
                or not math.isfinite(self.horizon) or self.horizon <= 0):
            raise ValueError(f"horizon must be a finite number > 0 (a length), got horizon={self.horizon!r}")
        object.__setattr__(self, "horizon", float(self.horizon))
        mean = self.rho * self.cell**3
        k = np.arange(int(mean + 40 * math.sqrt(mean) + 40))
        pmf = np.exp(k * math.log(mean) - mean - np.array([math.lgamma(x + 1) for x in k]))
        cdf = np.cumsum(pmf)
        object.__setattr__(self, "_cdf", cdf[cdf < 1.0 - 1e-17])  # u >= the last entry: the table's last count

    @classmethod
    def from_c(cls, c: float, r: float = 1.0, seed: int = 0, horizon: float | None = None) -> "PoissonField":
        return cls(rho_from_c(c, r), r, seed, horizon)

    @property
    def cell(self) -> float:
        """Side b of the field's cells [unit]."""
        return (MEAN_PER_CELL / self.rho) ** (1.0 / 3.0)

    @property
    def mean_free_path(self) -> float:
        return mean_free_path(self.rho, self.r)

    @property
    def c(self) -> float:
        return 100.0 * 4.0 / 3.0 * math.pi * self.rho * self.r**3

    @property
    def reach(self) -> float:
        """How far from 0 a point may lie [unit] so that every cell near it has a packable id."""
        return (COORD_LIMIT - 4) * self.cell

    def check_points(self, p: np.ndarray, name: str = "origins") -> None:
        """Points whose rays (to the horizon) stay within :attr:`reach`."""
        far = float(np.max(np.abs(p), initial=0.0)) + self.horizon + 2 * self.r
        if far > self.reach:
            raise ValueError(f"{name} and the horizon reach {far:.6g} from 0, beyond the unbounded field's id range "
                             f"{self.reach:.6g} (cells of {self.cell:.6g}); move them closer or shorten the horizon")

    def cells_of(self, p: np.ndarray) -> np.ndarray:
        return np.floor(np.asarray(p, float) / self.cell).astype(np.int64)

    # -- the two streams --------------------------------------------------------------------------
    def counts(self, cells: np.ndarray) -> np.ndarray:
        """Centres in each cell (K, 3) -> (K,) int64: word k mod 4 of the counter (i, j, k div 4, 0)."""
        cells = np.asarray(cells, np.int64).reshape(-1, 3)
        if cells.shape[0] == 0:
            return np.zeros(0, np.int64)
        jit = _jit()
        if jit is not None:
            out = np.empty(cells.shape[0], np.int64)
            _parallel(jit.counts, cells.shape[0], np.ascontiguousarray(cells), np.uint64(self.seed),
                      np.uint64(_KEY_COUNT), self._cdf, out, grain=1 << 14)
            return out
        zq = cells[:, 2] >> 2
        w = philox4x64(_u64(cells[:, 0]), _u64(cells[:, 1]), _u64(zq), np.zeros(cells.shape[0], np.uint64),
                       self.seed, _KEY_COUNT)
        word = np.choose((cells[:, 2] & 3).astype(np.intp), w)
        return np.searchsorted(self._cdf, _uniform(word), side="right").astype(np.int64)

    def spheres(self, cells: np.ndarray, counts: np.ndarray | None = None, with_ids: bool = True):
        """The centres of ``cells`` (K, 3): (centres (M, 3), ids (M,) or None, owner (M,) the cell's row).

        Centre q of a cell is words 3q..3q+2 of the words of counters (i, j, k, 1), (i, j, k, 2), ..."""
        cells = np.asarray(cells, np.int64).reshape(-1, 3)
        n = self.counts(cells) if counts is None else np.asarray(counts, np.int64)
        if n.size and int(n.max(initial=0)) >= 1 << RANK_BITS:
            raise ValueError(f"a field cell holds {int(n.max())} centres, more than the id's {1 << RANK_BITS}")
        jit = _jit()
        if jit is not None:
            start = np.cumsum(n) - n
            centres = np.empty((int(n.sum()), 3))
            _parallel(jit.centres, cells.shape[0], np.ascontiguousarray(cells), n, start, np.uint64(self.seed),
                      np.uint64(_KEY_POSITION), float(self.cell), centres, grain=1 << 12)
            owner = np.repeat(np.arange(cells.shape[0]), n)
            rank = np.arange(owner.size) - start[owner]
            return centres, sphere_ids(cells[owner], rank) if with_ids else None, owner
        blocks = (3 * n + 3) // 4
        owner_b = np.repeat(np.arange(cells.shape[0]), blocks)
        start_b = np.cumsum(blocks) - blocks
        q = np.arange(owner_b.size) - start_b[owner_b]
        cb = cells[owner_b]
        w = philox4x64(_u64(cb[:, 0]), _u64(cb[:, 1]), _u64(cb[:, 2]), (q + 1).astype(np.uint64), self.seed, _KEY_POSITION)
        words = np.stack(w, axis=1)  # (blocks, 4): word 4q + l of each cell
        owner = np.repeat(np.arange(cells.shape[0]), n)
        rank = np.arange(owner.size) - (np.cumsum(n) - n)[owner]
        first = (start_b * 4)[owner] + 3 * rank  # flat index of the centre's first word
        flat = words.ravel()
        u = np.stack([_uniform(flat[first + a]) for a in range(3)], axis=1)
        centres = (cells[owner] + u) * self.cell
        return centres, sphere_ids(cells[owner], rank) if with_ids else None, owner

    def free(self, p: np.ndarray) -> np.ndarray:
        """Whether each point (m, 3) lies outside every sphere: no centre with |c - p|^2 <= r^2, among
        the field cells that the cube of half-side r (grown by a rounding pad) around the point meets."""
        p = np.asarray(p, float).reshape(-1, 3)
        b, r = self.cell, self.r
        reach = r + 1e-9 * (np.max(np.abs(p), axis=1, initial=0.0) + r + b)  # a centre within r lies within reach
        jit = _jit()
        if jit is not None:  # the same cells and test per point, no (point, cell) arrays
            out = np.empty(p.shape[0], np.bool_)
            _parallel(jit.free, p.shape[0], np.ascontiguousarray(p), reach, float(b), float(r), np.uint64(self.seed),
                      np.uint64(_KEY_COUNT), np.uint64(_KEY_POSITION), self._cdf, out, grain=1 << 11)
            return out
        lo = np.floor((p - reach[:, None]) / b).astype(np.int64)
        hi = np.floor((p + reach[:, None]) / b).astype(np.int64)
        k = int(np.max(hi - lo, initial=0)) + 1
        offs = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3)
        cells = lo[:, None, :] + offs[None]
        ok = np.all(cells <= hi[:, None, :], axis=2)
        point = np.broadcast_to(np.arange(p.shape[0])[:, None], ok.shape)[ok]
        centres, _, owner = self.spheres(cells[ok], with_ids=False)
        point = point[owner]
        inside = np.sum((centres - p[point]) ** 2, axis=1) <= r * r
        return np.bincount(point[inside], minlength=p.shape[0]) == 0


class BlockCache:
    """Materialised field cells in blocks of ``block^3`` cells, least recently used evicted past ``max_bytes``.

    :meth:`spheres` answers for any cells; a block is drawn whole on first use (from the field's own
    keys, so the block size changes what is kept, never what is there).  ``peak_bytes`` is the most
    the cache held after a call (a single call needing more than ``max_bytes`` keeps its blocks until
    it returns)."""

    BYTES_PER_SPHERE = 40  # centre (24) and id (8) and the cell offsets

    def __init__(self, field: PoissonField, block: int = 4, max_bytes: int = 64 << 20):
        if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
            raise ValueError(f"block must be an integer >= 1 (field cells per side), got block={block!r}")
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, (int, np.integer)) or max_bytes < 1:
            raise ValueError(f"max_bytes must be an integer >= 1, got max_bytes={max_bytes!r}")
        self.field, self.block, self.max_bytes = field, int(block), int(max_bytes)
        self._lru: OrderedDict = OrderedDict()
        self.bytes = self.peak_bytes = 0
        self.drawn = self.evicted = 0
        k = self.block
        self._local = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3)

    def _draw(self, keys: list) -> None:
        k, L = self.block, self._local.shape[0]
        base = np.array(keys, np.int64).reshape(-1, 3) * k
        cells = (base[:, None, :] + self._local[None]).reshape(-1, 3)
        centres, ids, owner = self.field.spheres(cells)
        per_block = np.bincount(owner // L, minlength=len(keys))
        per_cell = np.bincount(owner, minlength=cells.shape[0]).reshape(len(keys), L)
        ends = np.cumsum(per_block)
        for b, key in enumerate(keys):
            s = ends[b] - per_block[b]
            offsets = np.concatenate([[0], np.cumsum(per_cell[b])])
            entry = (centres[s:ends[b]], ids[s:ends[b]], offsets)
            self._lru[key] = entry
            self.bytes += self.BYTES_PER_SPHERE * int(per_block[b]) + 8 * (L + 1)
        self.drawn += len(keys)

    def spheres(self, cells: np.ndarray):
        """As :meth:`PoissonField.spheres` (same centres, ids, in rank order per cell), through the cache."""
        cells = np.asarray(cells, np.int64).reshape(-1, 3)
        k = self.block
        bkey = cells // k
        local = cells - bkey * k
        lidx = (local[:, 0] * k + local[:, 1]) * k + local[:, 2]
        ukeys, inv = np.unique(bkey, axis=0, return_inverse=True)
        inv = inv.ravel()
        keys = [tuple(int(x) for x in row) for row in ukeys]
        missing = [key for key in keys if key not in self._lru]
        if missing:
            self._draw(missing)
        pools_c, pools_i, starts, counts = [], [], np.zeros(cells.shape[0], np.int64), np.zeros(cells.shape[0], np.int64)
        base = 0
        by_block = np.argsort(inv, kind="stable")
        cut = np.searchsorted(inv[by_block], np.arange(len(keys) + 1))
        for u, key in enumerate(keys):
            self._lru.move_to_end(key)
            c, i, off = self._lru[key]
            rows = by_block[cut[u]:cut[u + 1]]
            starts[rows] = base + off[lidx[rows]]
            counts[rows] = off[lidx[rows] + 1] - off[lidx[rows]]
            pools_c.append(c)
            pools_i.append(i)
            base += c.shape[0]
        self.peak_bytes = max(self.peak_bytes, self.bytes)
        self._evict(len(keys))
        pc = np.concatenate(pools_c) if pools_c else np.zeros((0, 3))
        pi = np.concatenate(pools_i) if pools_i else np.zeros(0, np.int64)
        owner = np.repeat(np.arange(cells.shape[0]), counts)
        idx = np.arange(owner.size) - (np.cumsum(counts) - counts)[owner] + starts[owner]
        return pc[idx], pi[idx], owner

    def _evict(self, keep_last: int) -> None:
        while self.bytes > self.max_bytes and len(self._lru) > keep_last:
            _, (c, i, off) = self._lru.popitem(last=False)
            self.bytes -= self.BYTES_PER_SPHERE * c.shape[0] + 8 * off.shape[0]
            self.evicted += 1
        while self.bytes > self.max_bytes and self._lru:  # the last call's own blocks, once it has its answer
            _, (c, i, off) = self._lru.popitem(last=False)
            self.bytes -= self.BYTES_PER_SPHERE * c.shape[0] + 8 * off.shape[0]
            self.evicted += 1

    def __len__(self) -> int:
        return len(self._lru)


def free_eye(field: PoissonField, seed: int = 0) -> np.ndarray:
    """0 if it lies in free space, else the first free point of a seeded stream uniform within a mean
    free path of 0 (a default eye that exists for every seed and occupancy)."""
    e = np.zeros(3)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(1, 0xE7))))
    while not bool(field.free(e[None])[0]):
        e = (rng.random(3) - 0.5) * 2.0 * field.mean_free_path
    return e


def unbounded_rays(field: PoissonField, m: int, *, origins: str = "outside", seed: int = 0, region: float | None = None,
                   eye=None):
    """m rays in the unbounded field: directions uniform; origins ``outside`` (uniform in a cube of side
    ``region`` centred at 0, in free space: rejection), ``volume`` (uniform in it) or ``eye`` (all from
    ``eye``, which must be free; default :func:`free_eye`).  Depends on (field, m, model, seed, region) only; one
    stream per purpose, independent of the field's."""
    from .rays import make_rays

    if origins not in ("outside", "volume", "eye"):
        raise ValueError(f"origins must be one of outside, volume, eye for an unbounded scene, got origins={origins!r}")
    check_seed(seed)
    side = REGION_PATHS * field.mean_free_path if region is None else float(region)
    check_positive(side, "region")
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(1, 0x0B))))
    d = rng.normal(size=(m, 3))
    d /= norm3(d)[:, None]  # fixed-order sums, as make_rays: the same directions under every numpy build
    if origins == "eye":
        e = free_eye(field, seed) if eye is None else np.asarray(eye, float).reshape(3)
        if not bool(field.free(e[None])[0]):
            raise ValueError(f"the eye {e.tolist()} lies inside a sphere of the field; pick a free point")
        o = np.broadcast_to(e, (m, 3)).copy()
    else:
        o = (rng.random((m, 3)) - 0.5) * side
        if origins == "outside":
            bad = ~field.free(o)
            while bad.any():
                o[bad] = (rng.random((int(bad.sum()), 3)) - 0.5) * side
                bad[bad] = ~field.free(o[bad])
    field.check_points(o)
    return make_rays(o, d, model=f"unbounded-{origins}")


__all__ = ["PoissonField", "BlockCache", "philox4x64", "draws_on", "free_eye", "sphere_ids", "unbounded_rays", "MEAN_PER_CELL", "HORIZON_PATHS"]
