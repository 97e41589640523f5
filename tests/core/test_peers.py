"""The benchmark's peers case (issues 8 and 13) at tiny sizes: rows, keys, agreement, the skip lines,
and the embree-spheres peer (Embree's own spheres through its C API) on hand-made rays.

Timings are not tested (benchmarks live in scripts/); what is tested is that the case runs every
registered algorithm on every backend it declares and every available peer on one scene and
reports what the issues ask."""
import argparse
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from raycomplex_addon.core import ALGORITHMS, build, random_rays
from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.model.spec import SceneSpec, make_scene

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT / "scripts") not in sys.path:
    sys.path.insert(0, str(ROOT / "scripts"))
from benchcases import peers  # noqa: E402

REQUIRED = {"algorithm", "rays_per_s", "build_s", "memory_bytes", "hit_rate"}
HAVE_EMBREE = importlib.util.find_spec("embreex") is not None
HAVE_NUMBA = runtime.available()
needs_embree_spheres = pytest.mark.skipif(not (HAVE_EMBREE and HAVE_NUMBA),
                                          reason="embreex or numba is not installed here (bash tools/bootstrap.sh peers)")


def namespace(**kw):
    base = dict(n=None, c=None, rays=None, seed=1, level=1, naive_rays=None, cap=None, repeat=1,
                algorithms=None, backends=None, embree_packet=1, blender_python=None, scaling=False, out=None,
                quick=False)
    return argparse.Namespace(**{**base, **kw})


@pytest.fixture(scope="module")
def bench_json():
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench.py"), "--", "peers", "--n", "300", "--c", "10",
                        "--rays", "3000", "--format", "json"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    lines = [json.loads(line) for line in p.stdout.splitlines() if line.strip()]
    return lines[0]["header"], lines[1:]


def test_json_has_the_header_and_one_row_per_contestant(bench_json):
    head, rows = bench_json
    assert {"machine", "cpu", "cores", "numpy", "python", "numba", "embreex", "bpy"} <= set(head)
    assert {r["algorithm"] for r in rows} == set(ALGORITHMS) | {"embree", "embree-spheres", "bvhtree"}
    # one row per algorithm and declared backend, one per peer; the naive reference (numpy) once more
    # per extra origin model (eye, surface, ...)
    volume_naive = [r for r in rows if not (r["algorithm"] == "naive" and r["origins"] != "volume")]
    assert len(volume_naive) == len({(r["algorithm"], r["backend"]) for r in volume_naive})
    for name, cls in ALGORITHMS.items():
        assert {r["backend"] for r in volume_naive if r["algorithm"] == name} == set(cls.BACKENDS), name
    extra = {r["origins"] for r in rows if r["origins"] != "volume" and r["algorithm"] != "naive"}
    assert sorted(r["origins"] for r in rows if r["algorithm"] == "naive" and r["backend"] == "numpy") \
        == sorted(["volume", *extra])
    for r in rows:
        assert REQUIRED <= set(r) and r["case"] == "peers" and r["n"] == 300 and r["c"] == 10


def test_project_algorithms_agree_with_the_exact_first_hit(bench_json):
    _, rows = bench_json
    ran = [r for r in rows if r["algorithm"] in ALGORITHMS and not r.get("skipped")]
    assert {"naive", "grid"} <= {r["algorithm"] for r in ran}
    for r in ran:
        assert r["agreement"] == 1.0 and r["hit_rate_diff"] == 0.0, r["algorithm"]
        assert r["rays_per_s"] > 0 and r["build_s"] >= 0 and r["memory_bytes"] >= 0 and 0 < r["hit_rate"] < 1
        assert r["N_I_mean"] > 0
    naive = next(r for r in ran if r["algorithm"] == "naive" and r["origins"] == "volume" and r["backend"] == "numpy")
    assert naive["N_I_mean"] == 300
    for r in ran:  # tests/s is N_I x rays/s
        assert r["tests_per_s"] == pytest.approx(r["N_I_mean"] * r["rays_per_s"])
    grids = {r["backend"]: r for r in ran if r["algorithm"] == "grid"}
    assert grids["numpy"]["kernel_bytes"] == 0
    if "numba" in grids:  # the compiled grid keeps its kernel layout beside the structure, reported apart
        assert grids["numba"]["kernel_bytes"] > 0 and grids["numba"]["memory_bytes"] == grids["numpy"]["memory_bytes"]
    prov = next(r for r in rows if r["algorithm"] == "provocative")
    assert prov["origins"] == "eye" and "eye" in prov["note"]


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba cannot be imported: no compiled backend")
def test_compiled_rows_and_the_naive_yardstick(bench_json):
    _, rows = bench_json
    compiled = [r for r in rows if r.get("backend") == "numba"]
    assert {r["algorithm"] for r in compiled} == {n for n, c in ALGORITHMS.items() if "numba" in c.BACKENDS}
    naive = next(r for r in compiled if r["algorithm"] == "naive")
    # the compiled naive kernel answers the reference's rays, exactly, and is the yardstick of tests/s
    assert naive["rays"] == 3000 and naive["agreement"] == 1.0 and naive["x_naive_tests"] == pytest.approx(1.0)
    assert naive["first_call_s"] > 0  # warmed (compiled or loaded) before the timed query
    for r in rows:
        if r.get("tests_per_s"):
            assert r["x_naive_tests"] == pytest.approx(r["tests_per_s"] / naive["tests_per_s"])
        else:
            assert r["x_naive_tests"] is None


def check_peer(rows, name):
    r = next(r for r in rows if r["algorithm"] == name)
    assert not r.get("skipped"), r.get("note")
    assert r["level"] == 1 and r["triangles"] == 300 * 80 and r["rays"] == 3000
    assert r["N_I_mean"] is None and r["rays_per_s"] > 0 and r["memory_bytes"] > 0
    # the inscribed mesh lies inside the spheres: it loses a few hits, it gains none
    assert 0.9 < r["agreement"] < 1.0 and -0.1 < r["hit_rate_diff"] <= 0.001
    assert r[f"x_{name}"] == pytest.approx(1.0)
    return r


@pytest.mark.skipif(not HAVE_EMBREE, reason="embreex is not installed here (bash tools/bootstrap.sh peers installs it)")
def test_embree_row(bench_json):
    r = check_peer(bench_json[1], "embree")
    assert r["threads"] >= 1 and "level 1" in r["note"]
    grid = next(x for x in bench_json[1] if x["algorithm"] == "grid")
    assert grid["x_embree"] == pytest.approx(grid["rays_per_s"] / r["rays_per_s"])


@needs_embree_spheres
def test_embree_spheres_row(bench_json):
    rows = bench_json[1]
    r = next(r for r in rows if r["algorithm"] == "embree-spheres")
    assert not r.get("skipped"), r.get("note")
    assert r["rays"] == 3000 and r["N_I_mean"] is None and r["rays_per_s"] > 0 and r["memory_bytes"] >= 0
    assert r["embree"].startswith("4.") and r["packet"] == 1 and "SPHERE_POINT" in r["note"]
    # exact spheres in float32: the exact first hits (unlike the inscribed mesh), t to float32 rounding
    assert r["agreement"] >= 0.999 and abs(r["hit_rate_diff"]) <= 0.001
    assert r["t_rel_err_p99"] < 1e-4 and r["t_abs_err_max"] < 1e-3
    assert r["x_embree_spheres"] == pytest.approx(1.0)
    grid = next(x for x in rows if x["algorithm"] == "grid" and x["backend"] == "numpy")
    assert grid["x_embree_spheres"] == pytest.approx(grid["rays_per_s"] / r["rays_per_s"])
    embree = next(x for x in rows if x["algorithm"] == "embree")
    if not embree.get("skipped"):
        assert r["agreement"] > embree["agreement"]


@pytest.fixture(scope="module")
def spheres_module():
    pytest.importorskip("embreex", reason="embreex is not installed here (bash tools/bootstrap.sh peers installs it)")
    if not HAVE_NUMBA:
        pytest.skip("numba cannot be imported")
    import peers_embree_spheres

    return peers_embree_spheres


def test_embree_spheres_on_hand_made_rays(spheres_module):
    # sphere 0 at z = 5 (r = 1), sphere 1 at z = 10 (r = 2)
    centres = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 10.0]])
    radii = np.array([1.0, 2.0])
    o = np.array([[0, 0, 0], [0, 0, 5], [0, 1.5, 0], [0, 3, 0], [0, 0, 20]], float)
    d = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, -1]], float)
    with spheres_module.EmbreeSpheres(centres, radii) as es:
        for packet in (1, 16):
            t, index = es.intersect(o, d, packet=packet)
            # front hit; from inside: the way out; past sphere 0 onto sphere 1; a miss; from the far side
            assert index.tolist() == [0, 0, 1, -1, 1]
            np.testing.assert_allclose(t[[0, 1, 2, 4]], [4.0, 1.0, 10 - np.sqrt(4 - 1.5 ** 2), 8.0], rtol=1e-6)
            assert t[3] == np.inf and t.dtype == np.float32
        with pytest.raises(ValueError, match="packet"):
            es.intersect(o, d, packet=8)
    with pytest.raises(ValueError, match="closed"):  # not a call into a released scene
        es.intersect(o, d)


def test_embree_spheres_match_the_brute_force_and_packets_match_single_rays(spheres_module):
    scene = make_scene(SceneSpec(kind="poisson", n=400, c=10, seed=3))
    rays = random_rays(scene, spheres_module.CHUNK + 37, "volume", seed=3)  # two chunks, a short last packet
    exact = build("naive", scene, backend="numpy").intersect(rays)
    with spheres_module.EmbreeSpheres(scene.centres, scene.radii) as es:
        t1, i1 = es.intersect(rays.origins, rays.directions, packet=1)
        t16, i16 = es.intersect(rays.origins, rays.directions, packet=16)
        t2, i2 = es.intersect(rays.origins, rays.directions, packet=1, workers=1)
    np.testing.assert_array_equal(i1, i16)
    np.testing.assert_array_equal(i1, i2)  # the thread count changes nothing
    np.testing.assert_array_equal(t1, t2)
    assert np.mean(i1 == exact.index) >= 0.999 and 0.2 < np.mean(i1 >= 0) < 1
    same = (i1 == exact.index) & (i1 >= 0)
    np.testing.assert_allclose(t1[same], exact.t[same], rtol=1e-5, atol=1e-4)  # float32 rounding of positions ~ 1e-5
    np.testing.assert_allclose(t16[same], exact.t[same], rtol=1e-5, atol=1e-4)  # float32 rounding of positions ~ 1e-5


def test_embree_spheres_without_spheres(spheres_module):
    with spheres_module.EmbreeSpheres(np.zeros((0, 3)), np.zeros(0)) as es:
        t, index = es.intersect(np.zeros((3, 3)), np.tile([0.0, 0.0, 1.0], (3, 1)))
    assert index.tolist() == [-1, -1, -1] and np.all(t == np.inf)


@pytest.mark.skipif(peers.blender_python(namespace()) is None, reason="no bpy-wheel venv (.venv/blender): the BVH tree peer cannot run")
def test_bvhtree_row(bench_json):
    r = check_peer(bench_json[1], "bvhtree")
    assert r["threads"] == 1 and "Python loop" in r["note"] and r["bpy"]
    embree = next(x for x in bench_json[1] if x["algorithm"] == "embree")
    if not embree.get("skipped"):  # same mesh, same rays: the two peers find the same spheres
        assert abs(embree["hit_rate"] - r["hit_rate"]) < 0.01


def test_absent_peers_give_a_row_with_the_reason(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "embreex", None)  # import embreex raises ImportError
    args = namespace(algorithms="naive,grid,embree,embree-spheres,bvhtree", blender_python=str(tmp_path / "no-python"))
    monkeypatch.delenv("RAYCOMPLEX_BLENDER_PYTHON", raising=False)
    monkeypatch.setattr(peers, "ROOT", tmp_path)  # no .venv/blender there either
    rows = peers.one_run(args, 200, 5.0, 500)
    by = {r["algorithm"]: r for r in rows}
    assert set(by) == {"naive", "grid", "embree", "embree-spheres", "bvhtree"}
    for name in ("embree", "embree-spheres"):
        assert "embreex not importable" in by[name]["skipped"] and "bootstrap.sh peers" in by[name]["note"]
    assert "bpy-wheel python" in by["bvhtree"]["skipped"]
    for name in ("embree", "embree-spheres", "bvhtree"):
        assert REQUIRED <= set(by[name]) and by[name]["rays_per_s"] is None
    grid = [r for r in rows if r["algorithm"] == "grid"]
    assert grid and all(r["x_embree"] is None and r["x_embree_spheres"] is None and r["agreement"] == 1.0 for r in grid)


def test_naive_reference_on_a_prefix_and_bad_arguments():
    rows = peers.one_run(namespace(algorithms="octree,naive,grid", backends="numpy", naive_rays=100, cap="grid=50"),
                         200, 5.0, 700)
    naive, octree, grid = rows  # naive first, whatever the order asked
    assert [r["backend"] for r in rows] == ["numpy"] * 3
    assert naive["rays"] == 100 and octree["rays"] == 700 and octree["reference_rays"] == 100
    assert grid["rays"] == 50 and grid["reference_rays"] == 50 and "first 50 rays" in grid["note"]
    if HAVE_NUMBA:  # a cap on one backend only; the compiled naive kernel is the yardstick even when not listed
        rows = peers.one_run(namespace(algorithms="grid", naive_rays=100, cap="grid:numpy=50"), 200, 5.0, 300)
        by = {r["backend"]: r for r in rows}
        assert set(by) == set(ALGORITHMS["grid"].BACKENDS)
        assert by["numpy"]["rays"] == 50 and all(r["rays"] == 300 for b, r in by.items() if b != "numpy")
        assert by["numpy"]["x_naive_tests"] > 0
    with pytest.raises(ValueError, match="--backends"):
        peers.one_run(namespace(backends="fortran"), 100, 5.0, 10)
    with pytest.raises(ValueError, match="--cap"):
        peers.one_run(namespace(cap="grid=many"), 100, 5.0, 10)
    with pytest.raises(ValueError, match="no-such"):
        peers.one_run(namespace(algorithms="grid,no-such"), 100, 5.0, 10)
    with pytest.raises(ValueError, match="level"):
        peers.one_run(namespace(level=-1), 100, 5.0, 10)
    with pytest.raises(ValueError, match="rays"):
        peers.one_run(namespace(algorithms="grid"), 100, 5.0, 0)


def test_scaling_writes_the_plots(tmp_path):
    pytest.importorskip("matplotlib", reason="matplotlib is not in this venv (the bpy wheel's has none): no plots")
    rows = peers.peers(namespace(scaling=True, quick=True, rays=300, algorithms="naive,grid", out=str(tmp_path)))
    assert sorted({r["n"] for r in rows}) == [1000, 10000]
    for key in ("build_s", "memory_bytes", "rays_per_s"):
        png = tmp_path / f"peers_{key}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len((tmp_path / "peers_scaling.jsonl").read_text().splitlines()) == len(rows)
