"""The 2D complementer plane built incrementally (numba: one swap per event, territories swept once)
against the full per-diagram sort (numpy, the reference): the same arrays, bit for bit and type for
type, and the same query answers, on seeded scenes of every kind at small n."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.worstcase.flatland import ComplementerPlane
from raycomplex_addon.core.worstcase.flatscene import flat_rays, flat_scene
from raycomplex_addon.core.worstcase.scenes2d import (cluster_scene, random_discs, random_flat_rays, random_segments,
                                                      ring_scene, row_scene)

pytestmark = pytest.mark.skipif(not runtime.available(), reason=f"numba cannot be imported: {runtime.import_error()}")


def shrunk(scene, seed):
    """The discs of ``scene`` with radii shrunk at random (still disjoint): generic events, one pair
    of breakpoints meeting at each."""
    rng = np.random.default_rng(seed)
    return flat_scene(scene.centres, scene.radii * rng.uniform(0.3, 1.0, scene.n_discs))


def mixed(seed):
    """Discs and segments together: the segments of a random segment scene beside shrunk discs far off."""
    segs = random_segments(10, seed=seed)
    discs = shrunk(random_discs(12, 10, seed=seed), seed)
    off = discs.centres + segs.bounds()[1] + 5.0
    return flat_scene(off, discs.radii, np.stack([segs.seg_a, segs.seg_b], 1))


def star():
    segs = np.array([[[0, 0], [3, 0]], [[0, 0], [0, 3]], [[0, 0], [-2, 2]], [[0, 0], [-3, -1]], [[5, 0], [5, 4]]], float)
    return flat_scene(np.array([[1.5, 1.0], [1.0, -1.0], [6.0, 2.0]]), 1.0, segs)


def assert_same_structure(scene):
    ref = ComplementerPlane(scene, backend="numpy")
    got = ComplementerPlane(scene, backend="numba")
    assert (ref.backend, got.backend) == ("numpy", "numba")
    for key, a in ref.arrays().items():
        b = got.arrays()[key]
        assert a.dtype == b.dtype and a.shape == b.shape, key
        bad = np.flatnonzero(a.ravel() != b.ravel())
        assert bad.size == 0, f"{key}: {bad.size} elements differ, first at flat index {bad[0]}"
    assert got.memory_bytes == ref.memory_bytes and got.storage()["max_list"] == ref.storage()["max_list"]
    return ref, got


SCENES = {
    "random discs": lambda: random_discs(40, 20, seed=11),
    "dense discs": lambda: random_discs(30, 45, seed=12),
    "mixed radii": lambda: shrunk(random_discs(40, 20, seed=13), 13),
    "segments": lambda: random_segments(24, seed=14),
    "discs and segments": lambda: mixed(15),
    "shared endpoints": star,
    "row of touching discs": lambda: row_scene(12),
    "ring": lambda: ring_scene(16),
    "cluster": lambda: cluster_scene(40, seed=16),
    "empty": lambda: flat_scene(),
    "one disc": lambda: flat_scene([[0.0, 0.0]], 1.0),
}


@pytest.mark.parametrize("name", sorted(SCENES))
def test_same_arrays_and_answers(name):
    scene = SCENES[name]()
    ref, got = assert_same_structure(scene)
    o, d = random_flat_rays(scene, 5000, seed=3)
    rays = flat_rays(o, d)
    for a, b in zip(ref.query(rays), got.query(rays)):
        assert np.array_equal(a, b)


@settings(max_examples=20, deadline=None)
@given(n=st.integers(1, 24), c=st.floats(1.0, 45.0), seed=st.integers(0, 10**6), shrink=st.booleans())
def test_property_random_discs(n, c, seed, shrink):
    scene = random_discs(n, c, seed=seed)
    assert_same_structure(shrunk(scene, seed) if shrink else scene)


def test_one_swap_per_event():
    """Generic radii: each event is one pair of breakpoints meeting, and the build carries the order
    across it with exactly one swap (the diagrams' first in each parallel chunk is sorted afresh)."""
    scene = shrunk(random_discs(30, 20, seed=21), 21)
    cp = ComplementerPlane(scene, backend="numba")
    chunks = min(cp.E, 64)
    assert cp.swaps == cp.E - chunks
    equal = ComplementerPlane(random_discs(30, 20, seed=21), backend="numba")  # outer tangents parallel: 2 at once
    assert equal.E - 64 < equal.swaps <= 2 * (equal.E - 64)


def test_backend_is_checked():
    with pytest.raises(ValueError, match="backend='gpu'"):
        ComplementerPlane(flat_scene(), backend="gpu")
    assert ComplementerPlane(flat_scene(), backend="numpy").swaps is None
