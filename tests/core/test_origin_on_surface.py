"""The t > 0 rule (issue 11): a touch at a ray's origin (t = 0) is not a hit.  A ray that starts on a
sphere's surface and excludes no sphere (origin_sphere = -1) hits that sphere's exit point going
inwards (or a nearer sphere), and does not hit it going outwards or tangentially; within 1 ulp
inside it is an inside ray (exit point), within 1 ulp outside an outside ray.  Every algorithm
answers such rays like the brute force."""
import numpy as np
import pytest

from agreement import brute_force
from raycomplex_addon.core import build, make_rays, poisson_scene, user_scene
from raycomplex_addon.core.geometry.kernel import candidate_pairs, pair_hits

DTYPES = [np.float64, np.float32]


def _one(o, d, c=(0.0, 0.0, 0.0), r=1.0, dtype=np.float64):
    return float(pair_hits(np.array([o], float), np.array([d], float), np.array([c], float), np.array([r]), dtype)[0])


@pytest.mark.parametrize("dtype", DTYPES)
def test_kernel_on_the_surface_exactly(dtype):
    c, r = (3.0, -2.0, 5.0), 2.0
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            o = np.array(c) + r * n  # exactly on the surface
            assert _one(o, -n, c, r, dtype) == 2 * r  # inwards: the exit point, not t = 0
            assert _one(o, n, c, r, dtype) == np.inf  # outwards: a touch at the origin only
            tangent = np.roll(n, 1)
            assert _one(o, tangent, c, r, dtype) == np.inf  # tangent at the origin
            assert _one(o, -n + 0.5 * tangent, c, r, dtype) > 0  # inwards, obliquely: a chord


@pytest.mark.parametrize("dtype", DTYPES)
def test_kernel_one_ulp_inside_and_outside(dtype):
    r = 1.0
    x_in = np.nextafter(np.asarray(1.0, dtype), np.asarray(0.0, dtype))
    x_out = np.nextafter(np.asarray(1.0, dtype), np.asarray(2.0, dtype))
    ulp = float(x_out) - 1.0
    t = _one((float(x_in), 0, 0), (-1.0, 0, 0), r=r, dtype=dtype)
    assert t == pytest.approx(2.0, abs=4 * ulp)  # inside going in: the exit on the far side
    t = _one((float(x_in), 0, 0), (1.0, 0, 0), r=r, dtype=dtype)
    assert 0 < t <= 4 * ulp  # inside going out: the exit right ahead
    t = _one((float(x_out), 0, 0), (-1.0, 0, 0), r=r, dtype=dtype)
    assert 0 < t <= 4 * ulp  # outside going in: the entry right ahead
    assert _one((float(x_out), 0, 0), (1.0, 0, 0), r=r, dtype=dtype) == np.inf  # outside going out
    # tangent-ish from 1 ulp outside: a miss or a graze, never t <= 0
    t = _one((float(x_out), 0, 0), (0, 1.0, 0), r=r, dtype=dtype)
    assert t == np.inf or t > 0


def test_no_hit_is_ever_at_t_zero_or_below():
    rng = np.random.default_rng(3)
    c = rng.normal(size=(4000, 3))
    r = rng.uniform(0.1, 2.0, 4000)
    nrm = rng.normal(size=(4000, 3))
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    o = c + r[:, None] * nrm  # on the surface up to rounding
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    for dtype in DTYPES:
        t = pair_hits(o, d, c, r, dtype)
        assert np.all(t[np.isfinite(t)] > 0)
        inward = np.einsum("ij,ij->i", d, nrm) < -1e-3
        assert np.all(np.isfinite(t[inward]))  # a clearly inward ray from the surface hits the sphere
        # the conservative prefilter keeps every pair the kernel calls a hit
        ri, si = candidate_pairs(o, d, c, r, dtype)
        kept = np.zeros((4000, 4000), bool)
        kept[ri, si] = True
        assert np.all(kept[np.arange(4000), np.arange(4000)][np.isfinite(t)])


# -- every algorithm against the brute force ---------------------------------------------------------

def _lattice():
    """3^3 unit spheres at spacing 3 (integer centres: the axis points c +- e_k are exact)."""
    g = np.arange(3) * 3.0
    return user_scene(np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3), 1.0)


def _surface_rays(scene, seed=0, per_point=6):
    """Rays from points on sphere surfaces, excluding no sphere: the six axis points of each sphere
    exactly, and the same points 1 ulp inwards and outwards; directions inwards (along -n and
    random), outwards, and tangent."""
    rng = np.random.default_rng(seed)
    o, d = [], []
    for i in range(scene.n):
        c, r = scene.centres[i], scene.radii[i]
        for axis in range(3):
            for sign in (1.0, -1.0):
                n = np.zeros(3)
                n[axis] = sign
                p = c + r * n
                dirs = [-n, n, np.roll(n, 1), np.roll(n, 2), -n + 0.3 * rng.normal(size=3), n + 0.3 * rng.normal(size=3)]
                for q in (p, np.nextafter(p, c), np.nextafter(p, p + n)):
                    o += [q] * len(dirs)
                    d += dirs
    return make_rays(np.array(o), np.array(d))


def _check_against_naive(scene, rays, algorithm, **options):
    for dtype in ("float64", "float32"):
        ref = brute_force(scene, rays, dtype)
        got = build(algorithm, scene, dtype=dtype, **options).intersect(rays)
        bad = np.flatnonzero(got.index != ref.index)
        assert bad.size == 0, (f"{algorithm} {dtype}: {bad.size} of {len(rays)} surface rays disagree; first: "
                               f"o={rays.origins[bad[0]].tolist()} d={rays.directions[bad[0]].tolist()} got "
                               f"{got.index[bad[0]]} t={got.t[bad[0]]!r}, naive {ref.index[bad[0]]} t={ref.t[bad[0]]!r}")
        assert np.array_equal(got.t, ref.t)
        assert np.all(ref.t[ref.index >= 0] > 0), "a hit at t <= 0"


def test_naive_answers_surface_rays_by_the_t_positive_rule():
    scene = _lattice()
    rays = _surface_rays(scene)
    for dtype in ("float64", "float32"):
        ref = brute_force(scene, rays, dtype)
        assert np.all(ref.t[ref.index >= 0] > 0)
        # exact axis points going straight in: the ray's own sphere's far side at t = 2 r
        per_point, per_sphere = 3 * 6, 6 * 3 * 6  # (exact, in, out) x 6 directions; 6 axis points
        exact_in = np.arange(0, len(rays), per_point)  # the first direction (-n) of each exact point
        owner = exact_in // per_sphere
        assert np.array_equal(ref.index[exact_in], owner) and np.all(ref.t[exact_in] == 2.0)


@pytest.mark.parametrize("algorithm, options", [
    ("grid", {}), ("grid", {"cell_test": "weak", "mailbox": False}), ("octree", {}),
    ("octree", {"cell_test": "weak", "mailbox": True}), ("voronoi", {}), ("voronoi", {"cell_test": "weak", "mailbox": False}),
    ("ray_classification", {}), ("ray_classification", {"M": 1, "horizon": 0.5}), ("naive", {"chunk": 5}),
])
def test_every_algorithm_agrees_on_surface_origins(algorithm, options):
    for scene in (_lattice(), poisson_scene(n=40, c=20.0, seed=2)):
        _check_against_naive(scene, _surface_rays(scene, seed=1), algorithm, **options)


@pytest.mark.parametrize("algorithm", ["provocative", "ray_coherence"])
def test_eye_algorithms_with_the_eye_on_a_surface(algorithm):
    """Provocative and ray coherence answer rays from their eye: put the eye exactly on a sphere's
    surface (and 1 ulp in and out), rays in every direction plus along the normal and tangents."""
    scene = _lattice()
    rng = np.random.default_rng(5)
    c = scene.centres[13]
    for eye in (c + [1.0, 0, 0], np.nextafter(c + [1.0, 0, 0], c), np.nextafter(c + [1.0, 0, 0], c + 2.0)):
        d = np.concatenate([rng.normal(size=(3000, 3)), [[-1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]]])
        rays = make_rays(np.broadcast_to(eye, d.shape), d)
        _check_against_naive(scene, rays, algorithm, eye=tuple(eye))
