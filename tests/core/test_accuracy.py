"""What accuracy costs in time: the per-block stop, --target-ci on measure, target_ci as a spec axis,
and the ``accuracy`` command (core/measure/accuracy.py)."""
import json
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
