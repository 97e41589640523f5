"""Input configuration model of section 5: spheres whose centres are a Poisson point process.

The paper's model (section 5, items 1 and 2): spheres of radius ``r`` (or radii drawn from a finite
set, section 5.4) whose centres are a Poisson point process of intensity ``rho`` [spheres per unit
volume].  A finite simulation draws the centres uniformly in a cube of side ``(n / rho)^(1/3)``:
with a fixed count ``n`` (what Tables 3 to 6 use) or a Poisson count ``N ~ Poisson(n)`` (the faithful
restriction of the point process to the cube).

Units: lengths in the scene's unit (``r = 1`` in the paper), ``rho`` in spheres per unit^3, the
occupancy ``c`` in per cent of space covered, ``c = 100 * 4/3 * pi * rho * E[r^3]``.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .. import memory
from .._validate import as_finite_array, check_positive

SCENE_STREAM = 0  # spawn key of the scene's random stream (rays use 1, see rays.py)
RADIUS_RANGE = (1e-100, 1e100)  # r^3 and n / rho stay normal float64 numbers (1e-300 underflows r^3)
BYTES_PER_SPHERE = 64  # centres and radii (32 bytes) and the uniforms they are drawn from


def check_seed(seed, name: str = "seed") -> None:
    """A seed: an integer >= 0 (NumPy's SeedSequence takes no negative one)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {name}={seed!r}")


def scene_rng(seed: int) -> np.random.Generator:
    """The scene's own generator: depends on the seed only, never on the algorithm or the rays."""
    check_seed(seed)
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(SCENE_STREAM,))))


def rho_from_c(c: float, r: float | Sequence[float] = 1.0, proportions: Sequence[float] | None = None) -> float:
    """Intensity rho [1/unit^3] from occupancy c [%]: c = 100 * 4/3 pi rho E[r^3] (section 5.3)."""
    return c / (100.0 * 4.0 / 3.0 * math.pi * _moment(r, proportions, 3))


def c_from_rho(rho: float, r: float | Sequence[float] = 1.0, proportions: Sequence[float] | None = None) -> float:
    """Occupancy c [%] from intensity rho: the inverse of :func:`rho_from_c`."""
    return 100.0 * 4.0 / 3.0 * math.pi * rho * _moment(r, proportions, 3)


def side_length(n: float, rho: float) -> float:
    """Side of the cube holding n expected centres at intensity rho: (n / rho)^(1/3)."""
    return (n / rho) ** (1.0 / 3.0)


def mean_free_path(rho: float, r: float | Sequence[float] = 1.0, proportions: Sequence[float] | None = None) -> float:
    """Mean distance to the first hit in the unbounded model, 1 / (rho pi E[r^2]) (eq. 14, R > 2r).

    A ray leaving free space hits its first sphere after an exponential distance with this mean."""
    return 1.0 / (rho * math.pi * _moment(r, proportions, 2))


def _moment(r, proportions, k: int) -> float:
    radii = np.atleast_1d(np.asarray(r, dtype=float))
    p = np.full(radii.shape, 1.0 / radii.size) if proportions is None else np.asarray(proportions, float)
    p = p / p.sum()
    return float(np.sum(p * radii**k))


@dataclass(frozen=True, eq=False)
class Scene:
    """n spheres: ``centres`` (n, 3) and ``radii`` (n,), float64, plus where they came from.

    ``box_lo``/``box_hi`` bound the region the centres were drawn in (the cube of the Poisson model;
    for a user's scene, the box of its centres).  ``bounds`` grows it by the largest radius so that it
    holds every sphere whole.
    """

    centres: np.ndarray
    radii: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    rho: float
    model: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.radii.shape[0])

    @property
    def side(self) -> float:
        """Side length of the centres' cube (largest extent for a user's box)."""
        return float(np.max(self.box_hi - self.box_lo))

    @property
    def centre(self) -> np.ndarray:
        return (self.box_lo + self.box_hi) / 2.0

    @functools.cached_property
    def c(self) -> float:
        """Occupancy in per cent: 100 rho 4/3 pi mean(r^3); computed once per scene (a mean over every
        radius: 0.6 ms at n = 10^5, read by every block of rays drawn)."""
        if self.n == 0:
            return 0.0
        return 100.0 * 4.0 / 3.0 * math.pi * self.rho * float(np.mean(self.radii**3))

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Box holding every sphere whole: the centres' box grown by the largest radius."""
        grow = float(self.radii.max()) if self.n else 0.0
        return self.box_lo - grow, self.box_hi + grow

    def ray_end(self, origin, direction, t: float) -> np.ndarray:
        """Where a ray drawn from ``origin`` along ``direction`` ends: its hit at distance ``t``, or,
        for a miss (t = inf), its exit from :attr:`bounds` (a ray missing the box: one scene side)."""
        from ..geometry.slab import clip

        o = np.asarray(origin, float)
        d = np.asarray(direction, float)
        d = d / np.linalg.norm(d)
        if math.isfinite(t):
            return o + t * d
        lo, hi = self.bounds
        t0, t1, inside = clip(o[None], d[None], lo, hi)
        length = float(t1[0]) if bool(inside[0]) and math.isfinite(float(t1[0])) else float(self.side) or 1.0
        return o + max(length, 1e-6) * d

    def without_spheres_containing(self, point) -> "Scene":
        """The scene conditioned on ``point`` lying in free space: spheres containing it removed.

        For a Poisson count this is exactly the conditional point process (a Poisson process restricted
        to the complement of a region is independent of the region), which is what the provocative
        analysis assumes for its eye."""
        p = as_finite_array(point, "point", shape=(3,))
        keep = np.sum((self.centres - p) ** 2, axis=1) > self.radii**2
        model = dict(self.model, free_point=p.tolist(), removed=int((~keep).sum()))
        return Scene(self.centres[keep], self.radii[keep], self.box_lo, self.box_hi, self.rho, model)


def poisson_scene(
    *,
    n: int,
    c: float | None = None,
    rho: float | None = None,
    r: float = 1.0,
    radii: Sequence[float] | None = None,
    proportions: Sequence[float] | None = None,
    count: str = "fixed",
    seed: int = 0,
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    max_memory: int | None = None,
) -> Scene:
    """Spheres with Poisson centres in the cube [origin, origin + side]^3 (section 5).

    Give exactly one of the occupancy ``c`` [%] and the intensity ``rho``.  Radii: ``r`` for equal
    spheres, or ``radii`` with ``proportions`` (default: equal) for a finite mix (section 5.4).
    ``count="fixed"`` draws exactly ``n`` centres (the paper's tables); ``count="poisson"`` draws
    ``Poisson(n)`` of them in the same cube.  The same seed gives the same scene on every platform
    (PCG64 uniforms scaled and shifted: IEEE arithmetic only).  Scenes of different ``n`` (or ``c``)
    drawn from one seed share their uniforms, so they are rescaled copies of each other: use one
    seed per scene where a sweep needs independent scenes.  Radii lie in :data:`RADIUS_RANGE`; a
    scene whose n would take more than ``max_memory`` bytes (default :func:`memory.default_limit`)
    is a :class:`memory.MemoryLimitError`, before anything is drawn.
    """
    if (c is None) == (rho is None):
        raise ValueError(f"give exactly one of c and rho, got c={c!r}, rho={rho!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be a non-negative integer, got n={n!r}")
    if count not in ("fixed", "poisson"):
        raise ValueError(f"count must be 'fixed' or 'poisson', got count={count!r}")
    check_seed(seed)
    need = BYTES_PER_SPHERE * (n + 10 * math.sqrt(n) if count == "poisson" else n)
    cap = memory.limit(max_memory)
    if need > cap:
        raise memory.MemoryLimitError(f"a Poisson scene of n={n} spheres would need about {memory.human(need)}, above the "
                                      f"memory limit {memory.human(cap)} (--max-memory); choose a smaller n")
    if radii is None:
        if proportions is not None:
            raise ValueError(f"proportions need radii, got proportions={proportions!r} without radii")
        check_positive(r, "r")
        check_radii([r], "r")
        mix = np.array([float(r)])
        p = np.array([1.0])
    else:
        mix = as_finite_array(radii, "radii").ravel()
        if mix.size == 0:
            raise ValueError(f"radii must not be empty, got radii={list(radii)!r}")
        if np.any(mix <= 0):
            raise ValueError(f"radii must be > 0, got radii={mix.tolist()!r}")
        check_radii(mix, "radii")
        if proportions is None:
            p = np.full(mix.size, 1.0 / mix.size)
        else:
            p = as_finite_array(proportions, "proportions").ravel()
            if p.size != mix.size:
                raise ValueError(f"proportions must have one entry per radius ({mix.size}), got proportions={p.tolist()!r}")
            if np.any(p < 0) or p.sum() <= 0:
                raise ValueError(f"proportions must be >= 0 with a positive sum, got proportions={p.tolist()!r}")
            p = p / p.sum()
    if c is not None:
        check_finite_scalar(c, "c")
        if not 0.0 < c < 100.0:
            raise ValueError(f"c must be in (0, 100) per cent, got c={c!r}")
        rho = rho_from_c(c, mix, p)
    else:
        check_positive(rho, "rho")
    o = as_finite_array(origin, "origin", shape=(3,))
    rng = scene_rng(seed)
    count_n = int(rng.poisson(n)) if count == "poisson" else int(n)
    side = side_length(n, rho) if n > 0 else 0.0
    centres = o + side * rng.random((count_n, 3))
    sphere_radii = mix[rng.choice(mix.size, size=count_n, p=p)] if mix.size > 1 else np.full(count_n, mix[0])
    model = dict(kind="poisson", n=int(n), count=count, c=c_from_rho(rho, mix, p), rho=float(rho),
                 radii=mix.tolist(), proportions=p.tolist(), seed=int(seed), origin=o.tolist(), side=side)
    return Scene(centres + 0.0, sphere_radii, o.copy(), o + side, float(rho), model)


def user_scene(centres, radii, *, box=None) -> Scene:
    """A user's spheres: arbitrary centres (n, 3) and radii (n,) or one radius for all.

    ``box`` (lo, hi) is the region the scene stands for; by default the box of the centres.  rho is
    n divided by that box's volume (0 for a flat or empty box)."""
    cen = as_finite_array(centres, "centres").reshape(-1, 3) if np.size(centres) else np.zeros((0, 3))
    rad = as_finite_array(radii, "radii")
    if rad.ndim == 0:
        rad = np.full(cen.shape[0], float(rad))
    if rad.shape != (cen.shape[0],):
        raise ValueError(f"radii must have one entry per centre ({cen.shape[0]}), got shape {rad.shape}")
    if np.any(rad <= 0):
        i = int(np.argmax(rad <= 0))
        raise ValueError(f"radii must be > 0, got radius {float(rad[i])!r} at index {i}")
    if box is None:
        lo = cen.min(axis=0) if cen.size else np.zeros(3)
        hi = cen.max(axis=0) if cen.size else np.zeros(3)
    else:
        lo = as_finite_array(box[0], "box lo", shape=(3,))
        hi = as_finite_array(box[1], "box hi", shape=(3,))
    vol = float(np.prod(hi - lo))
    rho = cen.shape[0] / vol if vol > 0 else 0.0
    return Scene(cen + 0.0, rad.astype(float), lo.astype(float), hi.astype(float), rho, dict(kind="user", n=int(cen.shape[0])))


def check_radii(radii, name: str) -> None:
    """Radii of a Poisson scene inside :data:`RADIUS_RANGE`."""
    lo, hi = RADIUS_RANGE
    for x in radii:
        if not lo <= float(x) <= hi:
            raise ValueError(f"{name} must be in [{lo:g}, {hi:g}] (scene sizes beyond it leave floating point), "
                             f"got {name}={float(x)!r}")


def check_finite_scalar(x, name: str) -> None:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) or not math.isfinite(x):
        raise ValueError(f"{name} must be a finite number, got {name}={x!r}")
