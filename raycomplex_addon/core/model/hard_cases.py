"""The catalogue of hard cases: small scenes with rays chosen where floating point is weakest.

Each :class:`HardCase` is one family of the stability report (:mod:`..measure.stability`): a scene
and a batch of rays built with :func:`rays.make_rays`, so they are the rays a user can make.  The
families: grazing and tangent rays at r(1 +- 1e-12 .. 1e-15) (with controls at r(1 +- 1e-6)), a
sphere 1e7 away, spheres of radius 1e-6, origins exactly on surfaces and within one ulp of them
(going out and in, with and without ``origin_sphere``), origins inside spheres, lattices with rays
along cell planes, axes and bisectors given with -0.0 components, duplicate and concentric spheres,
every centre at one point, a scene translated by 1e6 and by 1e9, rays through Voronoi vertices and
cospherical sites.  Most rays start at a few fixed points, so the eye-based algorithms (provocative,
ray coherence) answer them too.  ``reduced=True`` gives the small catalogue CI runs (same families,
fewer rays).  Everything is deterministic (fixed seeds).  Lengths in the scene's unit.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations, product

import numpy as np

from ..geometry.kernel import dot3, norm3
from .rays import Rays, make_rays, random_rays
from .scene import Scene, poisson_scene, user_scene

GRAZE = (1e-12, 1e-13, 1e-14, 1e-15)  # relative offsets of the grazing rays from tangency
CONTROL = (1e-6,)  # offsets far enough from tangency for float64 to decide (not ambiguous)


@dataclass(frozen=True, eq=False)
class HardCase:
    """One family: a ``name``, what it tests (``description``), the ``scene`` and its ``rays``."""

    name: str
    description: str
    scene: Scene
    rays: Rays


class _Rays:
    """Accumulates (origins, directions, origin_sphere) and makes one validated batch."""

    def __init__(self):
        self.o, self.d, self.i = [], [], []

    def add(self, o, d, origin_sphere=-1):
        d = np.atleast_2d(np.asarray(d, float))
        o = np.broadcast_to(np.asarray(o, float), d.shape)
        self.o.append(o), self.d.append(d)
        self.i.append(np.broadcast_to(np.asarray(origin_sphere, np.int64), (d.shape[0],)))

    def rays(self) -> Rays:
        return make_rays(np.concatenate(self.o), np.concatenate(self.d), np.concatenate(self.i))


def _perpendicular(u: np.ndarray, k: int, rng) -> np.ndarray:
    """k random unit vectors perpendicular to the unit vector u."""
    v = rng.normal(size=(k, 3))
    v -= dot3(v, np.broadcast_to(u, v.shape))[:, None] * u
    return v / norm3(v)[:, None]


def graze_factors(controls=CONTROL) -> np.ndarray:
    """Line distances, in radii, of the grazing rays: 1 (tangent), 1 +- GRAZE and 1 +- controls."""
    off = np.array(GRAZE + tuple(controls))
    return np.concatenate([[1.0], 1.0 - off, 1.0 + off])


def grazing(eye, centre, r: float, factors, per: int, rng) -> np.ndarray:
    """Directions from ``eye`` whose lines pass at ``r * factor`` from ``centre`` (``per`` random
    ones per factor): d = cos(a) w + sin(a) v with sin(a) = r f / |w|, w = centre - eye."""
    w = np.asarray(centre, float) - np.asarray(eye, float)
    dist = float(norm3(w))
    u = w / dist
    s = np.repeat(r * np.asarray(factors, float) / dist, per)
    v = _perpendicular(u, s.size, rng)
    return np.sqrt(1.0 - s * s)[:, None] * u + s[:, None] * v


def lattice(k: int, spacing: float, start: float = 0.0) -> np.ndarray:
    g = start + spacing * np.arange(k)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


def lattice_directions() -> np.ndarray:
    """The 26 directions with components in {-1, 0, 1}: axes, face and body diagonals."""
    return np.array([v for v in product((-1.0, 0.0, 1.0), repeat=3) if any(v)])


def _pick(n: int, k: int, rng) -> np.ndarray:
    return np.sort(rng.choice(n, size=min(k, n), replace=False))


def _random_dirs(k: int, rng) -> np.ndarray:
    return rng.normal(size=(k, 3))


# -- the families --------------------------------------------------------------------------------

def tangent(reduced: bool) -> HardCase:
    sc = user_scene(lattice(3, 3.0), 1.0)
    rng = np.random.default_rng(11)
    b = _Rays()
    for eye in ((-4.3, 1.1, 0.7), (1.5, 1.5, 1.5)):
        for j in _pick(sc.n, 6 if reduced else sc.n, rng):
            b.add(eye, grazing(eye, sc.centres[j], 1.0, graze_factors((1e-6, 1e-8)), 1 if reduced else 2, rng))
    return HardCase("tangent", "rays from two eyes tangent to lattice spheres and grazing them at r(1 +- 1e-12 .. 1e-15); "
                    "controls at r(1 +- 1e-6, 1e-8)", sc, b.rays())


def far_1e7(reduced: bool) -> HardCase:
    rng = np.random.default_rng(12)
    far = rng.normal(size=(2, 3))
    far = 1e7 * far / norm3(far)[:, None]
    near = np.array([[2.0, 0.5, -1.0], [-2.5, 1.0, 0.5], [0.5, -2.0, 2.5], [1.0, 2.5, 1.5]])
    sc = user_scene(np.vstack([near, far]), np.array([1.0, 1.0, 0.5, 1.0, 1.0, 10.0]))
    b = _Rays()
    per = 1 if reduced else 3
    for eye in ((0.0, 0.0, 0.0), (0.5, -0.25, 0.125)):
        for j in (4, 5):
            r = float(sc.radii[j])
            inner = sc.centres[j] + 0.9 * r * _perpendicular(np.array([0.0, 0.0, 1.0]), 4 * per, rng) * rng.random((4 * per, 1))
            b.add(eye, inner - np.asarray(eye))
            b.add(eye, grazing(eye, sc.centres[j], r, graze_factors(), per, rng))
        b.add(eye, _random_dirs(8 * per, rng))
    return HardCase("far_1e7", "spheres (r = 1 and 10) 1e7 away beside near ones: aimed, grazing and random rays from two eyes",
                    sc, b.rays())


def tiny(reduced: bool) -> HardCase:
    sc = user_scene(lattice(4, 1.0), 1e-6)
    rng = np.random.default_rng(13)
    b = _Rays()
    per = 1 if reduced else 2
    for eye in ((0.5, 0.5, 0.5), (-1.3, 0.4, 0.2)):
        for j in _pick(sc.n, 4 if reduced else 16, rng):
            target = sc.centres[j] + 0.5e-6 * _perpendicular(np.array([1.0, 0.0, 0.0]), 2 * per, rng)
            b.add(eye, target - np.asarray(eye))
            b.add(eye, grazing(eye, sc.centres[j], 1e-6, graze_factors((1e-6, 1e-7)), per, rng))
    return HardCase("tiny_1e-6", "a lattice of spheres of radius 1e-6 at spacing 1: aimed and grazing rays from two eyes", sc, b.rays())


def signed_permutations(*bases) -> np.ndarray:
    """Every point whose coordinates are a permutation of a base's, with any signs (sorted, no -0.0)."""
    pts = {tuple(a * s + 0.0 for a, s in zip(perm, signs))
           for base in bases for perm in permutations(base) for signs in product((1.0, -1.0), repeat=3)}
    return np.array(sorted(pts))


# exact surface offsets for r = 1.25: the axes and the 3-4-5 points (0.75, 1, 0) with signs and orders
R_EXACT = 1.25
EXACT_OFFSETS = signed_permutations((1.25, 0.0, 0.0), (0.75, 1.0, 0.0))  # 30 offsets of length exactly 1.25


def _surface_scene() -> Scene:
    return user_scene(lattice(3, 4.0), R_EXACT)  # dyadic centres and radius: surface points are exact


def _surface_directions(n: np.ndarray, rng) -> list[np.ndarray]:
    """Going out and in along the normal n, obliquely, and (for axis points) exactly along the tangent plane."""
    t = _perpendicular(n / norm3(n), 2, rng)
    dirs = [n, -n, n + 0.9 * R_EXACT * t[0], -n + 0.9 * R_EXACT * t[1]]
    if np.count_nonzero(n) == 1:  # exact tangents: two axes perpendicular to n
        dirs += [np.roll(np.sign(n), k) for k in (1, 2)]
    return dirs


def surface_exact(reduced: bool) -> HardCase:
    sc = _surface_scene()
    rng = np.random.default_rng(14)
    b = _Rays()
    spheres = (13, 0) if reduced else _pick(sc.n, 9, rng)
    offs = EXACT_OFFSETS if not reduced else EXACT_OFFSETS[np.count_nonzero(EXACT_OFFSETS, axis=1) == 1]
    for j in spheres:
        for n in offs:
            p = sc.centres[j] + n
            for d in _surface_directions(n, rng):
                for leaves in (int(j), -1):  # a secondary ray (excludes its sphere) and a primary one
                    b.add(p, d, leaves)
    return HardCase("surface_exact", "origins exactly on spheres (dyadic centres, r = 1.25): going out, in, obliquely and "
                    "along the tangent plane, with and without origin_sphere", sc, b.rays())


def surface_ulp(reduced: bool) -> HardCase:
    sc = _surface_scene()
    rng = np.random.default_rng(15)
    b = _Rays()
    spheres = (13,) if reduced else _pick(sc.n, 6, rng)
    offs = EXACT_OFFSETS[:: 6 if reduced else 2]
    for j in spheres:
        for n in offs:
            p = sc.centres[j] + n
            for q in (np.nextafter(p, p + n), np.nextafter(p, p - n)):  # one ulp out, one ulp in
                for d in _surface_directions(n, rng)[:4]:
                    for leaves in (int(j), -1):
                        b.add(q, d, leaves)
    sr = random_rays(sc, 24 if reduced else 200, "surface", seed=15)
    b.add(sr.origins, sr.directions, sr.origin_sphere)
    b.add(sr.origins, sr.directions, -1)
    return HardCase("surface_ulp", "origins one ulp outside and inside exact surface points, and the 'surface' origin "
                    "model's rays, with and without origin_sphere", sc, b.rays())


def inside(reduced: bool) -> HardCase:
    rng = np.random.default_rng(16)
    c = lattice(3, 3.0) + rng.uniform(-0.3, 0.3, (27, 3))
    r = rng.uniform(0.8, 1.4, 27)
    c = np.vstack([c, c[13], c[13]])  # a concentric nest around sphere 13
    r = np.concatenate([r, [0.5 * r[13], 0.25 * r[13]]])
    sc = user_scene(c, r)
    b = _Rays()
    per = 2 if reduced else 6
    for j in ([13, 27, 28, 4] if reduced else range(sc.n)):
        b.add(sc.centres[j], _random_dirs(per, rng))  # from the centre: an eye inside
        for frac in (0.5, 0.999, 1 - 1e-7):
            u = _random_dirs(per, rng)
            u /= norm3(u)[:, None]
            b.add(sc.centres[j] + frac * sc.radii[j] * u, np.where(rng.random((per, 1)) < 0.5, u, -u) + 0.3 * _random_dirs(per, rng))
    return HardCase("inside", "origins inside spheres (centres, half-way, 0.999 r and 1 - 1e-7 r out; overlapping and "
                    "concentric spheres): the exit point", sc, b.rays())


def lattice_planes(reduced: bool) -> HardCase:
    sc = user_scene(lattice(4, 2.0), 1.0)  # touching spheres: the cell planes x = 1, 3, 5 are contact planes
    rng = np.random.default_rng(17)
    b = _Rays()
    dirs = lattice_directions()
    eyes = [(1.0, 1.0, 1.0), (3.0, 3.0, 3.0), (1.0, 1.0, 0.0), (-3.0, 1.0, 1.0)] + ([] if reduced else [(3.0, 1.0, 5.0), (-3.0, 0.0, 0.0)])
    for eye in eyes:
        b.add(eye, dirs)
        inplane = _random_dirs(4 if reduced else 12, rng)
        inplane[np.arange(inplane.shape[0]), rng.integers(0, 3, inplane.shape[0])] = 0.0  # in a coordinate plane
        b.add(eye, inplane)
    for y, z in [(1.0, 1.0), (1.0, 0.0), (0.0, 0.0), (3.0, 2.0)]:  # along x on cell planes, from outside
        b.add((-3.0, y, z), [(1.0, 0.0, 0.0), (1.0, 0.5, 0.0), (1.0, 0.0, -0.25)])
    return HardCase("lattice_planes", "a 4^3 lattice of touching spheres (spacing 2 r): rays from cell corners and face "
                    "centres along axes, face and body diagonals and in coordinate planes", sc, b.rays())


def axes_negzero(reduced: bool) -> HardCase:
    c = [(s * 3.0, 0.0, 0.0) for s in (1, -1)] + [(0.0, s * 3.0, 0.0) for s in (1, -1)] + [(0.0, 0.0, s * 3.0) for s in (1, -1)]
    c += [(x, y, 0.0) for x in (2.0, -2.0) for y in (2.0, -2.0)] + [v for v in product((2.0, -2.0), repeat=3)]
    sc = user_scene(np.array(c), 1.0)
    b = _Rays()
    z = -0.0
    signed = [tuple(z if a == 0 else a for a in v) for v in lattice_directions()]  # zeros given as -0.0
    for eye in ((z, 0.0, z), (0.0, z, 1.0)) + (() if reduced else ((1.0, z, z),)):
        b.add(eye, signed)
        b.add(eye, lattice_directions())
    for o in ((-6.0, z, 0.0), (z, -6.0, z), (-6.0, 1.0, z)):  # along an axis, on a cell plane; tangent at y = r
        b.add(o, [(1.0, z, z), (1.0, 0.0, 0.0), (1.0, 1.0, z), (1.0, z, 1.0)])
    return HardCase("axes_negzero", "a scene symmetric about 0: rays from 0 and points on cell planes along axes and "
                    "bisectors whose zero components are -0.0", sc, b.rays())


def duplicates(reduced: bool) -> HardCase:
    c = [(0.0, 0.0, 0.0)] * 3 + [(3.0, 0.0, 0.0)] * 2 + [(0.0, 4.0, 0.0)] * 4 + [(3.0, 4.0, 0.0), (-3.0, 0.0, 0.0), (-2.5, 0.0, 0.0)]
    r = [1.0] * 3 + [1.0] * 2 + [0.5, 1.0, 1.0, 1.5] + [1.0, 1.0, 0.5]  # (-3, 0, 0) r 1 and (-2.5, 0, 0) r 0.5 touch inside at x = -2
    c, r = c + [(3.0, 4.0, 0.0)], r + [1.0]  # a duplicate far from its twin in index
    sc = user_scene(np.array(c), np.array(r))
    rng = np.random.default_rng(18)
    b = _Rays()
    per = 4 if reduced else 16
    for eye in ((-6.0, 0.3, 0.2), (0.0, 4.0, 0.75), (0.0, 0.0, 0.0), (1.5, 2.0, 0.0)):
        b.add(eye, sc.centres - np.asarray(eye) + np.where(np.all(sc.centres == eye, axis=1), 1.0, 0.0)[:, None])
        b.add(eye, _random_dirs(per, rng))
        for j in (0, 3, 8):
            if norm3(sc.centres[j] - eye) > 2 * sc.radii[j]:
                b.add(eye, grazing(eye, sc.centres[j], float(sc.radii[j]), [1.0, 1 - 1e-6, 1 + 1e-6], 1, rng))
    b.add((-5.0, 0.0, 0.0), [(1.0, 0.0, 0.0)])  # meets the inner tangent point of two spheres: an exact tie
    return HardCase("duplicates", "duplicate spheres (3 and 2 copies, twins far apart in index), a concentric nest, two "
                    "internally touching spheres: the lowest index wins an exact tie", sc, b.rays())


def one_centre(reduced: bool) -> HardCase:
    radii = np.array([1.0] * 6 + [0.5, 0.75, 1.25, 1.5, 2.0, 2.0, 3.0, 3.0, 0.25, 1.0])
    p = (0.25, -0.5, 0.125)
    sc = user_scene(np.tile(p, (radii.size, 1)), radii)
    rng = np.random.default_rng(19)
    b = _Rays()
    per = 6 if reduced else 24
    for eye in ((5.0, 1.0, -2.0), p, (1.35, -0.5, 0.125)):
        b.add(eye, _random_dirs(per, rng))
    b.add((5.0, 1.0, -2.0), grazing((5.0, 1.0, -2.0), p, 3.0, graze_factors(), 1, rng))
    b.add((5.0, 1.0, -2.0), grazing((5.0, 1.0, -2.0), p, 1.0, graze_factors(), 1, rng))
    return HardCase("one_centre", "16 spheres (6 of radius 1, the others 0.25 .. 3) all centred at one point; eyes "
                    "outside, at the centre and between shells", sc, b.rays())


def _translated(shift: float, reduced: bool) -> HardCase:  # noqa: ARG001  (the same rays when reduced)
    base = poisson_scene(n=64, c=10.0, seed=3)
    offset = shift * np.array([1.0, -1.0, 0.5])
    sc = user_scene(base.centres + offset, base.radii)
    rng = np.random.default_rng(20)
    b = _Rays()
    per = 64  # also when reduced: fewer rays miss the float32 pre-filter's failures at 1e6
    eyes = [base.centre + offset, base.box_lo + offset + 0.3]
    for eye in eyes:
        b.add(eye, _random_dirs(per, rng))
        for j in _pick(sc.n, 8, rng):
            if norm3(sc.centres[j] - eye) > 2 * sc.radii[j]:
                b.add(eye, grazing(eye, sc.centres[j], float(sc.radii[j]), graze_factors(), 1, rng))
    sr = random_rays(sc, per, "surface", seed=20)
    b.add(sr.origins, sr.directions, sr.origin_sphere)
    vr = random_rays(sc, per, "volume", seed=21)
    b.add(vr.origins, vr.directions, -1)
    label = f"{shift:.0e}".replace("+0", "").replace("+", "")
    return HardCase(f"translated_{label}", f"a Poisson scene (n = 64, c = 10 %) translated by {shift:g} (1, -1, 0.5): "
                    "eye, grazing, surface and volume rays", sc, b.rays())


def translated_1e6(reduced: bool) -> HardCase:
    return _translated(1e6, reduced)


def translated_1e9(reduced: bool) -> HardCase:
    return _translated(1e9, reduced)


def voronoi_vertices(reduced: bool) -> HardCase:
    sc = user_scene(lattice(4, 2.0), 0.5)  # cubic sites: every cube centre is a vertex of 8 cells
    rng = np.random.default_rng(21)
    b = _Rays()
    eyes = [(1.0, 1.0, 1.0), (3.0, 3.0, 3.0), (3.0, 1.0, 5.0)]
    for eye in eyes:
        b.add(eye, lattice_directions())  # along Voronoi edges (axes), across faces and through sites
        b.add(eye, _random_dirs(4 if reduced else 16, rng))
    for o in ((-5.0, 1.2, 0.3), (9.0, -2.0, 4.0)):  # from outside through vertices
        b.add(o, np.array([(1.0, 1.0, 1.0), (3.0, 3.0, 3.0), (5.0, 3.0, 1.0), (3.0, 5.0, 5.0)]) - np.asarray(o))
    return HardCase("voronoi_vertices", "a 4^3 lattice of sites (r = 0.5, spacing 2): rays from Voronoi vertices along "
                    "Voronoi edges and through sites, and from outside through vertices", sc, b.rays())


def cospherical(reduced: bool) -> HardCase:
    c = signed_permutations((3.0, 0.0, 0.0), (2.0, 2.0, 1.0))  # the 30 integer points at distance exactly 3 from 0
    sc = user_scene(c, 0.4)
    rng = np.random.default_rng(22)
    b = _Rays()
    for eye in ((0.0, 0.0, 0.0), (0.5, 0.25, -0.125), (7.0, 0.5, 0.25)):
        b.add(eye, sc.centres - np.asarray(eye))
        b.add(eye, _random_dirs(6 if reduced else 24, rng))
    for j in _pick(sc.n, 3 if reduced else 12, rng):
        b.add((0.0, 0.0, 0.0), grazing((0.0, 0.0, 0.0), sc.centres[j], 0.4, graze_factors(), 1, rng))
    return HardCase("cospherical", "30 sites exactly on one sphere (|c| = 3, r = 0.4): rays from the common centre, "
                    "near it and from outside", sc, b.rays())


FAMILIES = {"tangent": tangent, "far_1e7": far_1e7, "tiny_1e-6": tiny, "surface_exact": surface_exact,
            "surface_ulp": surface_ulp, "inside": inside, "lattice_planes": lattice_planes, "axes_negzero": axes_negzero,
            "duplicates": duplicates, "one_centre": one_centre, "translated_1e6": translated_1e6,
            "translated_1e9": translated_1e9, "voronoi_vertices": voronoi_vertices, "cospherical": cospherical}


def catalogue(reduced: bool = False, families=None) -> list[HardCase]:
    """The hard-case families (all, or those named in ``families``), full or ``reduced``."""
    names = list(FAMILIES) if families is None else list(families)
    unknown = [n for n in names if n not in FAMILIES]
    if unknown:
        raise ValueError(f"unknown hard-case family {unknown[0]!r}; known: {', '.join(FAMILIES)}")
    return [FAMILIES[n](reduced) for n in names]
