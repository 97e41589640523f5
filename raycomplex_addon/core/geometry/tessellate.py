"""Spheres as triangle meshes: icospheres, for the triangle-based peers of the benchmark (issue 8).

The paper's objects are exact spheres (section 5, item 2); Embree and Blender's BVH tree trace
triangles, so the peers get every sphere as an icosphere.  Level L subdivides the regular
icosahedron L times (each triangle into four, the new vertices pushed out to the unit sphere):
``20 * 4**L`` triangles and ``10 * 4**L + 2`` vertices per sphere.  The vertices lie on the sphere,
so the mesh is inscribed: it covers slightly less than the sphere, which is why a tessellated
peer's hit rate is a little lower than the exact one (the benchmark reports the difference).

The template is built once per level; a scene's mesh is the template scaled by each radius and
shifted to each centre (one broadcast, no loop over spheres).  Triangles of sphere i are the rows
``i * F ... (i + 1) * F - 1`` (F triangles per sphere), so a hit triangle maps back to its sphere
as ``triangle // F`` (:func:`sphere_of`).  Faces wind counter-clockwise seen from outside (outward
normals).  Units: the scene's length unit.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

_PHI = (1.0 + 5.0**0.5) / 2.0
_ICOSAHEDRON_VERTICES = np.array(
    [[-1, _PHI, 0], [1, _PHI, 0], [-1, -_PHI, 0], [1, -_PHI, 0],
     [0, -1, _PHI], [0, 1, _PHI], [0, -1, -_PHI], [0, 1, -_PHI],
     [_PHI, 0, -1], [_PHI, 0, 1], [-_PHI, 0, -1], [-_PHI, 0, 1]], dtype=np.float64)
_ICOSAHEDRON_FACES = np.array(
    [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
     [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
     [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
     [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
MAX_LEVEL = 7  # 327,680 triangles per sphere: far past any use here


def check_level(level) -> int:
    """``level`` as an int in [0, MAX_LEVEL], else ValueError naming it."""
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or not 0 <= level <= MAX_LEVEL:
        raise ValueError(f"tessellation level must be an integer in [0, {MAX_LEVEL}], got level={level!r}")
    return int(level)


def triangles_per_sphere(level: int) -> int:
    """F = 20 * 4**level."""
    return 20 * 4 ** check_level(level)


def vertices_per_sphere(level: int) -> int:
    """V = 10 * 4**level + 2 (Euler: V - E + F = 2 with E = 3F/2)."""
    return 10 * 4 ** check_level(level) + 2


@lru_cache(maxsize=None)
def _template(level: int) -> tuple[np.ndarray, np.ndarray]:
    v = _ICOSAHEDRON_VERTICES / np.linalg.norm(_ICOSAHEDRON_VERTICES, axis=1, keepdims=True)
    f = _ICOSAHEDRON_FACES
    for _ in range(level):
        # the three edges of every face, each edge numbered once (unique over sorted vertex pairs)
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        edges = np.stack([np.stack([a, b], 1), np.stack([b, c], 1), np.stack([c, a], 1)], 1).reshape(-1, 2)
        key = np.sort(edges, axis=1)
        uniq, inverse = np.unique(key, axis=0, return_inverse=True)
        mid = v[uniq[:, 0]] + v[uniq[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = (len(v) + inverse.reshape(-1, 3))  # midpoint vertex of edges ab, bc, ca of each face
        mab, mbc, mca = m[:, 0], m[:, 1], m[:, 2]
        f = np.stack([np.stack([a, mab, mca], 1), np.stack([b, mbc, mab], 1),
                      np.stack([c, mca, mbc], 1), np.stack([mab, mbc, mca], 1)], 1).reshape(-1, 3)
        v = np.concatenate([v, mid])
    v.setflags(write=False)
    f.setflags(write=False)
    return v, f


def icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    """The unit icosphere of ``level``: vertices (V, 3) on the unit sphere and faces (F, 3) (indices
    into the vertices, counter-clockwise seen from outside).  Read-only arrays, cached per level."""
    return _template(check_level(level))


def tessellate(centres, radii, level: int = 1, dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    """Every sphere as an icosphere: vertices (n V, 3) of ``dtype`` and faces (n F, 3) int32 (int64
    when n V does not fit), sphere i owning vertices ``i V ...`` and faces ``i F ...``.

    ``centres`` (n, 3) and ``radii`` (n,) as in :class:`~.scene.Scene`; radii must be > 0."""
    from .._validate import as_finite_array

    level = check_level(level)
    c = as_finite_array(centres, "centres")
    r = as_finite_array(radii, "radii")
    if c.ndim != 2 or c.shape[1] != 3:
        raise ValueError(f"centres must have shape (n, 3), got shape {c.shape}")
    if r.shape != (c.shape[0],):
        raise ValueError(f"radii must have shape ({c.shape[0]},), got shape {r.shape}")
    if np.any(r <= 0):
        i = int(np.argmax(r <= 0))
        raise ValueError(f"radii must be > 0, got {float(r[i])!r} at index {i}")
    tv, tf = _template(level)
    n, nv = c.shape[0], tv.shape[0]
    verts = (c[:, None, :] + r[:, None, None] * tv[None, :, :]).astype(dtype).reshape(-1, 3)
    itype = np.int32 if n * nv < 2**31 else np.int64
    faces = (tf[None, :, :].astype(itype) + (np.arange(n, dtype=itype) * nv)[:, None, None]).reshape(-1, 3)
    return verts, faces


def sphere_of(triangle, level: int) -> np.ndarray:
    """Sphere index of each hit triangle (``triangle // F``); a negative triangle (a miss) gives -1."""
    t = np.asarray(triangle, dtype=np.int64)
    return np.where(t >= 0, t // triangles_per_sphere(level), -1)
