"""The complementer plane algorithm in 3D, counted for small n (section 4.7, Figures 9 to 11).

Event circles: for each pair of spheres the projection diagram changes where the projected circles
become tangent, 4 circles on the direction sphere per pair (Figure 11; equal radii make the inner
pair degenerate), M = 4 C(n, 2) in general.  The number of topologically different diagrams is the
number of faces of their arrangement, counted exactly by Euler's formula F = E - V + 1 + C and checked
from below by sampling directions: O(n^4), the paper's count (whole sphere of directions; the paper's
hemisphere count is about half; slab events the paper omits are not counted, so F is its lower figure).
The storage of one diagram (Figure 9: slabs, curves, territories, lists; O(n^3), O(n^8) in all) is
measured at sampled, area-weighted directions.

Directions are unit vectors; lengths in the scene unit.  Details: docs/algorithms/complementer_plane.md.
"""
from __future__ import annotations

import numpy as np

from .._validate import as_finite_array


def event_circles(centres, radii, tol: float = 1e-12):
    """(axes (M, 3), heights (M,)): the circles {d : axis . d = height} with |height| < 1, coincident
    circles merged, each canonicalised so that its axis has a positive first non-zero component."""
    c = as_finite_array(centres, "centres").reshape(-1, 3)
    r = np.broadcast_to(as_finite_array(radii, "radii"), (c.shape[0],)).astype(float)
    i, j = np.triu_indices(c.shape[0], 1)
    w = c[j] - c[i]
    D = np.sqrt((w * w).sum(1))
    if np.any(D < r[i] + r[j]):
        k = int(np.argmax(D < r[i] + r[j]))
        raise ValueError(f"spheres {i[k]} and {j[k]} overlap (centre distance {D[k]:.6g} < {r[i[k]] + r[j[k]]:.6g})")
    u = w / D[:, None]
    axes, hs = [], []
    for k in (r[i] + r[j], np.abs(r[i] - r[j])):
        h = np.sqrt(np.maximum(0.0, 1.0 - (k / D) ** 2))
        ok = h < 1 - tol
        for sign in (1.0, -1.0):
            axes.append(u[ok]), hs.append(sign * h[ok])
    A, H = np.concatenate(axes), np.concatenate(hs)
    flip = _negative_first(A)
    A[flip], H[flip] = -A[flip], -H[flip]
    key = np.round(np.column_stack([A, H]) / 1e-9).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    first = np.sort(first)
    return A[first], H[first]


def _negative_first(A):
    s = np.where(A[:, 0] != 0, A[:, 0], np.where(A[:, 1] != 0, A[:, 1], A[:, 2]))
    return s < 0


def arrangement_faces(axes, heights, merge: float = 1e-9) -> dict:
    """Faces of the arrangement of circles on the unit sphere by Euler's formula; also V, E, C.

    Circle i is {d : axes[i] . d = heights[i]} (unit axes (M, 3), heights in [-1, 1]).  V counts the
    distinct pairwise intersection points (merged within ``merge``), E the arcs (the vertices on each
    circle; a circle without one is one closed edge), C the connected components of the union of
    circles; F = E - V + 1 + C.  Returns {circles, vertices, edges, components, faces}; with no circle
    the sphere is one face."""
    M = axes.shape[0]
    if M == 0:
        return {"circles": 0, "vertices": 0, "edges": 0, "components": 0, "faces": 1}
    a, b = np.triu_indices(M, 1)
    A1, A2, h1, h2 = axes[a], axes[b], heights[a], heights[b]
    cc = (A1 * A2).sum(1)
    cr = np.cross(A1, A2)
    s2 = (cr * cr).sum(1)
    ok = s2 > 1e-24
    den = np.where(ok, 1 - cc * cc, 1.0)
    al = (h1 - cc * h2) / den
    be = (h2 - cc * h1) / den
    base = al[:, None] * A1 + be[:, None] * A2
    q = (base * base).sum(1)
    g2 = np.where(ok, (1 - q) / np.where(ok, s2, 1.0), -1.0)
    meet = ok & (g2 >= -1e-14)
    g = np.sqrt(np.maximum(g2[meet], 0.0))
    pts = np.concatenate([base[meet] + g[:, None] * cr[meet], base[meet] - g[:, None] * cr[meet]])
    owners = np.concatenate([np.stack([a[meet], b[meet]], 1)] * 2)
    if pts.shape[0] == 0:
        return {"circles": M, "vertices": 0, "edges": 0, "components": M, "faces": M + 1}
    key = np.round(pts / merge).astype(np.int64)
    _, vid = np.unique(key, axis=0, return_inverse=True)
    vid = np.asarray(vid).reshape(-1)
    V = int(vid.max()) + 1
    inc = np.unique(np.concatenate([np.stack([owners[:, 0], vid], 1), np.stack([owners[:, 1], vid], 1)]), axis=0)
    E = int(inc.shape[0])  # a circle with k distinct vertices has k edges
    parent = np.arange(M)

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for x, y in np.unique(owners, axis=0):
        rx, ry = find(x), find(y)
        if rx != ry:
            parent[rx] = ry
    C = len({find(x) for x in range(M)})
    return {"circles": M, "vertices": V, "edges": E, "components": C, "faces": E - V + 1 + C}


def sample_directions(k: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z = 2 * rng.random(k) - 1
    phi = 2 * np.pi * rng.random(k)
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], 1)


def sampled_faces(axes, heights, k: int = 200000, seed: int = 0) -> int:
    """Distinct sign vectors of k random directions: a lower bound on the faces."""
    d = sample_directions(k, seed)
    signs = (d @ axes.T > heights[None, :])
    return int(np.unique(np.packbits(signs, axis=1), axis=0).shape[0])


def diagram_storage(centres, radii, d) -> dict:
    """Slabs, boundary curves, territories and list entries of the projection diagram of direction d."""
    c = np.asarray(centres, float).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radii, float), (c.shape[0],))
    d = np.asarray(d, float) / np.linalg.norm(d)
    e1 = np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    x, y = c @ e1, c @ e2
    xs = [x - r, x + r]
    i, j = np.triu_indices(c.shape[0], 1)
    dx, dy = x[j] - x[i], y[j] - y[i]
    L = np.sqrt(dx * dx + dy * dy)
    cut = (L < r[i] + r[j]) & (L > np.abs(r[i] - r[j])) & (L > 0)
    if cut.any():  # x of the two intersection points of the projected circles i, j
        ii, jj, dx, dy, L = i[cut], j[cut], dx[cut], dy[cut], L[cut]
        a = (r[ii] ** 2 - r[jj] ** 2 + L * L) / (2 * L)
        hh = np.sqrt(np.maximum(r[ii] ** 2 - a * a, 0))
        mx = x[ii] + a * dx / L
        xs += [mx + hh * dy / L, mx - hh * dy / L]
    X = np.unique(np.concatenate(xs))
    mid = 0.5 * (X[1:] + X[:-1])
    h = r[None, :] ** 2 - (mid[:, None] - x[None, :]) ** 2
    cover = h > 0
    hs = np.sqrt(np.maximum(h, 0))
    lo = np.where(cover, y[None, :] - hs, np.inf)
    hi = np.where(cover, y[None, :] + hs, np.inf)
    ends = np.sort(np.concatenate([lo, hi], 1), axis=1)  # per slab, the curves bottom to top
    ncov = cover.sum(1)
    # entries: per disc, the territories between its two curves = rank(hi) - rank(lo)
    rank_lo = np.array([np.searchsorted(ends[s], lo[s]) for s in range(mid.size)]) if mid.size else np.zeros((0, c.shape[0]))
    rank_hi = np.array([np.searchsorted(ends[s], hi[s]) for s in range(mid.size)]) if mid.size else np.zeros((0, c.shape[0]))
    entries = int(np.where(cover, rank_hi - rank_lo, 0).sum())
    curves = int(2 * ncov.sum())
    return {"slabs": int(mid.size), "curves": curves, "territories": int((2 * ncov + 1).sum()), "list_entries": entries,
            "storage_items": int(mid.size + curves + (2 * ncov + 1).sum() + entries)}


def count_3d(centres, radii, directions: int = 200, samples: int = 100000, seed: int = 0) -> dict:
    """Diagrams (exact, Euler; sampled lower bound), mean per-diagram storage over ``directions``
    random directions, and the estimated total (faces x mean), for one scene of spheres."""
    axes, heights = event_circles(centres, radii)
    faces = arrangement_faces(axes, heights)
    per = [diagram_storage(centres, radii, d) for d in sample_directions(directions, seed + 1)]
    mean = {k: float(np.mean([p[k] for p in per])) for k in per[0]} if per else {}
    n = int(np.asarray(centres).reshape(-1, 3).shape[0])
    return {"n": n, **faces, "sampled_faces": sampled_faces(axes, heights, samples, seed) if samples else None,
            **{f"mean_{k}": v for k, v in mean.items()},
            "total_storage_items": faces["faces"] * mean.get("storage_items", 0.0)}


def random_disjoint_spheres(n: int, c: float = 5.0, r: float = 1.0, seed: int = 0) -> np.ndarray:
    """Centres (n, 3) of n disjoint spheres of radius r in a cube at occupancy c [%] (dart throwing:
    the complementer plane needs disjoint objects; close to the Poisson model at small c)."""
    side = (n * 4.0 / 3.0 * np.pi * r**3 / (c / 100.0)) ** (1 / 3)
    rng = np.random.default_rng(seed)
    pts = np.zeros((0, 3))
    for _ in range(1000 * max(n, 1)):
        if pts.shape[0] == n:
            break
        x = rng.random(3) * side
        if pts.shape[0] == 0 or np.min(((pts - x) ** 2).sum(1)) > (2 * r) ** 2:
            pts = np.vstack([pts, x])
    if pts.shape[0] < n:
        raise ValueError(f"could not place {n} disjoint spheres at c={c!r} %")
    return pts
