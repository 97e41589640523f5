"""Geometry of the Voronoi cells (Marton, Graphics Gems V, 1995): the exact sphere/cell test and the
cells' polytopes for drawing.  Used by :mod:`voronoi`; numpy and scipy only.

A real cell is the bounded convex polytope X_i = {x : n_ik . x <= w_ik for every Delaunay neighbour
k} (bisector planes of sites i and k; the sentinels of :mod:`voronoi` bound it).  The exact test
(``cell_test="exact"``) decides dist(c, X_i) <= r from the cell's centre, face projections and edge
segments; edges are the segments between circumcentres of the Delaunay tetrahedra sharing a triangle.

Invariants: the test never accepts a sphere farther than r + pad nor rejects a nearer one; any set of
segments inside X_i containing all its edges gives the same answer (flat tetrahedra and unresolved
cells use that).  Lengths in the scene's unit, relative to the structure's reference point.
Derivation: docs/algorithms/voronoi.md.
"""
from __future__ import annotations

import numpy as np

from ..geometry.kernel import dot3  # noqa: F401  (vc.dot3: the walk's and lists' fixed-order sums)

FLAT = 1e-10  # a tetrahedron with |6 volume| <= FLAT * (longest edge)^3 counts as flat
COSPHERICAL = 1e-9  # relative tolerance on the circumradius for "the same Delaunay region"


def row_expand(rows: np.ndarray, offsets: np.ndarray):
    """CSR expansion: for each item of ``rows`` its entries offsets[row]..offsets[row+1].

    Returns (item index per entry, entry index, count per item)."""
    start = offsets[rows].astype(np.int64)
    cnt = offsets[rows + 1].astype(np.int64) - start
    item = np.repeat(np.arange(rows.size), cnt)
    ent = np.arange(int(cnt.sum()), dtype=np.int64) + np.repeat(start - (np.cumsum(cnt) - cnt), cnt)
    return item, ent, cnt


def circumcentres(points: np.ndarray, simplices: np.ndarray, neighbors: np.ndarray, which: np.ndarray):
    """Circumcentres of the tetrahedra ``which`` (rows of ``simplices``); flat ones resolved from
    neighbours (module docstring), computing those on demand.

    Returns (centres (T, 3) with NaN where not computed, unresolved (T,) bool: flat tetrahedra of
    ``which`` with no usable neighbour).  A tetrahedron is flat when |det| <= FLAT (longest edge)^3; a flat
    one takes the circumcentre of a neighbour whose circumsphere passes through all four of its sites
    (propagated through chains of flat tetrahedra, 16 rounds at most), so the segments built from the
    centres stay on true Voronoi edges.  Lengths in the unit of ``points``."""
    T = len(simplices)
    cc = np.full((T, 3), np.nan)
    flat = np.zeros(T, dtype=bool)
    longest = np.zeros(T)
    done = np.zeros(T, dtype=bool)

    def compute(ids):
        ids = ids[~done[ids]]
        if ids.size == 0:
            return
        p = points[simplices[ids]]  # (k, 4, 3)
        a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
        bc, ca, ab = np.cross(b, c), np.cross(c, a), np.cross(a, b)
        det = np.einsum("ij,ij->i", a, bc)
        num = (np.einsum("ij,ij->i", a, a)[:, None] * bc + np.einsum("ij,ij->i", b, b)[:, None] * ca
               + np.einsum("ij,ij->i", c, c)[:, None] * ab)
        edges = np.stack([a, b, c, p[:, 2] - p[:, 1], p[:, 3] - p[:, 1], p[:, 3] - p[:, 2]], axis=1)
        big = np.sqrt(np.max(np.einsum("ijk,ijk->ij", edges, edges), axis=1))
        fl = np.abs(det) <= FLAT * big**3
        cc[ids] = np.where(fl[:, None], np.nan, p[:, 0] + num / np.where(fl, 1.0, 2.0 * det)[:, None])
        flat[ids], longest[ids], done[ids] = fl, big, True

    compute(np.asarray(which, dtype=np.int64))
    todo = np.flatnonzero(flat)
    for _ in range(16):  # propagate through chains of flat tetrahedra
        if todo.size == 0:
            break
        nbs = neighbors[todo].reshape(-1)
        compute(nbs[nbs >= 0])
        fixed = np.zeros(todo.size, dtype=bool)
        for f in range(4):
            nb = neighbors[todo, f]
            ok = ~fixed & (nb >= 0)
            ok[ok] = ~np.isnan(cc[nb[ok], 0])
            if not ok.any():
                continue
            cand = cc[nb[ok]]
            rad = np.sqrt(np.sum((points[simplices[nb[ok], 0]] - cand) ** 2, axis=1))
            dist = np.sqrt(np.sum((points[simplices[todo[ok]]] - cand[:, None, :]) ** 2, axis=2))
            same = np.all(np.abs(dist - rad[:, None]) <= COSPHERICAL * np.maximum(rad, longest[todo[ok]])[:, None], axis=1)
            idx = np.flatnonzero(ok)[same]
            cc[todo[idx]] = cand[same]
            fixed[idx] = True
        if not fixed.any():
            break
        todo = todo[~fixed]
    unresolved = np.zeros(T, dtype=bool)
    unresolved[todo] = True
    return cc, unresolved


def cell_edges(points: np.ndarray, simplices: np.ndarray, neighbors: np.ndarray, n_real: int, cells: np.ndarray):
    """Edge segments of the real cells ``cells``: (cell (E,), P (E, 3), Q (E, 3), fallback cells).

    ``fallback`` lists the cells touching an unresolved flat tetrahedron; their segments must come
    from :func:`hull_edges` instead (none is returned here for them)."""
    want = np.zeros(len(points), dtype=bool)
    want[cells] = True
    tets = np.flatnonzero(want[simplices].any(axis=1))
    cc, unresolved = circumcentres(points, simplices, neighbors, tets)
    t = np.repeat(tets, 4)
    f = np.tile(np.arange(4), tets.size)
    u = neighbors[t, f]
    tri = simplices[t]  # the triangle is the tetrahedron without vertex f
    verts = np.stack([tri[np.arange(t.size), (f + j) % 4] for j in (1, 2, 3)], axis=1)
    # each triangle once, from its lower-numbered tetrahedron (both tetrahedra of a triangle with a
    # wanted vertex hold that vertex, so both are in ``tets``); hull triangles (u = -1) join
    # sentinels only
    keep = u > t
    t, u, verts = t[keep], u[keep], verts[keep]
    seg = np.repeat(np.arange(t.size), 3)
    cell = verts.reshape(-1)
    ok = want[cell] & (cell < n_real)
    seg, cell = seg[ok], cell[ok]
    bad = np.unique(simplices[unresolved].reshape(-1))
    fallback = bad[(bad < n_real) & want[bad]]
    if fallback.size:
        drop = np.isin(cell, fallback)
        seg, cell = seg[~drop], cell[~drop]
    return cell, cc[t[seg]], cc[u[seg]], fallback


def hull_edges(normals: np.ndarray, offsets: np.ndarray, interior: np.ndarray):
    """Vertices and triangle edges of the polytope {x : normals . x <= offsets} (HalfspaceIntersection,
    ``interior`` strictly inside).  Returns (vertices (V, 3), triangles (F, 3), edges (E, 2))."""
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    hs = HalfspaceIntersection(np.hstack([normals, -offsets[:, None]]), interior)
    verts = hs.intersections
    hull = ConvexHull(verts)
    tri = hull.simplices
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    return verts, tri, np.unique(e, axis=0)


def exact_meets(sph, cell, centres, radii, pad, plane_off, unit, w, edge_off, edge_p, edge_q):
    """The exact criterion for pairs (sphere ``sph``, cell ``cell``): the sphere grown by ``pad``
    meets the cell (module docstring).  Planes: CSR ``plane_off`` over unit normals ``unit`` and
    offsets ``w``; edges: CSR ``edge_off`` over segments (edge_p, edge_q).

    Returns a (pairs,) bool array: the centre lies in the cell, or its foot on a face plane it violates by
    at most r + pad lies in the cell, or an edge segment comes within r + pad of it.  Invariant: each
    alternative is the distance to a point of the cell, and the nearest point is among them, so the
    answer is dist(c, X_i) <= r + pad (up to rounding).  Lengths in the scene's unit, relative to ``ref``."""
    m = sph.size
    meets = np.zeros(m, dtype=bool)
    if m == 0:
        return meets
    c, rp = centres[sph], radii[sph] + pad
    item, ent, cnt = row_expand(cell, plane_off)
    sd = dot3(unit[ent], c[item]) - w[ent]
    starts = np.cumsum(cnt) - cnt
    worst = np.maximum.reduceat(sd, starts)
    inside = worst <= pad
    weak = worst <= rp
    meets |= inside
    # faces: project the centre on each plane it violates by at most r and test the foot
    cand = (sd > pad) & (sd <= rp[item]) & weak[item] & ~inside[item]
    ci = np.flatnonzero(cand)
    if ci.size:
        foot = c[item[ci]] - sd[ci, None] * unit[ent[ci]]
        it2, ent2, cnt2 = row_expand(cell[item[ci]], plane_off)
        sd2 = dot3(unit[ent2], foot[it2]) - w[ent2]
        ok = np.maximum.reduceat(sd2, np.cumsum(cnt2) - cnt2) <= pad
        meets[item[ci[ok]]] = True
    # edges: the rest of the weakly passing pairs
    rest = np.flatnonzero(weak & ~meets)
    if rest.size:
        it3, ent3, cnt3 = row_expand(cell[rest], edge_off)
        has = cnt3 > 0
        if it3.size:
            P, Q = edge_p[ent3], edge_q[ent3]
            u = Q - P
            x = c[rest[it3]] - P
            uu = dot3(u, u)
            s = np.clip(np.divide(dot3(x, u), uu, out=np.zeros_like(uu), where=uu > 0), 0.0, 1.0)
            g = x - s[:, None] * u
            d2 = dot3(g, g)
            best = np.full(rest.size, np.inf)
            best[has] = np.minimum.reduceat(d2, (np.cumsum(cnt3) - cnt3)[has])
            meets[rest[best <= rp[rest] ** 2]] = True
    return meets & weak


def cell_geometry(acc, cells=None, box=None):
    """Polytopes of Voronoi cells clipped to a box, for drawing: a list of (vertices (V, 3), triangles
    (F, 3)) in the scene's coordinates, one per cell of ``cells`` (an index, a sequence, or None for
    all; cells are numbered like the unique sites, ``acc.site_of`` maps spheres to them).

    ``acc`` is a built :class:`voronoi.Voronoi`; ``box`` (lo, hi) defaults to the scene's bounds.
    Each polytope is the intersection of the cell's bisector half-spaces and the box's six
    (scipy.spatial.HalfspaceIntersection, the site as interior point), triangulated by its convex
    hull: a closed convex polytope containing its site.  A structure that fell back to one cell
    returns the box."""
    from .. import _optional

    _optional.scipy_spatial("the Voronoi method")
    lo, hi = (acc.scene.bounds if box is None else (np.asarray(box[0], float), np.asarray(box[1], float)))
    if acc.S == 0:
        return []
    idx = np.arange(acc.S) if cells is None else np.atleast_1d(np.asarray(cells, dtype=np.int64))
    if np.any((idx < 0) | (idx >= acc.S)):
        bad = int(idx[(idx < 0) | (idx >= acc.S)][0])
        raise ValueError(f"cell index must be in [0, {acc.S}), got {bad}")
    eye = np.eye(3)
    box_n = np.vstack([eye, -eye])
    box_w = np.concatenate([hi - acc.ref, -(lo - acc.ref)])
    out = []
    for i in idx:
        if acc.fallback:
            nrm, w, inner = box_n, box_w, (lo + hi) / 2.0 - acc.ref
        else:
            unit, w = acc.cell_planes(int(i))
            nrm, w, inner = np.vstack([unit, box_n]), np.concatenate([w, box_w]), acc.points[i]
        verts, tri, _ = hull_edges(nrm, w, inner)
        out.append((verts + acc.ref, tri))
    return out
