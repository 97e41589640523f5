"""``--occupancy`` is accepted everywhere ``--c`` is (issue 15): under ``blender -b -P script -- --c 10``
Blender's Cycles add-on takes ``--c`` as an abbreviation of its ``--cycles-*`` options, so the README
gives ``--occupancy`` as the spelling that works under Python and Blender alike.  Each command is run
in-process with both spellings, at small sizes, and must give the same result."""
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TIMING = {"rays_per_s", "tests_per_s", "build_s", "query_s", "time", "seconds",  # wall clock: differs run to run
          "first_call_s", "x_naive_tests", "x_embree", "x_embree_spheres", "x_bvhtree"}  # and the peers case's ratios of it


def script(name):
    spec = importlib.util.spec_from_file_location(f"raycomplex_script_{name}", ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def json_lines(capsys, main, argv):
    code = main(["x.py", "--", *argv])
    out = capsys.readouterr().out
    assert code in (None, 0), out
    records = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records if "header" not in r]


def both(capsys, main, before, value, after):
    """The records of ``before --c value after`` and of ``before --occupancy value after``."""
    short = json_lines(capsys, main, [*before, "--c", value, *after])
    long = json_lines(capsys, main, [*before, "--occupancy", value, *after])
    return short, long


@pytest.mark.parametrize("command", [
    ["provocative"], ["provocative", "--radii", "1,2", "--proportions", "0.8,0.2"],
    ["grid", "--a", "2", "--cell-test", "weak"], ["voronoi"],
])
def test_theory_takes_either_spelling(capsys, command):
    short, long = both(capsys, script("theory").main, command, "10", ["--format", "json"])
    assert short == long and len(short) == 1 and short[0]["c"] == 10.0


def test_theory_occupancy_is_range_checked_like_c(capsys):
    with pytest.raises(SystemExit) as exc:
        script("theory").main(["x.py", "--", "voronoi", "--occupancy", "150"])
    assert exc.value.code == 2 and "c must be in (0, 100)" in capsys.readouterr().err


def test_demo_takes_either_spelling(capsys):
    short, long = both(capsys, script("sweep").main, ["demo", "--n", "300", "--rays", "200"], "10,50",
                       ["--format", "json"])
    assert short == long and [r["c"] for r in short] == [10.0, 10.0, 50.0, 50.0]


def test_paper_takes_either_spelling(capsys, tmp_path):
    sweep = script("sweep")
    records = []
    for flag in ("--c", "--occupancy"):
        out = tmp_path / flag.strip("-")
        assert sweep.main(["x.py", "--", "paper", "--out", str(out), "--tables", "3", flag, "10,30", "--n", "500",
                           "--rays", "200", "--workers", "1", "--quiet"]) == 0
        rows = json.loads((out / "results.json").read_text())
        records.append([(r["algorithm"], r["c"], r["n"], r["rays"], r["N_I_mean"], r["hit_rate"]) for r in rows])
    capsys.readouterr()
    assert records[0] == records[1] and sorted({r[1] for r in records[0]}) == pytest.approx([10.0, 30.0])  # c comes back through rho


def test_bench_peers_takes_either_spelling(capsys):
    bench = script("bench")
    args = ["peers", "--n", "300", "--rays", "200", "--algorithms", "naive,grid", "--blender-python", "/nonexistent",
            "--json-only"]
    short, long = both(capsys, bench.main, args[:5], "5", args[5:])
    assert short == long and {r["algorithm"] for r in short} == {"naive", "grid"} and short[0]["c"] == 5.0
