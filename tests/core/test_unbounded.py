"""The unbounded Poisson scene: the lazy field, its cache and horizon, and the algorithms on it."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from raycomplex_addon.core.accelerator import build
from raycomplex_addon.core.measure import unbounded as ub
from raycomplex_addon.core.model.rays import make_rays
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
        h = acc.intersect(make_rays(e[None], rays.directions[k:k + 1]))
        assert ids[h.index[0]] == i[k] and _bits(h.t[0]) == _bits(t[k]) and h.tests[0] == n[k]


def test_cache_memory_stays_bounded_and_changes_no_answer():
    f = PoissonField.from_c(20.0, seed=1)
    rays = unbounded_rays(f, 400, origins="outside", seed=2, region=200 * f.mean_free_path)
    big = BlockCache(f, block=2)
    small = BlockCache(f, block=2, max_bytes=200_000)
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


@pytest.mark.parametrize("name", ["voronoi", "ray_coherence", "ray_classification", "octree"])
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
