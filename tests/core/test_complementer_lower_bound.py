"""Section 4.1 made tangible: outcomes and the decision depth of the 2D complementer plane; the
complexity report's command line."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from raycomplex_addon.core.worstcase.lower_bound import lower_bound_table, outcomes_and_depth
from raycomplex_addon.core.worstcase.report import fit_exponent, largest_n_within
from raycomplex_addon.core.worstcase.scenes2d import ring_scene

ROOT = Path(__file__).resolve().parents[2]


def test_outcomes_and_depth_respect_the_lower_bound():
    rows = lower_bound_table((2, 4, 8, 16), rays=4000)
    for r in rows:
        assert r["outcomes"] <= r["possible"] == r["n"] + 1
        assert r["outcomes"] >= 0.75 * r["possible"]  # random rays reach most outcomes
        assert r["depth_max"] >= math.ceil(r["log2_outcomes"])  # no binary decision tree does better
    assert rows[-1]["depth_mean"] < 4 * rows[0]["depth_mean"]  # n x 8: logarithmic, not linear


def test_ring_reaches_every_outcome():
    r = outcomes_and_depth(ring_scene(12), rays=20000)
    assert r["outcomes"] == 13


def test_fit_and_extrapolation():
    n = np.array([8, 16, 32, 64])
    b, A = fit_exponent(n, 3.0 * n**3.5)
    assert b == pytest.approx(3.5) and A == pytest.approx(3.0)
    assert largest_n_within(3.0 * 100**3.5, b, A) == pytest.approx(100)


def test_complexity_cli_writes_its_files(tmp_path):
    pytest.importorskip("matplotlib")
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "sweep.py"), "--", "complexity", "--out", str(tmp_path),
                        "--smoke"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    for name in ("summary.md", "records.json", "complexity_2d.png", "complementer_3d.png", "lower_bound.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    rec = json.loads((tmp_path / "records.json").read_text())
    assert rec["mode"] == "smoke" and rec["n_within_8GB"]["random discs"]["exponent"] > 1.5
    assert "Fitted exponents" in (tmp_path / "summary.md").read_text()


def test_complexity_cli_needs_out():
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "sweep.py"), "--", "complexity"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "--out" in p.stderr
