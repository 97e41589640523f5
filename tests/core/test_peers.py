"""The benchmark's peers case (issue 8) at tiny sizes: rows, keys, agreement, and the skip lines.

Timings are not tested (benchmarks live in scripts/); what is tested is that the case runs every
registered algorithm and every available peer on one scene and reports what the issue asks."""
import argparse
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from raycomplex_addon.core import ALGORITHMS

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT / "scripts") not in sys.path:
    sys.path.insert(0, str(ROOT / "scripts"))
from benchcases import peers  # noqa: E402

REQUIRED = {"algorithm", "rays_per_s", "build_s", "memory_bytes", "hit_rate"}
HAVE_EMBREE = importlib.util.find_spec("embreex") is not None


def namespace(**kw):
    base = dict(n=None, c=None, rays=None, seed=1, level=1, naive_rays=None, cap=None, repeat=1,
                algorithms=None, blender_python=None, scaling=False, out=None, quick=False)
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
    assert {"machine", "cpu", "cores", "numpy", "python", "embreex", "bpy"} <= set(head)
    assert {r["algorithm"] for r in rows} == set(ALGORITHMS) | {"embree", "bvhtree"}
    # one row per contestant; the naive reference once more per extra origin model (eye, surface, ...)
    others = [r for r in rows if r["algorithm"] != "naive"]
    assert len(others) == len({r["algorithm"] for r in others})
    extra = {r["origins"] for r in rows if r["origins"] != "volume" and r["algorithm"] != "naive"}
    assert sorted(r["origins"] for r in rows if r["algorithm"] == "naive") == sorted(["volume", *extra])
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
    naive = next(r for r in ran if r["algorithm"] == "naive" and r["origins"] == "volume")
    assert naive["N_I_mean"] == 300
    prov = next(r for r in rows if r["algorithm"] == "provocative")
    assert prov["origins"] == "eye" and "eye" in prov["note"]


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


@pytest.mark.skipif(peers.blender_python(namespace()) is None, reason="no bpy-wheel venv (.venv/blender): the BVH tree peer cannot run")
def test_bvhtree_row(bench_json):
    r = check_peer(bench_json[1], "bvhtree")
    assert r["threads"] == 1 and "Python loop" in r["note"] and r["bpy"]
    embree = next(x for x in bench_json[1] if x["algorithm"] == "embree")
    if not embree.get("skipped"):  # same mesh, same rays: the two peers find the same spheres
        assert abs(embree["hit_rate"] - r["hit_rate"]) < 0.01


def test_absent_peers_give_a_row_with_the_reason(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "embreex", None)  # import embreex raises ImportError
    args = namespace(algorithms="naive,grid,embree,bvhtree", blender_python=str(tmp_path / "no-python"))
    monkeypatch.delenv("RAYCOMPLEX_BLENDER_PYTHON", raising=False)
    monkeypatch.setattr(peers, "ROOT", tmp_path)  # no .venv/blender there either
    rows = peers.one_run(args, 200, 5.0, 500)
    by = {r["algorithm"]: r for r in rows}
    assert set(by) == {"naive", "grid", "embree", "bvhtree"}
    assert "embreex not importable" in by["embree"]["skipped"] and "bootstrap.sh peers" in by["embree"]["note"]
    assert "bpy-wheel python" in by["bvhtree"]["skipped"]
    for name in ("embree", "bvhtree"):
        assert REQUIRED <= set(by[name]) and by[name]["rays_per_s"] is None
    assert by["grid"]["x_embree"] is None and by["grid"]["agreement"] == 1.0


def test_naive_reference_on_a_prefix_and_bad_arguments():
    rows = peers.one_run(namespace(algorithms="naive,octree,grid", naive_rays=100, cap="grid=50"), 200, 5.0, 700)
    naive, octree, grid = rows
    assert naive["rays"] == 100 and octree["rays"] == 700 and octree["reference_rays"] == 100
    assert grid["rays"] == 50 and grid["reference_rays"] == 50 and "first 50 rays" in grid["note"]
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
