"""The 2D complementer plane's diagrams built incrementally (section 4.7, Figures 6 to 8), compiled.

:func:`token_orders` carries the sorted order of the breakpoints from one direction interval to the
next (a kinetic sorted list): at each event the tokens that meet swap, so re-sorting the previous
order by insertion at the new interval's direction costs O(B + swaps), one swap for a simple event,
instead of a full sort.  :func:`territory_lists` sweeps each diagram's territories left to right,
keeping the objects covering the current one in front-to-back order (an object enters at its first
breakpoint and leaves at its second), and writes each territory's list: O(B + entries) a diagram.

Both reproduce :meth:`..worstcase.flatland.ComplementerPlane._diagrams` bit for bit: the same
breakpoint values and depth keys, operation for operation, from the same direction cosines (passed
in, not recomputed), and the same total orders: tokens by (value, index) as a stable argsort, list
entries by (key, object) as ``np.lexsort`` (NaN last).  Diagrams are split into ``starts`` chunks run
in parallel (``runtime.parallel_for`` over the chunks, one at a time); each chunk's first order is
sorted from scratch, so the result does not depend on the split or the threads.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(inline="always", cache=True)
def _value(X, rho, p0, p1, j):
    return p0 * X[j, 0] + p1 * X[j, 1] + rho[j]  # (p0 x + p1 y) + rho, the NumPy code's order


@njit(inline="always", cache=True)
def _before(ka, oa, kb, ob):
    """(ka, oa) sorts strictly before (kb, ob): by key (NaN last, as np.lexsort), then by object."""
    if ka < kb:
        return True
    if ka > kb:
        return False
    if ka == kb:
        return oa < ob
    an, bn = np.isnan(ka), np.isnan(kb)
    if an and bn:
        return oa < ob
    return bn


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def token_orders(lo, hi, X, rho, p0, p1, obj_tok, starts, tokens_out, totals_out, swaps_out):
    """Per diagram k (direction p = (p0[k], p1[k])): the tokens sorted by value (ties: lower index),
    into ``tokens_out[k]``; ``totals_out[k]`` its list entries (sum over objects of the territories
    between their two breakpoints); ``swaps_out[c]`` the swaps chunk c made after its first diagram;
    chunks c = lo .. hi - 1 of ``starts``."""
    B = X.shape[0]
    for c in range(lo, hi):
        order = np.empty(B, np.int64)
        for j in range(B):  # np.arange by a loop: its generic code cost 0.24 CPU-s of compile
            order[j] = j
        V = np.empty(B)
        rank = np.empty(B, np.int64)
        swaps = 0
        for k in range(starts[c], starts[c + 1]):
            for j in range(B):
                V[j] = _value(X, rho, p0[k], p1[k], j)
            moved = 0
            for i in range(1, B):  # insertion sort of the previous order: one swap per crossing
                x = order[i]
                vx = V[x]
                j = i - 1
                while j >= 0 and (V[order[j]] > vx or (V[order[j]] == vx and order[j] > x)):
                    order[j + 1] = order[j]
                    j -= 1
                    moved += 1
                order[j + 1] = x
            if k > starts[c]:
                swaps += moved
            total = 0
            for i in range(B):
                tokens_out[k, i] = order[i]
                rank[order[i]] = i
            for ob in range(obj_tok.shape[0]):
                total += abs(rank[obj_tok[ob, 0]] - rank[obj_tok[ob, 1]])
            totals_out[k] = total
        swaps_out[c] = swaps


@njit(nogil=True, cache=True, error_model="numpy", no_cfunc_wrapper=True)
def territory_lists(lo, hi, X, rho, p0, p1, d0, d1, tokens, obj_tok, tok_ptr, tok_obj, kind, P, Ev, starts, base,
                    offsets_out, entries_out):
    """Per diagram k: territory t (between sorted breakpoints t - 1 and t) lists the objects whose
    two breakpoints enclose it, by depth key along d = (d0[k], d1[k]): c.d for a disc, for a segment
    the depth of its point projecting to the territory's middle; written from ``entries_out[base[k]]``,
    with ``offsets_out[k]`` the cumulative counts over territories 0..B (the NumPy layout); chunks
    c = lo .. hi - 1 of ``starts``."""
    B, N = X.shape[0], obj_tok.shape[0]
    for c in range(lo, hi):
        SV = np.empty(B)
        rank = np.empty(B, np.int64)
        act = np.empty(N, np.int64)
        key = np.empty(N)
        for k in range(starts[c], starts[c + 1]):
            pk0, pk1, dk0, dk1 = p0[k], p1[k], d0[k], d1[k]
            for i in range(B):
                tok = tokens[k, i]
                SV[i] = _value(X, rho, pk0, pk1, tok)
                rank[tok] = i
            L, pos, segs = 0, base[k], 0
            offsets_out[k, 0] = 0
            offsets_out[k, 1] = 0  # territory 0, left of every breakpoint: empty
            for t in range(1, B + 1):
                tok = tokens[k, t - 1]  # the breakpoint left of territory t: objects enter or leave
                for a in range(tok_ptr[tok], tok_ptr[tok + 1]):
                    ob = tok_obj[a]
                    other = obj_tok[ob, 1] if obj_tok[ob, 0] == tok else obj_tok[ob, 0]
                    if rank[other] > t - 1:  # its first breakpoint: it covers t .. rank[other]
                        act[L] = ob
                        key[L] = P[ob, 0] * dk0 + P[ob, 1] * dk1
                        L += 1
                        segs += kind[ob] == 1
                    else:  # its second: it covered up to t - 1
                        w = 0
                        while act[w] != ob:
                            w += 1
                        segs -= kind[act[w]] == 1
                        for z in range(w, L - 1):
                            act[z], key[z] = act[z + 1], key[z + 1]
                        L -= 1
                if segs > 0 and t < B:  # segment depths depend on the territory's middle line
                    sm = 0.5 * (SV[t - 1] + SV[t])
                    for z in range(L):
                        ob = act[z]
                        if kind[ob] == 1:
                            ep = Ev[ob, 0] * pk0 + Ev[ob, 1] * pk1
                            lam = (sm - (P[ob, 0] * pk0 + P[ob, 1] * pk1)) / ep
                            key[z] = (P[ob, 0] * dk0 + P[ob, 1] * dk1) + lam * (Ev[ob, 0] * dk0 + Ev[ob, 1] * dk1)
                for i in range(1, L):  # insertion sort: only the newcomer moves (or rounding's swaps)
                    ob, kk = act[i], key[i]
                    j = i - 1
                    while j >= 0 and _before(kk, ob, key[j], act[j]):
                        act[j + 1], key[j + 1] = act[j], key[j]
                        j -= 1
                    act[j + 1], key[j + 1] = ob, kk
                for z in range(L):
                    entries_out[pos + z] = act[z]
                pos += L
                offsets_out[k, t + 1] = offsets_out[k, t] + L
