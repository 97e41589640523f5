"""The direction cube (Ohta and Maekawa 1987; Arvo and Kirk 1987): unit directions on the faces of
the cube [-1, 1]^3, each face cut into N x N cells.

Face numbering: ``face = axis + 3 * (d[axis] < 0)``, the axis being the dominant component of d
(the lowest axis among ties: on an edge or a corner of the cube the direction belongs to one face
only, and lies on that face's border, which is inside the face's closed cells).  Face coordinates
(u, v) = (d[a1], d[a2]) / |d[axis]| in [-1, 1] with (a1, a2) the other two axes in increasing order;
cell index ``iu = floor((u + 1) N / 2)`` clipped to N - 1, and ``cell = (face * N + iu) * N + iv``.
A -0.0 component is an ordinary 0 here (it only enters through +1 and a comparison).

A cell is a spherical quadrilateral.  Its bounding cone: the axis through the centre of the cell's
rectangle on the face plane, the half-angle the largest angle from that axis to the rectangle's
four corners.  The cone meets the face plane in an ellipse, a convex set, so holding the four
corners means holding the whole rectangle: the cone is a true bound, padded by ``CONE_PAD`` rad for
the rounding of the cell assignment.  All angles in radians.
"""
from __future__ import annotations

import numpy as np

CONE_PAD = 1e-9  # [rad] covers the rounding of u, v and of the cone's own axis and radius
_OTHER = np.array([[1, 2], [0, 2], [0, 1]])


def face_uv(d: np.ndarray):
    """(face, u, v) of unit directions d (m, 3): the dominant axis's face and the face coordinates."""
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    ax, ay, az = np.abs(x), np.abs(y), np.abs(z)
    is_x = (ax >= ay) & (ax >= az)  # the lowest axis among ties (argmax's rule)
    is_z = ~is_x & (az > ay)
    axis = np.where(is_x, 0, np.where(is_z, 2, 1))
    big = np.where(is_x, ax, np.where(is_z, az, ay))
    neg = np.where(is_x, x, np.where(is_z, z, y)) < 0
    u = np.where(is_x, y, x) / big  # the other axes in increasing order: (1, 2), (0, 2), (0, 1)
    v = np.where(is_z, y, z) / big
    return axis + 3 * neg, u, v


def cell_of(d: np.ndarray, N: int):
    """(cell id, face, iu, iv) of unit directions d (m, 3) on the N x N direction cube."""
    face, u, v = face_uv(d)
    iu = np.clip(np.floor((u + 1.0) * (N / 2.0)).astype(np.int64), 0, N - 1)
    iv = np.clip(np.floor((v + 1.0) * (N / 2.0)).astype(np.int64), 0, N - 1)
    return (face * N + iu) * N + iv, face, iu, iv


def rect_cones(face, u0, v0, u1, v1):
    """Bounding cones of the direction sets {face, u in [u0, u1], v in [v0, v1]}: unit axes (k, 3)
    and padded half-angles (k,) [rad] (the rectangle's centre and its farthest corner)."""
    face = np.asarray(face, np.int64)
    axis = face % 3
    sign = np.where(face >= 3, -1.0, 1.0)
    oth = _OTHER[axis]
    k = face.shape[0]
    rows = np.arange(k)

    def point(u, v):
        p = np.empty((k, 3))
        p[rows, axis] = sign
        p[rows, oth[:, 0]] = u
        p[rows, oth[:, 1]] = v
        return p / np.linalg.norm(p, axis=1)[:, None]

    a = point((u0 + u1) / 2, (v0 + v1) / 2)
    radius = np.zeros(k)
    for u in (u0, u1):
        for v in (v0, v1):
            c = point(u, v)
            radius = np.maximum(radius, np.arctan2(np.linalg.norm(np.cross(a, c), axis=1), np.einsum("ij,ij->i", a, c)))
    return a, radius + CONE_PAD


def cell_cones(face: np.ndarray, iu: np.ndarray, iv: np.ndarray, N: int):
    """Bounding cones of cells: unit axes (k, 3) and padded half-angles (k,) [rad]."""
    h = 2.0 / N
    u0, v0 = -1.0 + h * np.asarray(iu), -1.0 + h * np.asarray(iv)
    return rect_cones(face, u0, v0, u0 + h, v0 + h)


def all_cells(N: int):
    """(face, iu, iv) of all 6 N^2 cells in cell-id order."""
    cell = np.arange(6 * N * N)
    return cell // (N * N), (cell // N) % N, cell % N


def cone_meets(a: np.ndarray, delta: np.ndarray, w: np.ndarray, dist: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """The ray coherence theorem's test, conservatively: may a ray leaving a ball of radius R at the
    origin, with direction in the cone (axis a, half-angle delta), hit the ball (centre w, radius
    r) at distance dist = |w|?  ``reach`` = R + r.  Theorem: the angle between the ray and w is at
    most arcsin((R + r) / |w|); overlapping balls (|w| <= R + r) can be hit in every direction.
    Kept iff angle(a, w) <= delta + arcsin(reach / dist), compared in cosines with a margin."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(dist > reach, reach / np.where(dist > 0, dist, 1.0), 1.0)
    overlap = dist <= reach
    thr = np.arcsin(np.minimum(s, 1.0)) + delta + CONE_PAD
    cosb = np.einsum("...j,...j->...", a, w)
    return overlap | (thr >= np.pi) | (cosb >= dist * (np.cos(np.minimum(thr, np.pi)) - 1e-12))


def cone_covers(a: np.ndarray, delta: np.ndarray, w: np.ndarray, dist: np.ndarray, R: float, r: np.ndarray) -> np.ndarray:
    """Does every ray leaving the ball (0, R) with direction in the cone (a, delta) hit the ball
    (w, r)?  Sufficient condition: r > R and angle(a, w) + delta <=
    arcsin((r - R) / dist) (the ray from the centre passes within r - R of w; moving its start by at
    most R keeps it within r; dist^2 - (r - R)^2 > R^2 keeps the nearest point ahead of the start),
    or the ball (0, R) lies inside (w, r).  Then the hit is at most dist + R + r away."""
    inside = dist + R <= r
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(dist > 0, (r - R) / np.where(dist > 0, dist, 1.0), 0.0)
    ok = (r > R) & (s > 0) & (s < 1)
    thr = np.arcsin(np.clip(s, 0.0, 1.0)) - delta - CONE_PAD
    cosb = np.einsum("...j,...j->...", a, w)
    cover = ok & (thr > 0) & (cosb >= dist * (np.cos(np.maximum(thr, 0.0)) + 1e-12)) & (dist * dist - (r - R) ** 2 > R * R * 1.000001)
    return inside | cover
