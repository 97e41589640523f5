"""``scripts/sweep.py -- run`` and ``-- paper`` as a user runs them."""
import importlib.util
import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = str(ROOT / "scripts" / "sweep.py")
HAVE_MPL = importlib.util.find_spec("matplotlib") is not None

SPEC = textwrap.dedent("""\
    [sweep]
    seed = 2
    [scene]
    c = [2.0, 20.0]
    n = [200, 400]
    [rays]
    count = 500
    [[algorithm]]
    name = "grid"
    """)


def run(*args, timeout=300):
    return subprocess.run([sys.executable, SCRIPT, "--", *args], capture_output=True, text=True, timeout=timeout)


def test_run_writes_every_output(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    p = run("run", str(spec), "--out", str(tmp_path / "out"), "--workers", "1")
    assert p.returncode == 0, p.stderr
    out = tmp_path / "out"
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 4 and all(r["algorithm"] == "grid" and r["rays"] == 500 for r in rows)
    assert (out / "results.csv").read_text().splitlines()[0].startswith("algorithm,c,n,rays")
    assert "| grid |" in (out / "report.md").read_text()
    assert "cells" in p.stderr and "left" in p.stderr  # the progress bar
    if HAVE_MPL:
        assert (out / "plots" / "n_i_vs_n.png").stat().st_size > 1000


def test_run_rejects_a_bad_spec_with_one_line_naming_key_and_line(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.replace('name = "grid"', 'name = "grid"\n[algorithm.options]\ncell_test = "loose"'))
    p = run("run", str(spec), "--out", str(tmp_path / "out"))
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1
    assert f"{spec}:11: algorithm[0].options.cell_test: must be one of exact, weak" in lines[0]


def test_ctrl_c_keeps_finished_cells_and_a_rerun_resumes(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.replace("n = [200, 400]", "n = [200, 400, 800, 1600, 3200, 6400]")
                    .replace("count = 500", "count = 15000"))
    out = tmp_path / "out"
    # Ctrl-C reaches the run as at a terminal: a shell's background job (`... &` without job control)
    # starts its children with SIGINT ignored, and Python then installs no KeyboardInterrupt handler
    proc = subprocess.Popen([sys.executable, SCRIPT, "--", "run", str(spec), "--out", str(out), "--workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while time.time() < deadline and len(list((out / "cells").glob("*.json"))) < 1:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    kept = len(list((out / "cells").glob("*.json")))
    assert proc.returncode == 130, err
    assert 1 <= kept < 12 and "interrupted" in err and "resume" in err
    assert len(json.loads((out / "results.json").read_text())) == kept
    assert not list(out.rglob("*.tmp"))
    p = run("run", str(spec), "--out", str(out), "--workers", "1", timeout=600)
    assert p.returncode == 0 and f"resuming: {kept} of 12 cells" in p.stderr
    assert len(json.loads((out / "results.json").read_text())) == 12


def test_paper_subset_has_the_stable_row_keys(tmp_path):
    p = run("paper", "--out", str(tmp_path), "--tables", "3", "--c", "10,2", "--n", "20000", "--rays", "3000", "--quiet")
    assert p.returncode == 0, p.stderr
    every = json.loads((tmp_path / "results.json").read_text())
    rows = [r for r in every if r["protocol"] == "default"]  # the other protocols' rows: test_paper_protocol.py
    assert len(rows) == 2
    for r in rows:
        assert {"table", "algorithm", "c", "n", "rays", "N_I_mean", "N_I_ci95", "memory_mb", "paper_N_I",
                "paper_M_MB", "options"} <= set(r)
        assert r["table"] == 3 and r["algorithm"] == "grid" and r["rays"] == 3000 and r["n"] == 20000
        assert r["options"]["resolution"] == "pow2" and r["options"]["cell_test"] == "weak"
    by_c = {r["c"]: r for r in rows}
    assert by_c[10.0]["paper_N_I"] == 56.5 and by_c[10.0]["paper_M_MB"] == 1.7
    assert by_c[2.0]["paper_N_I"] is None and by_c[2.0]["paper_M_MB"] is None  # held out of the paper's copy
    assert "56.5" in p.stdout and "Table 3" in p.stdout
    assert "## Table 3" in (tmp_path / "report.md").read_text()
    from raycomplex_addon.core.sweep.paper import side_by_side
    assert "Table 3: grid (resolution=pow2" in side_by_side(rows)
    bare = side_by_side([{**r, "set_options": {}} for r in rows])  # no options set: no "()" (Table 5 printed one)
    assert "Table 3: grid, origins volume" in bare and "()" not in bare


def test_paper_rejects_bad_arguments():
    for args, message in ((("--tables", "7"), "tables are 3, 4, 5 and 6"), (("--c", "120"), "(0, 100)"),
                          (("--rays", "0"), "argument --rays: must be an integer >= 1"), (("--target-ci", "2"), "(0, 1)")):
        p = run("paper", "--out", "/nonexistent/never", *args)
        assert p.returncode == 2 and message in p.stderr, p.stderr
