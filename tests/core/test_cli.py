"""The headless scripts as a user runs them: ``python scripts/X.py -- args``."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from raycomplex_addon.core.measure.loop import RECORD_KEYS

ROOT = Path(__file__).resolve().parents[2]


def run(script, *args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--", *args], capture_output=True, text=True, timeout=300)


def test_measure_json_is_one_object_with_the_stable_keys():
    p = run("sweep.py", "measure", "--algorithm", "naive", "--c", "10", "--n", "500", "--rays", "400", "--seed", "3", "--format", "json")
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout)
    assert set(RECORD_KEYS) <= set(rec)
    assert rec["algorithm"] == "naive" and rec["n"] == 500 and rec["rays"] == 400 and rec["seed"] == 3
    assert rec["origins"] == "volume" and rec["N_I_mean"] == 500 and rec["options"]["chunk"] == 1024
    assert rec["c"] == pytest.approx(10) and 0 < rec["hit_rate"] < 1


def test_measure_is_deterministic_and_paired_across_algorithms():
    args = ("--c", "50", "--n", "2000", "--rays", "500", "--seed", "4", "--origins", "eye", "--free-eye", "--format", "json")
    a = json.loads(run("sweep.py", "measure", "--algorithm", "provocative", *args).stdout)
    b = json.loads(run("sweep.py", "measure", "--algorithm", "provocative", *args).stdout)
    nv = json.loads(run("sweep.py", "measure", "--algorithm", "naive", *args).stdout)
    assert a["N_I_mean"] == b["N_I_mean"] and a["hit_rate"] == nv["hit_rate"] > 0.9
    assert a["free_eye"] is True and a["N_I_mean"] < 2000 and a["N_I_ci95"] > 0


def test_algorithm_options_become_flags_and_are_recorded():
    p = run("sweep.py", "measure", "--algorithm", "naive", "--c", "5", "--n", "100", "--rays", "10", "--chunk", "7",
            "--dtype", "float32", "--format", "json")
    rec = json.loads(p.stdout)
    assert rec["options"]["chunk"] == 7 and rec["options"]["dtype"] == "float32"


@pytest.mark.parametrize("args, message", [
    (("measure", "--algorithm", "naive", "--c", "150", "--n", "10", "--rays", "5"), "c must be in (0, 100)"),
    (("measure", "--algorithm", "naive", "--c", "5", "--n", "-4", "--rays", "5"), "argument --n: must be an integer >= 0 (out of range), got '-4'"),
    (("measure", "--algorithm", "naive", "--c", "5", "--n", "10", "--rays", "5", "--radius", "-1"), "argument --radius: must be a finite number > 0"),
    (("measure", "--algorithm", "nope", "--c", "5", "--n", "10", "--rays", "5"), "invalid choice: 'nope'"),
    (("measure", "--algorithm", "naive", "--c", "5", "--n", "10"), "required: --rays"),
    (("measure", "--algorithm", "naive", "--c", "five", "--n", "10", "--rays", "5"), "invalid float value: 'five'"),
    (("measure", "--algorithm", "naive", "--c", "5", "--n", "10", "--rays", "5", "--origins", "sky"), "invalid choice: 'sky'"),
    (("measure", "--algorithm", "provocative", "--c", "5", "--n", "10", "--rays", "5", "--origins", "volume"), "answers rays from its eye"),
    (("frobnicate",), "unknown command 'frobnicate'"),
])
def test_bad_arguments_exit_non_zero_with_one_line(args, message):
    p = run("sweep.py", *args)
    assert p.returncode != 0
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], p.stderr


def test_demo_prints_the_comparison_table():
    p = run("sweep.py", "demo", "--n", "2000", "--rays", "2000", "--c", "10,50")
    assert p.returncode == 0, p.stderr
    body = p.stdout
    assert body.count("provocative") >= 2 and body.count("naive") >= 2 and "theory N_I" in body


def test_bench_lists_its_cases_and_rejects_unknown_ones():
    p = run("bench.py", "--list")
    assert p.returncode == 0 and "naive" in p.stdout and "provocative-theory" in p.stdout
    p = run("bench.py", "no-such-case")
    assert p.returncode != 0 and "unknown case" in p.stderr


@pytest.mark.parametrize("script", ["sweep.py", "bench.py", "theory.py"])
def test_scripts_run_without_their_folder_on_sys_path(script, tmp_path):
    """``blender -b -P scripts/X.py`` runs the file without putting scripts/ on sys.path (runpy.run_path
    does the same), from any working directory."""
    code = (f"import runpy, sys; sys.argv = [{script!r}, '--', '--help']; "
            f"runpy.run_path({str(ROOT / 'scripts' / script)!r}, run_name='__main__')")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120,
                       env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
    assert p.returncode == 0, p.stderr
    assert "usage" in (p.stdout + p.stderr).lower() or "commands" in p.stdout.lower()


def test_occupancy_is_also_spelt_out():
    """--occupancy is the spelling that works under Blender (whose Cycles add-on claims --c)."""
    a = json.loads(run("sweep.py", "measure", "--algorithm", "naive", "--occupancy", "10", "--n", "300", "--rays", "50", "--format", "json").stdout)
    b = json.loads(run("sweep.py", "measure", "--algorithm", "naive", "--c", "10", "--n", "300", "--rays", "50", "--format", "json").stdout)
    assert a["c"] == b["c"] == pytest.approx(10) and a["hit_rate"] == b["hit_rate"]
