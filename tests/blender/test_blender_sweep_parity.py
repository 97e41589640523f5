"""Parity of ``scripts/sweep.py -- run SPEC`` under the bpy wheel and under the core venv's python.

The Blender run loads ``bpy`` first and then runs the script as ``__main__`` (what
``blender -b -P scripts/sweep.py -- run ...`` does), on the bpy wheel's numpy (1.26); the reference
is the core venv (no bpy, numpy 2.x).  Same spec and seed: the same counts and rates.
"""
import json
import subprocess
import sys
import textwrap

import pytest

from conftest import ROOT

SPEC = textwrap.dedent("""\
    [sweep]
    name = "parity"
    seed = 11
    [scene]
    c = [5.0, 40.0]
    n = 300
    [rays]
    origins = "volume"
    count = 800
    [[algorithm]]
    name = "grid"
    [algorithm.options]
    cell_test = ["weak", "exact"]
    [[algorithm]]
    name = "naive"
    """)

# like ``python scripts/sweep.py``, the script's folder goes first on sys.path (for its ``_cli``)
BPY_RUN = ("import sys, runpy, bpy; sys.argv = ['sweep.py', '--'] + sys.argv[1:]; "
           "sys.path.insert(0, {folder!r}); runpy.run_path({script!r}, run_name='__main__')")

CORE_PYTHON = ROOT / ".venv" / "core" / "bin" / "python"
KEYS = ("cell", "algorithm", "c", "n", "rays", "N_I_mean", "N_I_ci95", "hit_rate", "steps_mean", "memory_bytes", "spheres")


def rows(out):
    return sorted(([r[k] for k in KEYS] for r in json.loads((out / "results.json").read_text())), key=str)


@pytest.mark.skipif(not CORE_PYTHON.exists(), reason=f"no core venv at {CORE_PYTHON} (tools/bootstrap.sh creates it)")
def test_bpy_and_core_runs_of_a_small_spec_agree(tmp_path, subprocess_env):
    spec = tmp_path / "parity.toml"
    spec.write_text(SPEC)
    script = str(ROOT / "scripts" / "sweep.py")
    args = ["run", str(spec), "--workers", "1", "--quiet", "--out"]
    code = BPY_RUN.format(script=script, folder=str(ROOT / "scripts"))
    blender = subprocess.run([sys.executable, "-c", code, *args, str(tmp_path / "bpy")], capture_output=True,
                             text=True, env=subprocess_env, stdin=subprocess.DEVNULL, timeout=600)
    assert blender.returncode == 0, blender.stdout + blender.stderr
    core = subprocess.run([str(CORE_PYTHON), script, "--", *args, str(tmp_path / "core")], capture_output=True,
                          text=True, env=subprocess_env, stdin=subprocess.DEVNULL, timeout=600)
    assert core.returncode == 0, core.stdout + core.stderr
    a, b = rows(tmp_path / "bpy"), rows(tmp_path / "core")
    assert len(a) == 6 and a == b
    bpy_row = json.loads((tmp_path / "bpy" / "results.json").read_text())[0]
    assert bpy_row["provenance"]["environment"]["bpy"], "the Blender run did not record bpy's version"
    assert json.loads((tmp_path / "core" / "results.json").read_text())[0]["provenance"]["environment"]["bpy"] is None
