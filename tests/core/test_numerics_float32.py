"""float32 answers (issue 11, "Wrong answers"): every algorithm in float32 returns the float32 brute
force's sphere (and t bits), on seeded batches of 10^5 rays and on hypothesis scenes; ray
classification's sort key cannot go negative when its rounding margin exceeds its lb quantum
(float32, and float64 with tiny radii)."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from agreement import brute_force
from raycomplex_addon.core import build, poisson_scene, random_rays
from raycomplex_addon.core.algorithms.ray_classification import KEY_MAX, _box_lb

# (algorithm, options, origin model): every algorithm with its main option sets; the origin model
# is one the algorithm answers (provocative and ray coherence: rays from their eye / origin objects)
OPTION_SETS = [
    ("grid", {}, "volume"),
    ("grid", {"cell_test": "weak", "mailbox": False}, "volume"),
    ("grid", {"resolution": "proportional", "k": 2.0}, "volume"),
    ("octree", {}, "volume"),
    ("octree", {"cell_test": "weak", "mailbox": True}, "volume"),
    ("voronoi", {}, "volume"),
    ("voronoi", {"cell_test": "weak", "mailbox": False}, "volume"),
    ("ray_classification", {}, "volume"),
    ("ray_classification", {"M": 1, "horizon": 1.0}, "volume"),
    ("ray_classification", {"M": 5, "horizon": 0.3}, "volume"),
    ("ray_coherence", {}, "surface"),
    ("ray_coherence", {}, "eye"),
    ("provocative", {}, "eye"),
]
IDS = [f"{a}-{'-'.join(f'{k}={v}' for k, v in o.items()) or 'default'}-{m}" for a, o, m in OPTION_SETS]


def _same(scene, rays, algorithm, options, dtype="float32", ref=None):
    got = build(algorithm, scene, dtype=dtype, **options).intersect(rays)
    ref = brute_force(scene, rays, dtype) if ref is None else ref
    bad = np.flatnonzero(got.index != ref.index)
    assert bad.size == 0, (f"{algorithm} {options} {dtype}: {bad.size} of {len(rays)} rays disagree with naive; "
                           f"first ray {bad[0]}: got sphere {got.index[bad[0]]} t={got.t[bad[0]]!r}, "
                           f"naive sphere {ref.index[bad[0]]} t={ref.t[bad[0]]!r}")
    assert np.array_equal(got.t, ref.t), f"{algorithm} {options}: same spheres, different t bits"


@pytest.fixture(scope="module")
def c5_scene():
    return poisson_scene(n=1500, c=5.0, seed=11)


@pytest.fixture(scope="module")
def c5_refs(c5_scene):
    """4 x 10^4 seeded rays per origin model and their float32 brute-force answers (computed once;
    the bugs this guards against hit 0.3 to 2 % of rays)."""
    out = {}
    for model in ("volume", "surface", "eye"):
        rays = random_rays(c5_scene, 40_000, model, seed=12)
        out[model] = rays, brute_force(c5_scene, rays, "float32")
    return out


@pytest.mark.parametrize("algorithm, options, model", OPTION_SETS, ids=IDS)
def test_float32_matches_the_float32_brute_force_on_4e4_rays(c5_scene, c5_refs, algorithm, options, model):
    rays, ref = c5_refs[model]
    _same(c5_scene, rays, algorithm, options, ref=ref)


def test_ray_classification_keys_never_wrap():
    """The case of the report: in float32 the margin tol = 64 eps (1 + scale) is several lb quanta
    q = H / 65000; the key must stay in 0 .. KEY_MAX and each list sorted by lb."""
    scene = poisson_scene(n=1500, c=5.0, seed=11)
    acc = build("ray_classification", scene, dtype="float32")
    assert acc.tol > acc.q  # the regime of the bug
    acc.intersect(random_rays(scene, 3000, "volume", seed=1))
    rows = np.flatnonzero(acc.row >= 0)[:20]
    for oc in rows:
        blo, bhi = acc._cell_boxes(np.array([oc]))
        off = acc.offsets[acc.row[oc]]
        for dc in range(acc.D):
            sph = acc.pool[off[dc]:off[dc + 1]].astype(np.intp)
            if sph.size < 2:
                continue
            key, lb = _box_lb(acc.cx[sph], acc.cy[sph], acc.cz[sph], scene.radii[sph], blo, bhi, acc.tol, acc.q)
            assert key.min() >= 0 and key.max() <= KEY_MAX
            assert np.all(np.diff(lb) >= 0), "a list is not sorted by its lower bound"


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_tiny_radii_ray_classification(dtype):
    """r = 1e-12: the margin is thousands of lb quanta even in float64 (the second report)."""
    scene = poisson_scene(n=1500, c=5.0, r=1e-12, seed=3)
    rays = random_rays(scene, 100_000, "volume", seed=4)
    _same(scene, rays, "ray_classification", {}, dtype)


@settings(max_examples=12, deadline=None)
@given(n=st.integers(1, 400), c=st.floats(0.5, 40.0), seed=st.integers(0, 10**6),
       r=st.sampled_from([1e-12, 1e-3, 1.0, 1e4]), shift=st.sampled_from([0.0, 100.0, -3e3]),
       pick=st.integers(0, len(OPTION_SETS) - 1))
def test_float32_matches_the_float32_brute_force_on_hypothesis_scenes(n, c, seed, r, shift, pick):
    scene = poisson_scene(n=n, c=c, r=r, seed=seed, origin=(shift * r, 0.0, -shift * r))
    algorithm, options, model = OPTION_SETS[pick]
    for alg, opt, mod in ((algorithm, options, model), ("ray_classification", {}, "volume")):
        _same(scene, random_rays(scene, 400, mod, seed=seed), alg, opt)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_near_ties_that_float32_rounds_to_ties(dtype):
    """Two spheres along the ray 1e-7 apart: exact distances differ, float32 rounds both centres to
    one value and the tie goes to the lower index (sphere 0, the farther one).  Stop rules based on
    exact distances (provocative's suffix minimum) must leave room for the kernel's rounding."""
    from raycomplex_addon.core import make_rays, user_scene
    scene = user_scene([[11 + 1e-7, 0, 0], [11.0, 0, 0], [30, 30, 30], [-20, 5, 0]], 1.0)
    rays = make_rays(np.zeros((3, 3)), [[1.0, 0, 0], [1.0, 1e-9, 0], [1.0, 0, 1e-8]])
    ref = brute_force(scene, rays, dtype)
    for algorithm, options in [(a, o) for a, o, m in OPTION_SETS if m == "volume"] + [
            ("provocative", {"eye": (0, 0, 0), "first_chunk": 1}), ("ray_coherence", {"eye": (0, 0, 0)})]:
        got = build(algorithm, scene, dtype=dtype, **options).intersect(rays)
        assert np.array_equal(got.index, ref.index) and np.array_equal(got.t, ref.t), (algorithm, options, got.index, ref.index)
