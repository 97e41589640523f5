"""Flatland (section 4.7, first part): disjoint discs and segments in the plane, 2D rays, the 2D
ray-object kernel and the brute force every 2D structure is checked against.

``FlatScene`` holds discs (radius > 0) then segments (a != b): object i < n_discs is disc i, index
n_discs + j segment j.  Rays: origins and directions (m, 2), directions normalised; lengths in the
scene unit.  :func:`object_hits` gives the hit distance (the smallest root t >= 0, the 3D kernel's
semantics; disc roots in the stable form of Haines et al. 2019) and soft line depths (near, far).

Invariants: objects are convex with disjoint interiors (section 4.6), touching allowed up to
``TOUCH_RTOL`` of the scene scale, else a ValueError naming the pair; every structure evaluates
:func:`object_hits` on the scene's own arrays, so its answers are bit-identical to
:func:`brute_force` (smallest t, then lowest index); soft depths are monotone along a territory's
list and ``far < 0`` implies a miss.  Details: docs/algorithms/complementer_plane.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import as_finite_array, scaled_directions

TOUCH_RTOL = 1e-12


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


@dataclass(frozen=True, eq=False)
class FlatScene:
    """Discs then segments in the plane; ``kind`` (N,) 0 = disc, 1 = segment; ``P`` (N, 2) centre or
    endpoint a; ``E`` (N, 2) b - a for segments (0 for discs); ``R`` (N,) radius (0 for segments)."""

    centres: np.ndarray
    radii: np.ndarray
    seg_a: np.ndarray
    seg_b: np.ndarray
    kind: np.ndarray
    P: np.ndarray
    E: np.ndarray
    R: np.ndarray
    model: dict

    @property
    def n(self) -> int:
        return int(self.kind.size)

    @property
    def n_discs(self) -> int:
        return int(self.radii.size)

    @property
    def scale(self) -> float:
        """Largest coordinate magnitude plus largest radius [scene unit]: the rounding scale."""
        pts = np.concatenate([self.centres, self.seg_a, self.seg_b]).reshape(-1, 2)
        return float(np.max(np.abs(pts), initial=0.0) + np.max(self.radii, initial=0.0)) or 1.0

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Box holding every object whole."""
        lo = np.concatenate([self.centres - self.radii[:, None], self.seg_a, self.seg_b]).min(axis=0)
        hi = np.concatenate([self.centres + self.radii[:, None], self.seg_a, self.seg_b]).max(axis=0)
        return lo, hi


def flat_scene(centres=None, radii=None, segments=None, *, model: dict | None = None, validate: bool = True) -> FlatScene:
    """A validated flatland scene: discs (centres (k, 2), radii (k,) or a scalar) and segments
    ((s, 2, 2) endpoints).  Raises ValueError for non-finite data, radius <= 0, a zero-length segment
    or two objects whose interiors overlap (see the module docstring)."""
    c = as_finite_array(np.zeros((0, 2)) if centres is None else centres, "centres").reshape(-1, 2)
    r = as_finite_array(np.zeros(0) if radii is None else radii, "radii")
    r = np.broadcast_to(r, (c.shape[0],)).astype(float).copy() if r.ndim == 0 else r.reshape(-1)
    if r.shape[0] != c.shape[0]:
        raise ValueError(f"radii must have one value per centre: {c.shape[0]} centres, {r.shape[0]} radii")
    if np.any(r <= 0):
        i = int(np.argmax(r <= 0))
        raise ValueError(f"radii must be > 0, got radii[{i}]={r[i]!r}")
    s = as_finite_array(np.zeros((0, 2, 2)) if segments is None else segments, "segments").reshape(-1, 2, 2)
    a, b = s[:, 0].copy(), s[:, 1].copy()
    zero = np.all(a == b, axis=1)
    if zero.any():
        i = int(np.argmax(zero))
        raise ValueError(f"segments must have distinct endpoints, got segments[{i}]={s[i].tolist()!r}")
    kind = np.concatenate([np.zeros(c.shape[0], np.int8), np.ones(a.shape[0], np.int8)])
    P = np.ascontiguousarray(np.concatenate([c, a]) + 0.0)
    E = np.ascontiguousarray(np.concatenate([np.zeros_like(c), b - a]) + 0.0)
    R = np.concatenate([r, np.zeros(a.shape[0])])
    scene = FlatScene(c, r, a, b, kind, P, E, R, dict(model or {"kind": "user"}))
    if validate:
        check_disjoint(scene)
    return scene


def check_disjoint(scene: FlatScene, chunk: int = 512) -> None:
    """ValueError if two objects' interiors overlap (beyond ``TOUCH_RTOL`` * scale).

    Checks disc-disc (|c_i - c_j| >= r_i + r_j), disc-segment (distance from the centre to the segment
    >= r) and segment-segment pairs (no proper crossing, no collinear overlap), in chunks of ``chunk``
    rows so the pairwise arrays stay bounded.  The message names the pair and the violated distance;
    touching within the slack is allowed.  Lengths in the scene unit."""
    slack = TOUCH_RTOL * scene.scale
    c, r, a, b = scene.centres, scene.radii, scene.seg_a, scene.seg_b
    nd = c.shape[0]
    for s in range(0, nd, chunk):  # disc-disc: |ci - cj| >= ri + rj
        dist = np.sqrt(((c[s:s + chunk, None, :] - c[None, :, :]) ** 2).sum(-1))
        bad = dist < r[s:s + chunk, None] + r[None, :] - slack
        bad &= np.arange(s, min(s + chunk, nd))[:, None] < np.arange(nd)[None, :]
        if bad.any():
            i, j = np.argwhere(bad)[0]
            i += s
            raise ValueError(f"discs {i} and {j} overlap (centre distance {dist[i - s, j]:.6g} < r{i} + r{j} = "
                             f"{r[i] + r[j]:.6g}); the complementer plane needs objects with disjoint interiors")
    if a.shape[0] and nd:  # disc-segment: distance from the centre to the segment >= r
        e = b - a
        for s in range(0, nd, chunk):
            w = c[s:s + chunk, None, :] - a[None]
            lam = np.clip((w * e[None]).sum(-1) / (e * e).sum(-1)[None], 0.0, 1.0)
            dist = np.sqrt(((w - lam[..., None] * e[None]) ** 2).sum(-1))
            bad = dist < r[s:s + chunk, None] - slack
            if bad.any():
                i, j = np.argwhere(bad)[0]
                raise ValueError(f"segment {j} (object {nd + j}) crosses disc {i + s}'s interior (distance "
                                 f"{dist[i, j]:.6g} < r = {r[i + s]:.6g}); objects must have disjoint interiors")
    ns = a.shape[0]
    for s in range(0, ns, chunk):  # segment-segment: no proper crossing, no collinear overlap
        A, B = a[s:s + chunk, None, :], b[s:s + chunk, None, :]
        C, D = a[None], b[None]
        e1, e2 = B - A, D - C
        o1 = _cross(*(e1[..., k] for k in (0, 1)), *((C - A)[..., k] for k in (0, 1)))
        o2 = _cross(*(e1[..., k] for k in (0, 1)), *((D - A)[..., k] for k in (0, 1)))
        o3 = _cross(*(e2[..., k] for k in (0, 1)), *((A - C)[..., k] for k in (0, 1)))
        o4 = _cross(*(e2[..., k] for k in (0, 1)), *((B - C)[..., k] for k in (0, 1)))
        tol = slack * scene.scale
        proper = (o1 * o2 < -tol * tol) & (o3 * o4 < -tol * tol)
        coll = (np.abs(o1) <= tol) & (np.abs(o2) <= tol)
        # collinear: overlap length of the parameter ranges of C, D along A->B
        L2 = (e1 * e1).sum(-1)
        u1 = ((C - A) * e1).sum(-1) / L2
        u2 = ((D - A) * e1).sum(-1) / L2
        overlap = np.minimum(np.maximum(u1, u2), 1.0) - np.maximum(np.minimum(u1, u2), 0.0)
        bad = proper | (coll & (overlap * np.sqrt(L2) > slack))
        bad &= np.arange(s, min(s + chunk, ns))[:, None] < np.arange(ns)[None, :]
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(f"segments {i + s} and {j} (objects {nd + i + s} and {nd + j}) "
                             f"{'cross' if proper[i, j] else 'overlap collinearly'}; objects must have disjoint interiors")


@dataclass(frozen=True, eq=False)
class FlatRays:
    """m rays in the plane: ``origins`` (m, 2), unit ``directions`` (m, 2)."""

    origins: np.ndarray
    directions: np.ndarray

    def __len__(self) -> int:
        return int(self.origins.shape[0])


def flat_rays(origins, directions) -> FlatRays:
    """Validated 2D rays: finite, non-zero directions normalised, -0.0 made +0.0."""
    o = as_finite_array(origins, "origins").reshape(-1, 2)
    d = as_finite_array(directions, "directions").reshape(-1, 2)
    if o.shape[0] == 1 and d.shape[0] > 1:
        o = np.broadcast_to(o, d.shape)
    if o.shape[0] != d.shape[0]:
        raise ValueError(f"origins and directions must have the same number of rays, got {o.shape[0]} and {d.shape[0]}")
    d = scaled_directions(d)
    d = d / np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])[:, None]
    return FlatRays(np.ascontiguousarray(o + 0.0), np.ascontiguousarray(d + 0.0))


def object_hits(scene: FlatScene, o: np.ndarray, d: np.ndarray, ids: np.ndarray):
    """Aligned pairs (ray i: o[i], d[i]; object ids[i]) -> (t, near, far): the hit distance (inf for a
    miss) and the soft line depths (see the module docstring).  Element-wise, so the bits of a pair
    do not depend on the batch it is evaluated in."""
    ids = np.asarray(ids, dtype=np.int64)
    t = np.full(ids.shape, np.inf)
    near = np.empty(ids.shape)
    far = np.empty(ids.shape)
    kind = scene.kind[ids]
    disc = kind == 0
    for sel, fn in ((disc, _disc), (~disc, _segment)):
        if sel.all():
            t, near, far = fn(scene, o, d, ids)
            return t, near, far
        if sel.any():
            t[sel], near[sel], far[sel] = fn(scene, o[sel], d[sel], ids[sel])
    return t, near, far


def _disc(scene, o, d, ids):
    c, r = scene.P[ids], scene.R[ids]
    fx, fy = o[:, 0] - c[:, 0], o[:, 1] - c[:, 1]
    dx, dy = d[:, 0], d[:, 1]
    b = -(fx * dx + fy * dy)
    lx, ly = fx + b * dx, fy + b * dy
    rr = r * r
    disc = rr - (lx * lx + ly * ly)
    sq = np.sqrt(np.maximum(disc, 0.0))
    q = np.where(b >= 0, b + sq, b - sq)
    cterm = (fx * fx + fy * fy) - rr
    safe = q != 0
    other = np.divide(cterm, q, out=np.zeros_like(q), where=safe)
    lo, hi = np.minimum(q, other), np.maximum(q, other)
    meets = disc >= 0
    t = np.where(lo >= 0, lo, hi)
    t = np.where(meets & (t >= 0), t, np.inf)
    return t, np.where(meets, lo, b), np.where(meets, hi, b)


def _segment(scene, o, d, ids):
    a, e = scene.P[ids], scene.E[ids]
    wx, wy = a[:, 0] - o[:, 0], a[:, 1] - o[:, 1]
    dx, dy = d[:, 0], d[:, 1]
    ex, ey = e[:, 0], e[:, 1]
    den = _cross(dx, dy, ex, ey)
    par = den == 0
    safe_den = np.where(par, 1.0, den)
    tl = _cross(wx, wy, ex, ey) / safe_den
    s = _cross(wx, wy, dx, dy) / safe_den
    hit = ~par & (s >= 0) & (s <= 1) & (tl >= 0)
    t = np.where(hit, tl, np.inf)
    near, far = tl.copy(), tl.copy()
    if par.any():  # parallel: collinear (cross exactly 0) hits its nearest point ahead
        ta = wx * dx + wy * dy
        tb = (wx + ex) * dx + (wy + ey) * dy
        coll = par & (_cross(wx, wy, dx, dy) == 0)
        lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
        near = np.where(par, lo, near)
        far = np.where(par, hi, far)
        t = np.where(coll & (hi >= 0), np.maximum(lo, 0.0), t)
    return t, near, far


def brute_force(scene: FlatScene, rays: FlatRays, chunk: int = 1 << 20):
    """First hit of every ray by testing every object: (t (m,), index (m,), -1 for a miss)."""
    m, n = len(rays), scene.n
    best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
    if n == 0 or m == 0:
        return best_t, best_i
    step = max(1, chunk // n)
    for s in range(0, m, step):
        rows = np.arange(s, min(s + step, m))
        ri = np.repeat(rows, n)
        oi = np.tile(np.arange(n), rows.size)
        t, _, _ = object_hits(scene, rays.origins[ri], rays.directions[ri], oi)
        t = t.reshape(rows.size, n)
        j = np.argmin(t, axis=1)  # first minimum: the lowest index among equal t
        tj = t[np.arange(rows.size), j]
        best_t[rows] = tj
        best_i[rows] = np.where(np.isfinite(tj), j, -1)
    return best_t, best_i
