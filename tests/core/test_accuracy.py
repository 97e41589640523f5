"""What accuracy costs in time: the per-block stop, --target-ci on measure, target_ci as a spec axis,
and the ``accuracy`` command (core/measure/accuracy.py)."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from raycomplex_addon.core import build, poisson_scene
from raycomplex_addon.core.measure.loop import CHECK, measure, measure_steps, run
from raycomplex_addon.core.sweep import parse_text

ROOT = Path(__file__).resolve().parents[2]
SCENE = poisson_scene(n=2000, c=5.0, seed=1)


def test_target_ci_stops_within_ten_per_cent_of_the_target():
    acc = build("grid", SCENE)
    target = 0.0075  # about 40,000 rays for this scene: a check per 65,536 rays overshot it to 0.70-0.88 x
    finals = []
    for seed in range(1, 7):
        tally = run(measure_steps(acc, SCENE, origins="volume", seed=seed, count=None, target_ci=target,
                                  max_count=400_000))
        rays, rel, _ = tally.trajectory[-1]
        assert rel <= target and all(row[1] > target for row in tally.trajectory[:-1])  # the first check meeting it
        assert rays == tally.rays < 65536 and [row[0] for row in tally.trajectory] == list(range(CHECK, rays + 1, CHECK))
        finals.append(rel / target)
    # the half-width estimate itself (30 batch means) wobbles ~13 % between checks, so one run may land lower
    assert min(finals) >= 0.85 and np.mean(finals) >= 0.9, finals


def test_per_ray_counters_do_not_depend_on_the_check_block():
    acc = build("grid", SCENE)
    runs = [run(measure_steps(acc, SCENE, origins="volume", seed=4, count=None, target_ci=1e-9, max_count=9000,
                              check=k)) for k in (1000, CHECK, 65536)]
    assert [len(t.trajectory) for t in runs] == [9, 3, 1]
    for t in runs[1:]:
        for name in ("tests", "steps", "index", "t"):
            np.testing.assert_array_equal(getattr(t, name), getattr(runs[0], name))


def test_measure_with_a_target_reports_the_rays_it_took():
    rec = measure("grid", SCENE, rays=200_000, origins="volume", seed=1, target_ci=0.0075)
    assert rec["target_ci"] == 0.0075 and CHECK <= rec["rays"] < 200_000
    assert 0.85 * 0.0075 <= rec["N_I_ci95"] / rec["N_I_mean"] <= 0.0075
    with pytest.raises(ValueError, match="target_ci"):
        measure("grid", SCENE, rays=100, target_ci=1.5)


def sweep(*args, **kw):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "sweep.py"), "--", *args], capture_output=True,
                          text=True, timeout=120, **kw)


def test_measure_cli_takes_a_target_ci():
    out = sweep("measure", "--algorithm", "grid", "--c", "5", "--n", "2000", "--rays", "200000", "--seed", "1",
                "--target-ci", "0.0075", "--format", "json")
    assert out.returncode == 0, out.stderr
    rec = json.loads(out.stdout)
    assert rec["target_ci"] == 0.0075 and rec["rays"] < 200_000 and rec["rays"] % CHECK == 0
    bad = sweep("measure", "--algorithm", "grid", "--c", "5", "--n", "200", "--rays", "100", "--target-ci", "nan")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "nan" in bad.stderr


SPEC = """
[sweep]
name = "t"
[scene]
kind = "poisson"
c = 5.0
n = 300
[rays]
origins = "volume"
target_ci = [0.1, 0.05]
max_count = 20000
[[algorithm]]
name = "grid"
"""


def test_target_ci_is_an_axis_in_specs():
    spec = parse_text(SPEC)
    assert [c.rays["target_ci"] for c in spec.cells] == [0.1, 0.05]
    assert len({c.key for c in spec.cells}) == 2
    with pytest.raises(Exception, match="target_ci"):
        parse_text(SPEC.replace("[0.1, 0.05]", "[0.1, 1.5]"))


# --------------------------------------------------------------------------- the accuracy command
from raycomplex_addon.core.measure import accuracy  # noqa: E402


def test_labels_name_the_algorithm_its_changed_options_and_rays_without_brackets():
    assert accuracy.label("grid", {}, "volume") == "grid (volume rays)"
    assert accuracy.label("grid", {"cell_test": "weak", "dtype": "float64"}, "volume") == "grid cell_test=weak (volume rays)"


def test_trajectory_falls_like_one_over_sqrt_rays_and_needs_read_it():
    r = accuracy.trajectory("grid", c=5.0, n=1000, seed=2, target=0.01, max_rays=200_000)
    traj = r["trajectory"]
    assert r["rays"] == traj[-1][0] and traj[-1][1] <= 0.01 < traj[-2][1]
    assert [row[0] for row in traj] == list(range(accuracy.TRAJECTORY_CHECK, r["rays"] + 1, accuracy.TRAJECTORY_CHECK))
    assert all(b[2] >= a[2] for a, b in zip(traj, traj[1:]))  # seconds accumulate
    for m, rel, _ in traj[4:]:  # past a few thousand rays the law holds within the estimate's wobble
        assert 0.6 < rel * math.sqrt(m) / r["k"] < 1.6
    rows = accuracy.needs(r, [0.1, 0.02, 0.01, 1e-4])
    assert [x["rays"] for x in rows][:3] == [next(row[0] for row in traj if row[1] <= t) for t in (0.1, 0.02, 0.01)]
    assert rows[3]["rays"] is None and rows[3]["seconds"] is None  # not reached within the run
    assert rows[3]["law_rays"] == math.ceil((r["k"] / 1e-4) ** 2)


def test_weak_cell_criterion_costs_tests_not_answers_and_float32_is_close():
    rows = accuracy.cell_criterion("grid", c=10.0, n=1000, seed=1, rays=3000)
    exact, weak = rows
    assert weak["N_I_mean"] >= exact["N_I_mean"] and weak["other_sphere"] == 0
    p = accuracy.precision("grid", c=10.0, n=1000, seed=1, rays=3000)
    assert 0 < p["t_error_max"] < 1e-2 and p["other_sphere_share"] < 0.01


def test_accuracy_command_writes_table_report_results_and_plot(tmp_path):
    out = tmp_path / "acc"
    res = sweep("accuracy", "--algorithms", "grid,octree", "--n", "1000", "--targets", "0.1,0.03", "--knob-rays", "2000",
                "--out", str(out))
    assert res.returncode == 0, res.stderr
    lines = [x for x in res.stdout.splitlines() if x.startswith("| grid") or x.startswith("| octree")]
    assert len(lines) == 4 and "rays needed" in res.stdout
    data = json.loads((out / "results.json").read_text())
    assert [r["algorithm"] for r in data["runs"]] == ["grid", "octree"] and data["targets"] == [0.1, 0.03]
    assert {r["cell_test"] for r in data["cell_criterion"]} == {"exact", "weak"} and len(data["precision"]) == 2
    md = (out / "report.md").read_text()
    assert "[]" not in md and "grid (volume rays)" in md and "float32" in md and "quadrature tolerance" in md
    pytest.importorskip("matplotlib")
    assert (out / "accuracy.png").stat().st_size > 1000 and "accuracy.png" in md
    assert not list(out.glob("*.tmp*")) and not list(out.glob(".*"))  # atomic writes leave no temp files


def test_accuracy_without_matplotlib_writes_no_plot_and_says_so(tmp_path, monkeypatch):
    from raycomplex_addon.core.sweep import report
    monkeypatch.setattr(report, "_plt", lambda: None)
    result = accuracy.report(["grid"], c=5.0, n=500, targets=[0.1], max_rays=5000, knobs=False)
    accuracy.write(tmp_path, result, "test")
    assert not (tmp_path / "accuracy.png").exists() and "no plot" in (tmp_path / "report.md").read_text()


@pytest.mark.parametrize("args, word", [(["--targets", "0.1,1.5"], "0.1,1.5"), (["--algorithms", "grid,nope"], "nope"),
                                        (["--n", "-3"], "-3")])
def test_accuracy_command_refuses_bad_values_in_one_line(args, word):
    res = sweep("accuracy", *args)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1 and word in res.stderr


def test_sweep_plot_series_names_are_readable():
    """The paper report's plots named series "grid [] volume" (issue 14): now the algorithm, the options
    away from their defaults and the rays."""
    from raycomplex_addon.core.sweep.report import series_key
    assert series_key({"algorithm": "grid", "set_options": {}, "origins": "volume"}) == "grid (volume rays)"
    named = series_key({"algorithm": "grid", "set_options": {"mailbox": False, "workers": 1}, "origins": "eye"})
    assert named == "grid mailbox=False (eye rays)" and "[" not in named
