"""The 3D complementer plane counted (section 4.7): event circles and projection diagrams against
hand-derived values; the per-diagram storage against a direct count."""
import math

import numpy as np
import pytest

from raycomplex_addon.core.worstcase.complementer3d import (arrangement_faces, count_3d, diagram_storage, event_circles,
                                                            random_disjoint_spheres, sampled_faces)


def triangle(D):
    a = 2 * np.pi * np.arange(3) / 3
    return np.stack([D / math.sqrt(3) * np.cos(a), D / math.sqrt(3) * np.sin(a), np.zeros(3)], 1)


@pytest.mark.parametrize("centres, radii, faces", [
    # 2 spheres, radii 1 and 2: 4 coaxial circles u.d = +-sqrt(1 - (k/5)^2), k = 3, 1 -> 5 bands
    (np.array([[0, 0, 0], [5, 0, 0.0]]), [1.0, 2.0], 5),
    # equal radii: the inner tangency degenerates to the poles d = +-u (no cut): 2 circles, 3 faces
    (np.array([[0, 0, 0], [5, 0, 0.0]]), 1.0, 3),
    # 3 collinear spheres, distinct radii: 12 distinct coaxial circles -> 13 bands
    (np.array([[0, 0, 0], [0, 0, 5.0], [0, 0, 11.0]]), [1.0, 1.5, 2.2], 13),
    # equilateral triangle, side 10, r = 1: 6 caps of angular radius asin(0.2) = 11.5 deg around axes
    # 60 deg apart, pairwise disjoint -> 6 caps + the rest = 7
    (triangle(10.0), 1.0, 7),
    # side 3: asin(2/3) = 41.8 deg, neighbours (60 deg apart) overlap, those 120 deg apart do not:
    # a ring of 6 caps -> 6 lenses + 6 cap remnants + north + south = 14 (V = 12, E = 24, F = 24 - 12 + 2)
    (triangle(3.0), 1.0, 14),
])
def test_diagram_count_matches_hand_derived_values(centres, radii, faces):
    axes, h = event_circles(centres, radii)
    res = arrangement_faces(axes, h)
    assert res["faces"] == faces
    assert sampled_faces(axes, h, 100000) <= faces


def test_circle_counts_and_overlap_rejected():
    axes, h = event_circles(random_disjoint_spheres(5, 5.0, seed=1), [1.0, 1.2, 0.8, 1.1, 0.9])
    assert axes.shape[0] == 4 * 10  # distinct radii: 4 circles per pair
    with pytest.raises(ValueError, match="spheres 0 and 1 overlap"):
        event_circles([[0, 0, 0], [1, 0, 0]], 1.0)


def test_euler_count_agrees_with_sampling_on_random_spheres():
    """Sampling finds a subset of the faces (small ones can be missed): it never exceeds the Euler count
    and finds most of them."""
    for seed in (1, 2):
        axes, h = event_circles(random_disjoint_spheres(5, 5.0, seed=seed), 1.0)
        exact = arrangement_faces(axes, h)["faces"]
        sampled = sampled_faces(axes, h, 400000, seed)
        assert 0.7 * exact <= sampled <= exact


def test_diagram_storage_direct_count():
    """Two spheres seen along z, their projections overlapping along the base line (world y for
    d = z): disc 0 covers [-1, 1], disc 1 covers [0, 2], the projected circles meet at y = 0.5.
    Slabs [-1, 0], [0, .5], [.5, 1], [1, 2]; in the middle two the chords are nested (3 + 1 entries)."""
    c = np.array([[0, 0, 0], [0, 1.0, 5.0]])
    res = diagram_storage(c, 1.0, [0, 0, 1.0])
    assert res["slabs"] == 4
    assert res["curves"] == 2 + 4 + 4 + 2
    assert res["territories"] == 3 + 5 + 5 + 3
    assert res["list_entries"] == 1 + 4 + 4 + 1
    assert res["storage_items"] == 4 + 12 + 16 + 10


def test_count_grows_like_n4_for_diagrams():
    rows = [count_3d(random_disjoint_spheres(n, 5.0, seed=n), 1.0, directions=3, samples=0) for n in (4, 8, 12)]
    b = np.polyfit(np.log([4, 8, 12]), np.log([r["faces"] for r in rows]), 1)[0]
    assert 3.0 < b < 4.5  # O(n^4) (the paper), a little less at small n
