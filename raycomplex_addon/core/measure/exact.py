"""The exact first hit, from the exact float inputs, without trusting floating point.

Hit rule: the first sphere with t > 0 (a touch at t = 0 is not a hit, so a ray starting on a surface
and going in hits the exit point, one going out does not hit that sphere; a ray from inside hits the
exit point); a ray's ``origin_sphere`` is excluded by index; equal t between identical spheres (same
centre and radius bits): the lowest index.  Each (ray, sphere) pair is decided in integer
arithmetic: every float is m 2^e, so scaled by a common power of two the ray and the sphere become
integers and the quadratic A t^2 + 2 B t + C = 0 (A = |d|^2, B = d.(o - c), C = |o - c|^2 - r^2) has an
exact discriminant D = B^2 - A C and exact signs; the roots are then formed with ``decimal`` at
:data:`DIGITS` digits in the stable form (q = -(B + sign(B) sqrt(D)), roots q / A and C / q).

Ambiguous answers.  A pair is *fragile* when float arithmetic cannot be expected to decide it:
its line passes within TANGENCY r of tangency (|1 - l^2 / r^2| <= 2 TANGENCY + TANGENCY^2, l the line's
distance from the centre) with the tangent point ahead, or a root lies within ZERO r of the origin
(but is not exactly 0).  A fragile pair may take its flipped outcome too (a near tangency: hit at
the tangent point or miss; a near-zero root: counted or not).  A sphere is an acceptable answer when
one of its outcomes is at most (1 + TIE) times every other pair's latest outcome: so two spheres
whose t agree within TIE relative are both acceptable (a tie), and so is the sphere behind a fragile
one.  A ray is ambiguous when more than one answer is acceptable; ``reason`` says why.
"""
from __future__ import annotations

from dataclasses import dataclass
from decimal import Context, Decimal, localcontext

import numpy as np

from ..model.rays import Rays
from ..model.scene import Scene

DIGITS = 60
TANGENCY = 1e-9  # [r] distance of the line from tangency within which either answer is right
ZERO = 1e-9  # [r] distance of a root from t = 0 within which either answer is right
TIE = 1e-9  # relative difference of two spheres' t within which either is right
REASONS = {1: "tangent", 2: "tie", 4: "surface"}  # bits of Reference.reason
INF = float("inf")
_TAN = Decimal(2 * TANGENCY + TANGENCY * TANGENCY)
_ZERO = Decimal(ZERO)


@dataclass(eq=False)
class Reference:
    """Per ray: the exact first ``index`` (-1: miss) and ``t`` (float nearest the exact value; inf),
    ``acceptable`` answers (sphere -> acceptable t values; -1 -> () when a miss is acceptable),
    ``fragile`` (sphere -> True when its t is not decided: only its index is checked), ``reason``
    (bits of :data:`REASONS`), and ``pairs``, the number of pairs decided exactly."""

    index: np.ndarray
    t: np.ndarray
    acceptable: list
    fragile: list
    reason: np.ndarray
    pairs: int

    @property
    def ambiguous(self) -> np.ndarray:
        """Rays with more than one acceptable (sphere, t) answer."""
        return np.array([sum(max(len(ts), 1) for ts in a.values()) > 1 for a in self.acceptable], bool)


def candidate_pairs(scene: Scene, rays: Rays):
    """(ray, sphere) pairs that may hit or be fragile; every other pair is a sure miss.

    Float64 with a margin, justified by a forward error bound: f = fl(o - c) has a relative error
    <= u (u = 2^-53) per component, and the closest-approach parameter tc = -f.d / d.d and the line
    distance l = |f + tc d| carry at most ~20 u |f| (dot-product bounds).  A pair is dropped only if
    l > r (1 + 3 TANGENCY) + 1e-10 (|f| + r) (no intersection, not even a near tangency) or if
    tc + r (1 + 1e-12) + 1e-10 (|f| + r) < -2 ZERO r (every root lies before the origin, none near
    it; the roots lie within r / |d| of tc).  The margin 1e-10 |f| is ~10^5 times the error bound,
    so no dropped pair could be a hit, a near tangency or a near-zero root in exact arithmetic."""
    o, d, c, r = rays.origins, rays.directions, scene.centres, scene.radii
    f = o[:, None, :] - c[None, :, :]
    a = np.einsum("ij,ij->i", d, d)
    tc = -np.einsum("ijk,ik->ij", f, d) / a[:, None]
    perp = f + tc[..., None] * d[:, None, :]
    line = np.sqrt(np.einsum("ijk,ijk->ij", perp, perp))
    margin = 1e-10 * (np.sqrt(np.einsum("ijk,ijk->ij", f, f)) + r[None, :])
    keep = (line <= r * (1 + 3 * TANGENCY) + margin) & (tc + r * (1 + 1e-12) + margin >= -2 * ZERO * r)
    keep[np.arange(len(rays)), np.maximum(rays.origin_sphere, 0)] &= rays.origin_sphere < 0  # excluded by index
    return np.nonzero(keep)


def _integers(values):
    """The floats ``values`` as integers times a common 2^-k: (integers, 2^k)."""
    ratios = [float(v).as_integer_ratio() for v in values]
    den = max(q for _, q in ratios)
    return [p * (den // q) for p, q in ratios], den


def pair_outcomes(o, d, c, r, ctx: Context):
    """One pair's exact outcome and its fragile alternatives: (t or inf, [(t or inf, reason bit)])."""
    ints, den = _integers([*o, *d, *c, r])
    O, V, C, R = ints[0:3], ints[3:6], ints[6:9], ints[9]
    F = [O[k] - C[k] for k in range(3)]
    A = V[0] * V[0] + V[1] * V[1] + V[2] * V[2]
    B = V[0] * F[0] + V[1] * F[1] + V[2] * F[2]
    Cq = F[0] * F[0] + F[1] * F[1] + F[2] * F[2] - R * R
    D = B * B - A * Cq
    alts = []
    with localcontext(ctx):
        radius = Decimal(R) / den
        if abs(Decimal(D) / (Decimal(A) * R * R)) <= _TAN and B < 0:  # near tangency, tangent point ahead
            alts += [(INF, 1), (float(Decimal(-B) / A), 1)]
        if D < 0:
            return INF, alts
        q = -(Decimal(B) + (1 if B >= 0 else -1) * Decimal(D).sqrt())
        roots = sorted((q / A, Decimal(Cq) / q)) if q != 0 else [Decimal(0), Decimal(0)]
        ahead = [t for t in roots if t > 0]
        exact = float(ahead[0]) if ahead else INF
        for t0 in roots:
            if t0 != 0 and abs(t0) <= _ZERO * radius:  # near the origin: it may be counted or not
                if t0 > 0:
                    rest = [t for t in ahead if t is not t0]
                    alts.append((float(rest[0]) if rest else INF, 4))
                else:
                    alts.append((float(-t0), 4))
    return exact, alts


def reference(scene: Scene, rays: Rays) -> Reference:
    """The exact first hits of ``rays`` in ``scene`` and their acceptable answers (module docstring).

    A Python loop over the pairs :func:`candidate_pairs` keeps (the catalogue is small)."""
    m = len(rays)
    ctx = Context(prec=DIGITS)
    ri, si = candidate_pairs(scene, rays)
    index, t = np.full(m, -1, np.int64), np.full(m, INF)
    acceptable, fragile = [{-1: ()} for _ in range(m)], [{} for _ in range(m)]
    reason = np.zeros(m, np.int64)
    o, d, c, r = rays.origins.tolist(), rays.directions.tolist(), scene.centres.tolist(), scene.radii.tolist()
    starts = np.searchsorted(ri, np.arange(m + 1))
    for i in np.flatnonzero(np.diff(starts)):
        pairs, seen = [], set()
        for j in si[starts[i]:starts[i + 1]].tolist():
            key = (*c[j], r[j])
            if key in seen:  # an identical sphere of lower index answers the same, first
                continue
            seen.add(key)
            exact, alts = pair_outcomes(o[i], d[i], c[j], r[j], ctx)
            pairs.append((j, exact, alts))
        index[i], t[i], acceptable[i], fragile[i], reason[i] = _combine(pairs)
    return Reference(index, t, acceptable, fragile, reason, int(ri.size))


def _combine(pairs):
    """Exact answer and acceptable answers of one ray from its pairs' outcomes (module docstring)."""
    exact = min(((e, j) for j, e, _ in pairs), default=(INF, -1))
    best_t, best = exact if exact[0] < INF else (INF, -1)
    latest = [max([e] + [v for v, _ in alts]) for _, e, alts in pairs]
    acc, fragile, why = {}, {}, 0
    for k, (j, e, alts) in enumerate(pairs):
        bound = min(latest[:k] + latest[k + 1:], default=INF)
        for v, bit in [(e, 0)] + alts:
            if v < INF and v <= (1 + TIE) * bound:
                acc.setdefault(j, set()).add(v)
                if j != best or v != best_t:  # an answer besides the exact one: say why
                    why |= bit or (2 if v <= (1 + TIE) * best_t else
                                   _bits(pairs, lambda jj, ee: ee < v))
        if alts:
            fragile[j] = True
    if all(INF in [e] + [v for v, _ in alts] for _, e, alts in pairs):
        acc[-1] = ()
        if best >= 0:
            why |= _bits(pairs, lambda jj, ee: True)
    if best >= 0 and best not in acc:  # cannot happen: the exact outcome is always acceptable
        raise AssertionError(f"exact answer {best} not acceptable")
    return best, best_t, {j: tuple(sorted(v)) for j, v in acc.items()}, fragile, why


def _bits(pairs, where) -> int:
    """Reason bits of the fragile pairs that satisfy ``where(sphere, exact t)``."""
    out = 0
    for j, e, alts in pairs:
        if where(j, e):
            for _, bit in alts:
                out |= bit
    return out
