"""The unbounded Poisson scene: the lazy field, its cache and horizon, and the algorithms on it."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from raycomplex_addon.core.accelerator import build
from raycomplex_addon.core.measure import unbounded as ub
from raycomplex_addon.core.model.rays import Rays, make_rays
from raycomplex_addon.core.model.scene import user_scene
from raycomplex_addon.core.model.spec import SceneSpec, SceneSpecError, make_field, make_scene
from raycomplex_addon.core.model.unbounded import BlockCache, PoissonField, philox4x64, unbounded_rays
from raycomplex_addon.core.theory.grid import grid_expected_tests
from raycomplex_addon.core.theory.provocative import provocative_expected_tests

ROOT = Path(__file__).resolve().parents[2]


def _bits(x):
    return np.asarray(x, np.float64).view(np.int64)


def _region(lo, hi):
    axes = [np.arange(a, b) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _sorted(centres, ids):
    o = np.argsort(ids)
    return centres[o], ids[o]


def test_philox_is_numpys_philox_bit_for_bit():
    rng = np.random.default_rng(7)
    for _ in range(4):
        ctr = rng.integers(0, 2**63, 4, dtype=np.uint64)
        ctr[0] = np.uint64(2**64 - 2)  # the counter's carry into its second word
        key = rng.integers(0, 2**63, 2, dtype=np.uint64)
        ref = np.random.Philox(counter=ctr, key=key).random_raw(8).reshape(2, 4)
        c0 = np.array([2**64 - 1, 0], dtype=np.uint64)
        c1 = np.array([ctr[1], ctr[1] + np.uint64(1)], dtype=np.uint64)
        out = np.stack(philox4x64(c0, c1, np.full(2, ctr[2]), np.full(2, ctr[3]), int(key[0]), int(key[1])), 1)
        assert np.array_equal(out, ref)


def test_field_is_the_same_whatever_the_cache_block_and_the_query_order():
    f = PoissonField.from_c(10.0, seed=5)
    cells = _region((-3, -2, -1), (3, 2, 4))
    ref_c, ref_i = _sorted(*f.spheres(cells)[:2])
    assert ref_i.size > 100 and np.unique(ref_i).size == ref_i.size
    rng = np.random.default_rng(1)
    for block in (1, 2, 3, 4):
        cache = BlockCache(f, block=block)
        shuffled = cells[rng.permutation(len(cells))]
        parts = [cache.spheres(shuffled[i::3])[:2] for i in range(3)]  # three calls, interleaved cells
        c, i = _sorted(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
        assert np.array_equal(i, ref_i) and np.array_equal(_bits(c), _bits(ref_c))
    # a cell's own centres do not depend on which other cells were asked with it
    one = f.spheres(cells[7:8])
    assert np.array_equal(_bits(one[0]), _bits(f.spheres(cells)[0][f.spheres(cells)[2] == 7]))


def test_field_is_determined_by_its_seed_and_is_poisson():
    cells = _region((0, 0, 0), (12, 12, 12))
    a, b, other = (PoissonField.from_c(5.0, seed=s) for s in (3, 3, 4))
    assert np.array_equal(_bits(a.spheres(cells)[0]), _bits(b.spheres(cells)[0]))
    assert not np.array_equal(a.counts(cells), other.counts(cells))
    n = a.counts(cells)  # Poisson(rho b^3 = 8): mean and variance 8 (1728 cells: sd of the mean 0.07)
    assert abs(n.mean() - 8.0) < 0.35 and abs(n.var() - 8.0) < 1.2
    c, _, owner = a.spheres(cells)
    assert np.all(np.floor(c / a.cell).astype(np.int64) == cells[owner])  # each centre in its own cell


def test_every_algorithm_sees_the_same_spheres_and_answers_as_the_brute_force():
    f = PoissonField.from_c(30.0, seed=2)
    rays = unbounded_rays(f, 200, origins="volume", seed=3)
    t, i, _, miss = ub.first_hits(f, BlockCache(f), rays)
    assert not miss.any() and np.all(i >= 0)
    for opts in (dict(cell_test="exact", mailbox=True), dict(cell_test="weak", mailbox=False)):
        for a in (ub.grid_width(f, 1.0), ub.grid_width(f, 2.0)):
            gt, gi, _, steps, _ = ub.grid(f, BlockCache(f, block=3), rays, a=a, **opts)
            assert np.array_equal(gi, i) and np.array_equal(_bits(gt), _bits(t)) and steps.min() >= 1
    pt, pi, _, _ = ub.provocative(f, BlockCache(f, block=1), rays)
    assert np.array_equal(pi, i) and np.array_equal(_bits(pt), _bits(t))


def test_provocative_count_is_the_finite_algorithms_count_on_the_materialised_spheres():
    """Materialise every field cell within t* + r + a cell of the eye, build the finite provocative
    algorithm (core.build) there: the same sphere, the same t bits, the same N_I."""
    f = PoissonField.from_c(10.0, seed=8)
    rays = unbounded_rays(f, 12, origins="outside", seed=9)
    t, i, n, _ = ub.provocative(f, BlockCache(f), rays)
    for k in range(len(rays)):
        e = rays.origins[k]
        reach = t[k] + 2 * f.r + 2 * f.cell
        cells = _region(f.cells_of(e - reach), f.cells_of(e + reach) + 1)
        centres, ids, _ = f.spheres(cells)
        acc = build("provocative", user_scene(centres, np.full(len(ids), f.r)), eye=e.tolist(), backend="numpy")
        h = acc.intersect(Rays(rays.origins[k:k + 1], rays.directions[k:k + 1], np.full(1, -1), "given"))  # as given:
        # make_rays would normalise the unit direction again, which moves the last bit of a quarter of them
        assert ids[h.index[0]] == i[k] and _bits(h.t[0]) == _bits(t[k]) and h.tests[0] == n[k]


def test_cache_memory_stays_bounded_and_changes_no_answer():
    f = PoissonField.from_c(20.0, seed=1)
    rays = unbounded_rays(f, 400, origins="outside", seed=2, region=200 * f.mean_free_path)
    from raycomplex_addon.core.model.unbounded import draws_on

    big = BlockCache(f, block=2)
    small = BlockCache(f, block=2, max_bytes=200_000)
    with draws_on("numpy"):  # the block cache is the NumPy path's (compiled draws skip it: cheaper to redraw)
        a, b = ub.grid(f, big, rays, a=ub.grid_width(f)), ub.grid(f, small, rays, a=ub.grid_width(f))
    for x, y in zip(a, b):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    assert small.evicted > 0 and small.bytes <= small.max_bytes and big.bytes > 4 * small.max_bytes
    with pytest.raises(ValueError, match="block must be an integer >= 1"):
        BlockCache(f, block=0)


def test_horizon_misses_are_counted_and_are_exactly_the_rays_beyond_it():
    far = PoissonField.from_c(5.0, seed=4)
    near = PoissonField.from_c(5.0, seed=4, horizon=20.0)
    rays = unbounded_rays(far, 300, origins="outside", seed=5, region=1e4)
    t, i, _, miss = ub.first_hits(far, BlockCache(far), rays)
    tn, inn, _, miss_n = ub.first_hits(near, BlockCache(near), rays)
    assert not miss.any() and np.array_equal(miss_n, t > 20.0) and 0.2 < miss_n.mean() < 0.8
    assert np.all(np.isinf(tn[miss_n])) and np.all(inn[miss_n] == -1) and np.array_equal(tn[~miss_n], t[~miss_n])
    rec = ub.measure_unbounded("grid", near, rays)
    assert rec["horizon_misses"] == int(miss_n.sum()) and rec["hit_rate"] == pytest.approx(1 - miss_n.mean())
    with pytest.raises(ValueError, match="horizon must be a finite number > 0"):
        PoissonField(0.01, horizon=-1.0)


@pytest.mark.parametrize("name", ["voronoi", "ray_coherence", "ray_classification"])
def test_finite_structures_are_refused_in_one_line(name):
    with pytest.raises(ub.UnboundedError, match=f"^{name} cannot run on an unbounded scene: .*needs a finite scene"):
        ub.check_algorithm(name)
    f = PoissonField.from_c(10.0)
    with pytest.raises(ub.UnboundedError, match="needs a finite scene"):
        ub.measure_unbounded(name, f, unbounded_rays(f, 2))


def test_provocative_meets_the_exact_poisson_value():
    """c = 10 %: the finite scenes of the paper's sizes give fewer tests (rays leave them); the unbounded
    one meets 8/a^2 + 8/a + 4 within its measured 95 % interval (heavy tail: the interval is wide)."""
    f = PoissonField.from_c(10.0, seed=11)
    rec = ub.measure_unbounded("provocative", f, unbounded_rays(f, 2000, origins="outside", seed=12))
    expected = provocative_expected_tests(f.rho, f.r)
    assert rec["horizon_misses"] == 0 and rec["N_I_ci95"] < 0.4 * expected
    assert abs(rec["N_I_mean"] - expected) <= rec["N_I_ci95"], (rec["N_I_mean"], rec["N_I_ci95"], expected)


def test_grid_meets_the_cores_grid_prediction():
    f = PoissonField.from_c(50.0, seed=3)
    rays = unbounded_rays(f, 4000, origins="volume", seed=4)
    a = ub.grid_width(f)
    rec = ub.measure_unbounded("grid", f, rays, options={"a": a})
    pred = grid_expected_tests(f.rho, f.r, a, "exact", True, "volume")["N_I"]
    assert rec["N_I_ci95"] < 0.03 * pred and abs(rec["N_I_mean"] - pred) <= rec["N_I_ci95"]
    assert ub.theory("grid", f, rays.model, {"a": a}) == pred


def test_spec_accepts_unbounded_and_keeps_finite_keys():
    spec = SceneSpec(kind="poisson", c=5.0, extent="unbounded", horizon=500.0, seed=3)
    f = make_field(spec)
    assert f.horizon == 500.0 and f.seed == 3 and f.c == pytest.approx(5.0)
    assert spec.to_dict()["extent"] == "unbounded" and spec.to_dict()["horizon"] == 500.0
    finite = SceneSpec(kind="poisson", c=5.0, n=100)
    assert "extent" not in finite.to_dict() and "horizon" not in finite.to_dict()
    assert SceneSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match="no finite list of spheres"):
        make_scene(spec)
    for bad, name in ((dict(horizon=0.0), "horizon"), (dict(n=100), "n"), (dict(radii=(1.0, 2.0)), "radii"),
                      (dict(count="poisson"), "count")):
        with pytest.raises(SceneSpecError) as exc:
            SceneSpec(**{"kind": "poisson", "c": 5.0, "extent": "unbounded", **bad})
        assert exc.value.field == name
    with pytest.raises(SceneSpecError, match="horizon belongs to extent 'unbounded'"):
        SceneSpec(kind="poisson", c=5.0, n=10, horizon=5.0)


def _cli(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "sweep.py"), "--", "measure", *args],
                          capture_output=True, text=True, timeout=120)


def test_cli_measures_unbounded_and_refuses_in_one_line():
    p = _cli("--algorithm", "provocative", "--c", "50", "--rays", "500", "--extent", "unbounded", "--format", "json")
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout)
    assert rec["extent"] == "unbounded" and rec["horizon_misses"] == 0 and rec["theory"] == pytest.approx(82.2222222)
    assert rec["theory_in_ci95"] in (True, False) and rec["rays"] == 500
    p = _cli("--algorithm", "voronoi", "--c", "50", "--rays", "5", "--extent", "unbounded")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "needs a finite scene" in p.stderr
    p = _cli("--algorithm", "naive", "--c", "50", "--rays", "5", "--extent", "unbounded", "--n", "100")
    assert p.returncode == 2 and "--n is not used with --extent unbounded" in p.stderr


def test_records_name_the_effects_they_had_on():
    from raycomplex_addon.core.measure.effects import EFFECTS, effects_on

    f = PoissonField.from_c(50.0)
    rays = unbounded_rays(f, 50, origins="volume", seed=1)
    assert ub.measure_unbounded("grid", f, rays, options={"cell_test": "weak", "mailbox": False})["effects"] == \
        ["cell_criterion", "mailbox", "origin_model"]
    assert ub.measure_unbounded("grid", f, unbounded_rays(f, 50, seed=1))["effects"] == []
    finite = {"algorithm": "grid", "origins": "volume", "options": {"resolution": "pow2", "dtype": "float32"}}
    assert effects_on(finite) == ["finite_scene", "resolution_rule", "float32", "origin_model"]
    assert set(effects_on(finite)) <= set(EFFECTS)


RUN_SPEC = """\
[sweep]
seed = 4
metrics = ["N_I", "steps", "hit_rate", "memory", "time", "theory"]
[scene]
c = 50.0
extent = "unbounded"
[rays]
origins = "outside"
count = 600
[[algorithm]]
name = "grid"
[[algorithm]]
name = "provocative"
"""


def test_a_sweep_runs_unbounded_cells_through_the_runner_and_the_store(tmp_path):
    from raycomplex_addon.core.sweep import parse_text
    from raycomplex_addon.core.sweep.execute import run_sweep

    spec = parse_text(RUN_SPEC, "u.toml")
    notes = []
    rows = run_sweep(spec, tmp_path / "out", workers=1, note=notes.append)
    assert [r["algorithm"] for r in rows] == ["grid", "provocative"]
    for cell, row in zip(spec.cells, rows):
        field = make_field(cell.scene)
        ref = ub.measure_unbounded(cell.algorithm, field, unbounded_rays(field, 600, origins="outside", seed=4))
        assert row["extent"] == "unbounded" and row["n"] is None and row["rays"] == 600 and row["effects_on"] == []
        assert row["N_I_mean"] == ref["N_I_mean"] and row["N_I_ci95"] == ref["N_I_ci95"]
        assert row["hit_rate"] == ref["hit_rate"] == 1.0 and row["horizon_misses"] == 0
        assert row["memory_bytes"] == ref["cache_peak_bytes"] and row["effects"]["extent"] == "unbounded"
        assert row["theory_N_I"] == ub.theory(cell.algorithm, field, "unbounded-outside", {})
    stored = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [r["N_I_mean"] for r in stored] == [r["N_I_mean"] for r in rows]
    assert "unbounded" in (tmp_path / "out" / "report.md").read_text() or "| grid |" in (tmp_path / "out" / "report.md").read_text()
    again = run_sweep(spec, tmp_path / "out", workers=1, note=notes.append)  # resumed: nothing measured twice
    assert any("resuming: 2 of 2" in n for n in notes) and [r["N_I_mean"] for r in again] == [r["N_I_mean"] for r in rows]


def test_target_ci_stops_an_unbounded_cell_at_a_check_and_its_rays_are_a_prefix():
    from raycomplex_addon.core.sweep import parse_text
    from raycomplex_addon.core.sweep.runner import Runner

    text = RUN_SPEC.replace("count = 600", "target_ci = 0.06\nmax_count = 12000").replace('[[algorithm]]\nname = "provocative"\n', "")
    cell = parse_text(text, "t.toml").cells[0]
    row = Runner().measure(cell)
    assert row["rays"] < 12000 and row["rays"] % 4096 == 0 and row["N_I_rel_hw"] <= 0.06
    assert [t[0] for t in row["trajectory"]] == list(range(4096, row["rays"] + 1, 4096))
    field = make_field(cell.scene)
    prefix = unbounded_rays(field, 12000, origins="outside", seed=4)[:row["rays"]]
    assert ub.measure_unbounded("grid", field, prefix)["N_I_mean"] == row["N_I_mean"]


def test_options_on_the_field_are_checked_in_one_line_and_pow2_width_is_the_finite_rule():
    f = PoissonField.from_c(10.0)
    for bad, text in ((dict(resolution="pow2"), "option resolution is not used by grid"),
                      (dict(cell_test="strong"), "cell_test must be exact or weak"),
                      (dict(dtype="float16"), "dtype must be float64 or float32"),
                      (dict(width=-1.0), "width must be a finite number > 0"),
                      (dict(pow2_n=0), "pow2_n must be an integer >= 1")):
        with pytest.raises(ub.UnboundedError, match=text):
            ub.FieldStructure("grid", f, bad)
    with pytest.raises(ub.UnboundedError, match="option mailbox is not used by provocative"):
        ub.resolve_options("provocative", {"mailbox": False})
    # the finite grid on a cube of n spheres: the same cells per axis, so the same width in [1, 2) rho^(-1/3)
    for n in (1000, 4000, 8**4, 8**4 + 50, 50000):
        w = ub.pow2_width(f, n)
        scene = make_scene(SceneSpec(kind="poisson", c=10.0, n=n, seed=1))
        acc = build("grid", scene, backend="numpy")
        assert 0.9 < w < 2.1 and abs(w * f.rho ** (-1 / 3) - acc.width[0]) / acc.width[0] < 0.03
    rec = ub.measure_unbounded("grid", f, unbounded_rays(f, 30, seed=1), options={"pow2_n": 8**4})
    assert "resolution_rule" in rec["effects"]


def test_float32_on_the_field_tests_the_same_spheres_and_keeps_almost_every_answer():
    f = PoissonField.from_c(10.0, seed=3)
    rays = unbounded_rays(f, 400, seed=5)
    ref = ub.measure_unbounded("grid", f, rays)
    low = ub.measure_unbounded("grid", f, rays, options={"dtype": "float32"})
    assert np.array_equal(low["_tests"], ref["_tests"]) and low["effects"] == ["float32"]
    same = low["_index"] == ref["_index"]
    scale = np.max(np.abs(rays.origins)) + ref["_t"][same]  # float32 rounds every coordinate: error ~ eps32 |x|
    assert same.mean() > 0.99 and np.all(np.abs(low["_t"][same] - ref["_t"][same]) < 64 * 2.0**-24 * scale)
    assert not np.array_equal(_bits(low["_t"]), _bits(ref["_t"]))  # it did compute in float32


def test_compiled_draws_give_the_numpy_paths_bits():
    """core/jit/unbounded.py against the NumPy reference: Philox words, counts, centres and ids, shell run
    counts, and whole answers (sphere, t bits, N_I, steps) of every algorithm in float64 and float32 (the
    compiled first-hit walk, shell count and grid walk, with and without the mailbox), negative cells included."""
    from raycomplex_addon.core.jit import runtime
    from raycomplex_addon.core.model.unbounded import draws_on

    if not runtime.available():
        pytest.skip(f"numba not importable: {runtime.import_error()}")
    rng = np.random.default_rng(3)
    ctr = [rng.integers(0, 2**64 - 1, 500, dtype=np.uint64, endpoint=True) for _ in range(4)]
    f = PoissonField.from_c(20.0, seed=2**63 + 9)
    cells = rng.integers(-(1 << 16), 1 << 16, (3000, 3))
    ix, iy, zlo = (rng.integers(-400, 400, 200) for _ in range(3))
    zhi = zlo + rng.integers(-5, 30, 200)
    rays = unbounded_rays(f, 150, origins="volume", seed=4)
    got = {}
    for backend in ("numpy", "numba"):
        with draws_on(backend):
            centres, ids, owner = f.spheres(cells)
            got[backend] = [*philox4x64(*ctr, 2**64 - 3, 77), f.counts(cells), _bits(centres), ids, owner,
                            ub._run_counts(f, ix, iy, zlo, zhi)]
        for alg, opts in (("naive", {}), ("naive", {"dtype": "float32"}), ("provocative", {}),
                          ("provocative", {"dtype": "float32"}), ("grid", {"cell_test": "weak", "mailbox": False}),
                          ("grid", {}), ("grid", {"mailbox": True, "cell_test": "weak", "dtype": "float32"})):
            h = ub.FieldStructure(alg, f, {**opts, "backend": backend}).intersect(rays)
            got[backend] += [_bits(h.t), h.index, h.tests, h.steps]
    assert len(got["numpy"]) == len(got["numba"]) == 37
    for a, b in zip(got["numpy"], got["numba"]):
        assert np.array_equal(a, b)
    with pytest.raises(ub.UnboundedError, match="backend must be one of auto, numba, numpy"):
        ub.FieldStructure("grid", f, {"backend": "gpu"})


def test_the_ablation_table_switches_one_effect_at_a_time_against_the_unbounded_reference(tmp_path):
    from raycomplex_addon.core.measure.effects import EFFECTS
    from raycomplex_addon.core.sweep.paper_extras import ablations

    sec = ablations(tmp_path, 1, True, 1, None)
    rows = sec["rows"]
    assert {r["ablation"] for r in rows} == {"reference", *EFFECTS}
    for r in rows:  # exactly the switched effect is on, and the row says so
        assert r["effects_on"] == ([] if r["ablation"] == "reference" else [r["ablation"]]), r["ablation"]
        assert (r.get("extent") == "unbounded") == (r["ablation"] != "finite_scene")
    grid = {(r["ablation"], r["set_options"].get("pow2_n")): r for r in rows if r["algorithm"] == "grid"}
    ref = grid[("reference", None)]
    assert ref["hit_rate"] == 1.0 and grid[("finite_scene", None)]["hit_rate"] < 1.0
    assert grid[("mailbox", None)]["N_I_mean"] > ref["N_I_mean"]  # a sphere in several cells tested once per cell
    assert grid[("cell_criterion", None)]["N_I_mean"] >= ref["N_I_mean"]  # the weak lists hold the exact ones
    low = grid[("float32", None)]  # the same lists; a float32 t can move the stopping cell of a rare ray
    assert abs(low["N_I_mean"] - ref["N_I_mean"]) < 0.02 * ref["N_I_mean"] and low["index_mismatches"] <= 5
    wide, narrow = (grid[k] for k in sorted(k for k in grid if k[0] == "resolution_rule"))
    assert wide["N_I_mean"] > ref["N_I_mean"] > narrow["N_I_mean"]  # width about 2 and 1 rho^(-1/3) around 1.5
    assert "| grid | cell_criterion | cell_criterion | unbounded |" in sec["text"]
    assert "none (reference)" in sec["text"] and "| provocative | finite_scene | finite_scene | n = 2000 |" in sec["text"]


def test_the_octree_runs_over_one_eyes_horizon_ball_where_it_fits():
    """Rays from one eye: the finite octree over the spheres within horizon + r of it answers as the brute
    force on the field (sphere ids, t bits), with fewer tests; where the ball holds too many spheres, or the
    rays have many eyes, one line says why."""
    f = PoissonField.from_c(30.0, seed=2, horizon=40.0)
    rays = unbounded_rays(f, 1500, origins="eye", seed=3)
    acc = ub.FieldStructure("octree", f, {"leaf_size": 4})
    h = acc.intersect(rays)
    t, i, n, miss = ub.first_hits(f, BlockCache(f), rays)
    assert np.array_equal(h.index, i) and np.array_equal(_bits(h.t), _bits(t)) and not miss.any()
    assert h.tests.mean() < 0.5 * n.mean() and acc.build_s > 0 and h.steps.min() >= 1
    near = PoissonField.from_c(30.0, seed=2, horizon=3.0)  # hits beyond the horizon are misses, as the brute force's
    hn, (tn, i_n, _, mn) = ub.FieldStructure("octree", near).intersect(rays), ub.first_hits(near, BlockCache(near), rays)
    assert mn.any() and np.array_equal(hn.index, i_n) and np.array_equal(_bits(hn.t), _bits(tn))
    with pytest.raises(ub.UnboundedError, match=r"horizon ball holds about 1.5\de\+07 spheres, more than 200000.*horizon <= 12"):
        ub.FieldStructure("octree", PoissonField.from_c(10.0))
    with pytest.raises(ub.UnboundedError, match="answers rays from one eye"):
        acc.intersect(unbounded_rays(f, 5, origins="outside", seed=1))
    assert ub.measure_unbounded("octree", f, rays[:200])["effects"] == ["mailbox"]  # the octree's default: off
    assert ub.measure_unbounded("octree", f, rays[:200], options={"mailbox": True})["effects"] == []


def test_a_cell_the_field_cannot_answer_is_a_failed_row_and_the_sweep_goes_on(tmp_path):
    from raycomplex_addon.core.sweep import parse_text
    from raycomplex_addon.core.sweep.execute import run_sweep

    text = RUN_SPEC.replace('c = 50.0', 'c = [10.0, 50.0]\nhorizon = 30.0').replace(
        'name = "provocative"', 'name = "octree"\norigins = "eye"')
    rows = run_sweep(parse_text(text, "f.toml"), tmp_path / "out", workers=1, note=lambda s: None)
    octree = {r["c"]: r for r in rows if r["algorithm"] == "octree"}
    assert len(rows) == 4 and not any(r.get("failed") for r in rows)  # 30 units: balls of ~3,000 and ~15,000 spheres
    assert octree[10.0]["rays"] == octree[50.0]["rays"] == 600 and octree[50.0]["steps_mean"] >= 1
    big = parse_text(RUN_SPEC.replace('name = "provocative"', 'name = "octree"\norigins = "eye"'), "b.toml")
    row = run_sweep(big, tmp_path / "big", workers=1, note=lambda s: None)[1]
    assert row["failed"] and row["error"].startswith("octree on an unbounded scene: the horizon ball holds about")


def test_a_grid_rays_lists_do_not_depend_on_the_other_rays_of_its_batch():
    """The list pad grows with a cell's coordinates; it was scaled by the largest cell of the whole step,
    so a far ray in the batch widened the near rays' lists (their N_I changed).  Now each cell's own."""
    from raycomplex_addon.core.model.rays import Rays, make_rays
    from raycomplex_addon.core.model.unbounded import draws_on

    f = PoissonField.from_c(1.0, seed=6)
    near = unbounded_rays(f, 3000, origins="volume", seed=7, region=50 * f.mean_free_path)
    far = make_rays(np.array([[0.5 * f.reach - f.horizon - 10.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    both = make_rays(np.concatenate([near.origins, far.origins]), np.concatenate([near.directions, far.directions]))
    a = ub.grid_width(f)
    with draws_on("numpy"):
        alone = ub.grid(f, BlockCache(f), near, a=a, cell_test="weak", mailbox=False)
        batch = ub.grid(f, BlockCache(f), both, a=a, cell_test="weak", mailbox=False)
    assert np.array_equal(alone[2], batch[2][:-1]) and np.array_equal(alone[1], batch[1][:-1])


def test_compiled_draws_do_not_depend_on_the_chunks(monkeypatch):
    """Every unbounded kernel is a chunk kernel on runtime.parallel_for: with chunks of 7 items on two
    threads (every chunk boundary inside the batch) the words, counts, centres and answers are the
    NumPy path's bits."""
    from raycomplex_addon.core.jit import runtime
    from raycomplex_addon.core.model.unbounded import draws_on

    if not runtime.available():
        pytest.skip(f"numba not importable: {runtime.import_error()}")
    rng = np.random.default_rng(5)
    ctr = [rng.integers(0, 2**64 - 1, 300, dtype=np.uint64, endpoint=True) for _ in range(4)]
    f = PoissonField.from_c(20.0, seed=11)
    cells = rng.integers(-500, 500, (400, 3))
    ix, iy, zlo = (rng.integers(-400, 400, 100) for _ in range(3))
    zhi = zlo + rng.integers(-5, 30, 100)
    rays = unbounded_rays(f, 60, origins="volume", seed=6)

    def answers(backend):
        with draws_on(backend):
            centres, ids, owner = f.spheres(cells)
            out = [*philox4x64(*ctr, 5, 77), f.counts(cells), _bits(centres), ids, owner,
                   ub._run_counts(f, ix, iy, zlo, zhi)]
        for alg, opts in (("naive", {}), ("provocative", {}), ("grid", {}), ("grid", {"cell_test": "weak"})):
            h = ub.FieldStructure(alg, f, {**opts, "backend": backend}).intersect(rays)
            out += [_bits(h.t), h.index, h.tests, h.steps]
        return out

    ref = answers("numpy")
    real = runtime.parallel_for
    monkeypatch.setattr(runtime, "parallel_for", lambda kernel, n, *args, grain=1024: real(kernel, n, *args, grain=7))
    with runtime.launch(2):
        got = answers("numba")
    assert len(ref) == len(got)
    for a, b in zip(ref, got):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("c", [0.5, 50.0])
def test_free_draws_only_the_cells_within_r_of_each_point_and_agrees_with_a_full_scan(monkeypatch, c):
    """free() asks the field only for the cells the cube of half-side r around a point meets (at most
    8: a cell is wider than 2r), without sphere ids, and answers as a scan of the 27 cells around the
    point does, for points on, just inside and just outside sphere surfaces too."""
    f = PoissonField.from_c(c, seed=2)
    rng = np.random.default_rng(1)
    centres, _, _ = f.spheres(_region((-2, -2, -2), (2, 2, 2)))
    on = centres[:200] + f.r * np.eye(3)[rng.integers(0, 3, 200)] * rng.choice([-1.0, 1.0], (200, 1))
    p = np.concatenate([(rng.random((3000, 3)) - 0.5) * 3 * f.cell, on, np.nextafter(on, 0.0), np.nextafter(on, 1e9),
                        centres[:50]])
    cell = f.cells_of(p)
    offs = _region((-1, -1, -1), (2, 2, 2))  # the 27 cells around: every centre within r (r < cell)
    qc = (cell[:, None, :] + offs[None]).reshape(-1, 3)
    c27, _, owner = f.spheres(qc, with_ids=False)
    point = owner // 27
    inside = np.sum((c27 - p[point]) ** 2, axis=1) <= f.r * f.r
    want = np.bincount(point[inside], minlength=len(p)) == 0
    asked = []
    spheres = PoissonField.spheres

    def spy(self, cells, counts=None, with_ids=True):
        asked.append((len(cells), with_ids))
        return spheres(self, cells, counts, with_ids)

    monkeypatch.setattr(PoissonField, "spheres", spy)
    from raycomplex_addon.core.jit import runtime
    from raycomplex_addon.core.model.unbounded import draws_on

    with draws_on("numpy"):
        got = f.free(p)
    assert np.array_equal(got, want) and 0 < want.sum() < len(p)
    assert sum(n for n, _ in asked) <= 8 * len(p) and not any(w for _, w in asked)
    if runtime.available():  # compiled: the same cells per point, drawn in the kernel (no spheres() call)
        asked.clear()
        with draws_on("numba"):
            assert np.array_equal(f.free(p), want) and not asked


def test_the_paper_column_draws_the_rays_of_a_c_and_origin_model_once(monkeypatch):
    """Rows of one c and origin model with other options (mailbox, cell test) are measured on one draw."""
    calls = []
    draw = ub.unbounded_rays_for
    monkeypatch.setattr(ub, "unbounded_rays_for", lambda *a, **k: calls.append(a[1:]) or draw(*a, **k))
    rows = [{"algorithm": "grid", "c": 50.0, "origins": "outside", "set_options": {"cell_test": "weak", "mailbox": m}}
            for m in (True, False)] + [{"algorithm": "grid", "c": 50.0, "origins": "volume", "options": {}}]
    done = ub.paper_column(rows, rays=2000)
    assert len(done) == 3 and len(calls) == 2
    assert rows[0]["unbounded_N_I"] < rows[1]["unbounded_N_I"]  # the mailbox counts a sphere once


@pytest.mark.parametrize("c, width, count", [(1.0, 1.5, 40), (1.0, 6.5, 60)])
def test_the_compiled_walks_cache_of_drawn_cells_keeps_the_numpy_bits(c, width, count):
    """The compiled first-hit and grid walks draw each field cell once a ray (a cache of 64 slots by cell
    mod 4) and mark listed spheres for the mailbox in it.  At c = 1 %: grid cells 1.5 rho^(-1/3) wide (the
    cache reused over ~20 grid cells a ray), and 6.5 rho^(-1/3) wide (4 to 5 field cells a side: slots
    evicted mid-ray, so the mailbox must fall back on its list; a walk trusting the marks fails here).
    Sphere, t bits, N_I and steps are the NumPy path's."""
    from raycomplex_addon.core.jit import runtime

    if not runtime.available():
        pytest.skip(f"numba not importable: {runtime.import_error()}")
    f = PoissonField.from_c(c, seed=7)
    from raycomplex_addon.core.model.unbounded import draws_on

    with draws_on("numpy"):
        ref = unbounded_rays(f, count, origins="outside", seed=2)
    with draws_on("numba"):  # 'outside' origins: the compiled free() rejects the same candidates
        rays = unbounded_rays(f, count, origins="outside", seed=2)
    assert np.array_equal(_bits(ref.origins), _bits(rays.origins)) and np.array_equal(ref.directions, rays.directions)
    runs = [("naive", {}), ("naive", {"dtype": "float32"}), ("grid", {"width": width, "dtype": "float32"})] + [
        ("grid", {"width": width, "mailbox": m, "cell_test": t}) for m in (True, False) for t in ("exact", "weak")]
    for alg, opts in runs:
        got = [ub.FieldStructure(alg, f, {**opts, "backend": b}).intersect(rays) for b in ("numpy", "numba")]
        for a, b in zip(*[(_bits(h.t), h.index, h.tests, h.steps) for h in got]):
            assert np.array_equal(a, b), (alg, opts)
