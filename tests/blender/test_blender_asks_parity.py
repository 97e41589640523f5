"""Parity of issue 14's three commands under the bpy wheel and under the core venv's python.

``scripts/sweep.py -- accuracy``, ``-- stability`` and ``-- measure --extent unbounded`` run with small
sizes as Blender runs them (``bpy`` loaded first, the script run as ``__main__``, numpy 1.26) and in
the core venv (no bpy, numpy 2.x); every number that is not a timing must be the same.
"""
import json
import subprocess
import sys

import pytest

from conftest import ROOT

BPY_RUN = ("import sys, runpy, bpy; sys.argv = ['sweep.py', '--'] + sys.argv[1:]; "
           "sys.path.insert(0, {folder!r}); runpy.run_path({script!r}, run_name='__main__')")
CORE_PYTHON = ROOT / ".venv" / "core" / "bin" / "python"
SCRIPT = str(ROOT / "scripts" / "sweep.py")
TIMINGS = {"seconds", "query_s", "build_s", "rays_per_s", "float64_rays_per_s", "float32_rays_per_s", "reference_s",
           "reference_rays_per_s", "command"}

pytestmark = pytest.mark.skipif(not CORE_PYTHON.exists(), reason=f"no core venv at {CORE_PYTHON} (tools/bootstrap.sh creates it)")


def run(where, args, env, timeout=900):
    """``sweep.py -- *args`` as Blender runs it (``where`` = "bpy") or in the core venv ("core")."""
    cmd = ([sys.executable, "-c", BPY_RUN.format(script=SCRIPT, folder=str(ROOT / "scripts"))] if where == "bpy"
           else [str(CORE_PYTHON), SCRIPT, "--"])
    return subprocess.run([*cmd, *args], capture_output=True, text=True, env=env, stdin=subprocess.DEVNULL,
                          timeout=timeout)


def both(args, env):
    return run("bpy", args, env), run("core", args, env)


def results(tmp_path, args, env):
    """The results.json of ``args`` + ``--out DIR`` run both ways (each must exit 0)."""
    out = {}
    for where in ("bpy", "core"):
        p = run(where, [*args, "--out", str(tmp_path / where)], env)
        assert p.returncode == 0, where + ": " + p.stdout[-2000:] + p.stderr[-2000:]  # stability: 1 = a mismatch
        out[where] = json.loads((tmp_path / where / "results.json").read_text())
    return out["bpy"], out["core"]


def numbers(x):
    """``x`` without its timings (keys of TIMINGS; a trajectory's third column, query seconds)."""
    if isinstance(x, dict):
        return {k: (numbers([row[:2] for row in v]) if k == "trajectory" else numbers(v)) for k, v in x.items()
                if k not in TIMINGS}
    if isinstance(x, list):
        return [numbers(v) for v in x]
    return x


def test_accuracy_gives_the_same_numbers_in_blender(tmp_path, subprocess_env):
    a, b = results(tmp_path, ["accuracy", "--algorithms", "grid,provocative", "--c", "10", "--n", "2000", "--targets",
                              "0.1,0.05", "--max-rays", "20000", "--max-seconds", "900", "--knob-rays", "2000"],
                   subprocess_env)
    assert [r["time_capped"] for r in a["runs"]] == [False, False]  # no wall-time cap: the rays decide every check
    assert a["needs"][0]["rays"] and a["cell_criterion"] and a["precision"]  # the tables are there, not empty
    assert numbers(a) == numbers(b)


def test_stability_gives_the_same_rows_in_blender(tmp_path, subprocess_env):
    a, b = results(tmp_path, ["stability", "--reduced", "--algorithms", "naive,grid,octree", "--families",
                              "tangent,translated_1e6"], subprocess_env)
    assert len(a["rows"]) >= 2 * 3 * 2 and {r["family"] for r in a["rows"]} == {"tangent", "translated_1e6"}
    assert numbers(a["rows"]) == numbers(b["rows"]) and numbers(a["families"]) == numbers(b["families"])


def test_measure_unbounded_gives_the_same_record_in_blender(subprocess_env):
    for alg in ("grid", "provocative", "naive"):
        blender, core = both(["measure", "--algorithm", alg, "--c", "20", "--rays", "300", "--extent", "unbounded",
                              "--seed", "5", "--format", "json"], subprocess_env)
        assert blender.returncode == 0 and core.returncode == 0, blender.stderr + core.stderr
        a, b = (json.loads(p.stdout.strip().splitlines()[-1]) for p in (blender, core))
        assert a["extent"] == "unbounded" and a["rays"] == 300 and a["horizon_misses"] == 0
        assert numbers(a) == numbers(b), alg
    blender, core = both(["measure", "--algorithm", "voronoi", "--c", "20", "--rays", "5", "--extent", "unbounded"],
                         subprocess_env)
    assert blender.returncode == core.returncode == 2 and "needs a finite scene" in blender.stderr
