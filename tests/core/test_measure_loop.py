"""The one measure loop (measure_steps) and the one structure cache, and a toy algorithm run through
measure, the sweep runner and the Blender engine (a new algorithm is one file plus its tests)."""
import importlib
import math
import sys
import textwrap
import types
from pathlib import Path

import numpy as np
import pytest

from raycomplex_addon.core import ALGORITHMS, build, poisson_scene, random_rays
from raycomplex_addon.core.accelerator import Accelerator, Hits, Option, Trace, positive_int, register
from raycomplex_addon.core.geometry.kernel import nearest, pair_hits
from raycomplex_addon.core.measure.cache import Cache
from raycomplex_addon.core.measure.loop import RECORD_KEYS, measure, measure_steps, run
from raycomplex_addon.core.measure.stats import mean_ci
from raycomplex_addon.core.sweep import Runner, parse_text

SCENE = poisson_scene(n=400, c=10.0, seed=3)


def old_record(name, scene, m, model, seed, **options):
    """What measure() computed before the loop existed: one batch of random_rays, one intersect."""
    batch = random_rays(scene, m, model, seed=seed)
    if model == "eye" and "eye" in ALGORITHMS[name].all_options():
        options["eye"] = tuple(batch.eye.tolist())
    hits = build(name, scene, **options).intersect(batch)
    mean, ci = mean_ci(hits.tests)
    return hits, {"N_I_mean": mean, "N_I_ci95": ci, "steps_mean": float(hits.steps.mean()),
                  "hit_rate": float(np.mean(hits.index >= 0)), "rays": m}


# --------------------------------------------------------------------------- the generator
@pytest.mark.parametrize("name,model", [("grid", "volume"), ("provocative", "eye"), ("octree", "surface")])
def test_record_equals_the_one_batch_measurement(name, model):
    _, want = old_record(name, SCENE, 3000, model, 7)
    rec = measure(name, SCENE, rays=3000, origins=model, seed=7)
    assert set(RECORD_KEYS) <= set(rec)
    assert {k: rec[k] for k in want} == want


@pytest.mark.parametrize("batch,step_s", [(500, None), (1000, 1e-9), (70000, None)])
def test_blocks_and_sub_batches_change_no_counter(batch, step_s):
    hits, _ = old_record("grid", SCENE, 2500, "volume", 4)
    acc = build("grid", SCENE)
    tally = run(measure_steps(acc, SCENE, origins="volume", seed=4, count=2500, batch=batch, step_s=step_s))
    for k in ("tests", "steps", "index", "t"):
        np.testing.assert_array_equal(getattr(tally, k), getattr(hits, k))


def drain(gen):
    """The steps a measure_steps generator yields, and its tally."""
    steps = []
    while True:
        try:
            steps.append(next(gen))
        except StopIteration as stop:
            return steps, stop.value


def test_steps_come_per_sub_batch_with_a_check_per_batch():
    acc = build("grid", SCENE)
    steps, tally = drain(measure_steps(acc, SCENE, origins="volume", seed=1, count=3500, batch=1000))
    assert [s.done for s in steps] == [1000, 2000, 3000, 3500]
    assert [s.fraction for s in steps] == [1000 / 3500, 2000 / 3500, 3000 / 3500, 1.0]
    assert [row[0] for row in tally.trajectory] == [1000, 2000, 3000, 3500] and tally.shoots == 4
    mean, hw = mean_ci(tally.tests[:2000])
    assert steps[1].rel_hw == tally.trajectory[1][1] == hw / mean


def test_checks_from_running_sums_are_mean_ci_of_the_prefix_bit_for_bit():
    from raycomplex_addon.core.measure.stats import prefix_mean_ci
    rng = np.random.default_rng(3)
    for m in (0, 1, 2, 59, 60, 61, 1000, 65537):
        x = rng.geometric(0.01, m).astype(np.int64) * 977
        csum = np.concatenate(([0], np.cumsum(x)))
        for k in {k for k in (0, 1, m // 3, m - 1, m) if 0 <= k <= m}:
            a, b = mean_ci(x[:k]), prefix_mean_ci(csum, k)
            assert all(u == v or (math.isnan(u) and math.isnan(v)) for u, v in zip(a, b)), (m, k)
    # the loop's trajectory: mean_ci of the rays shot so far at each check
    acc = build("grid", SCENE)
    tally = run(measure_steps(acc, SCENE, origins="volume", seed=3, count=2500, batch=700, step_s=1e-4))
    assert [e[0] for e in tally.trajectory] == [700, 1400, 2100, 2500]
    for done, rel, _ in tally.trajectory:
        mean, hw = mean_ci(tally.tests[:done])
        assert rel == hw / mean


def test_target_ci_stops_at_the_first_check_meeting_it_even_with_small_sub_batches():
    acc = build("grid", SCENE)
    _, full = drain(measure_steps(acc, SCENE, origins="volume", seed=2, count=None, target_ci=1e-9, max_count=6000,
                                  batch=2000))
    rels = [row[1] for row in full.trajectory]
    assert full.rays == 6000 and [row[0] for row in full.trajectory] == [2000, 4000, 6000]
    assert rels[1] < rels[0]  # more rays, a narrower interval (this seed)
    target = (rels[0] + rels[1]) / 2
    # step_s tiny: sub-batches of 256 rays; the stop still comes at the check after 4000 rays
    steps, tally = drain(measure_steps(acc, SCENE, origins="volume", seed=2, count=None, target_ci=target,
                                       max_count=6000, batch=2000, step_s=1e-9))
    assert tally.rays == 4000 and len(steps) > 2 and steps[-1].done < 4000
    assert [row[:2] for row in tally.trajectory] == [row[:2] for row in full.trajectory[:2]]
    np.testing.assert_array_equal(tally.tests, full.tests[:4000])


def test_cancel_stops_between_sub_batches_and_keeps_what_was_shot():
    acc = build("grid", SCENE)
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 2

    tally = run(measure_steps(acc, SCENE, origins="volume", seed=1, count=5000, batch=1000, cancel=cancel))
    assert tally.cancelled and tally.rays == 2000 and not tally.time_capped
    hits, _ = old_record("grid", SCENE, 2000, "volume", 1)
    np.testing.assert_array_equal(tally.tests, hits.tests)


def test_time_cap_stops_after_the_sub_batch_passing_it():
    acc = build("grid", SCENE)
    tally = run(measure_steps(acc, SCENE, origins="volume", seed=1, count=5000, batch=1000, max_seconds=0.0))
    assert tally.time_capped and tally.rays == 64 and tally.trajectory[-1][0] == 64


def test_bad_ray_counts_and_models_are_refused():
    with pytest.raises(ValueError, match="ray count"):
        measure("grid", SCENE, rays=-1)
    with pytest.raises(ValueError, match="origin model"):
        measure("grid", SCENE, rays=10, origins="sideways")
    with pytest.raises(ValueError, match="unknown algorithm"):
        measure("nope", SCENE, rays=10)


# --------------------------------------------------------------------------- the cache
class Sized:
    def __init__(self, nbytes):
        self.memory_bytes = nbytes


def test_cache_hits_and_counts_real_computations():
    cache = Cache({"scene": 2, "structure": 4})
    made = []
    scene = cache.scene("s1", lambda: made.append(1) or SCENE)
    assert cache.scene("s1", lambda: made.append(1) or SCENE) is scene and made == [1]
    a, built = cache.structure("s1", "grid", scene, {"cell_test": "weak"})
    b, again = cache.structure("s1", "grid", scene, {"cell_test": "weak", "workers": 1})  # workers: not in the key
    assert built and not again and a is b and b.options["workers"] == 1
    c, built_c = cache.structure("s1", "grid", scene, {"cell_test": "exact"})
    assert built_c and c is not a
    assert cache.counters == {"scene": 1, "hit:scene": 1, "build:grid": 2, "hit:structure": 1}


def test_cache_evicts_least_recently_used_by_count_and_by_bytes():
    cache = Cache({"structure": 3}, max_bytes={"structure": 100})
    for k in "abc":
        cache.get("structure", k, lambda: Sized(30), "built")
    cache.get("structure", "a", lambda: Sized(30), "built")  # a is now the most recent
    cache.get("structure", "d", lambda: Sized(30), "built")  # count bound: b goes
    assert [cache.contains("structure", k) for k in "abcd"] == [True, False, True, True]
    cache.get("structure", "e", lambda: Sized(60), "built")  # byte bound: c, then a go (60 + 30 <= 100)
    assert [cache.contains("structure", k) for k in "acde"] == [False, False, True, True]
    cache.get("structure", "f", lambda: Sized(500), "built")  # too big alone: kept, the rest go
    assert len(cache) == 1 and cache.contains("structure", "f") and cache.counters["built"] == 6


def test_cache_bytes_count_the_compiled_copy_a_structure_holds():
    # the grid's kernel layout is about 2.5 times its memory_bytes: counting memory_bytes alone let
    # the paper runner's 1 GiB of structures hold 3.5 GiB (peak RSS 5.1 GB over the full sweep)
    class Held(Sized):
        def __init__(self, nbytes, kernel):
            super().__init__(nbytes)
            self.kernel_bytes = kernel

    cache = Cache({"structure": 8}, max_bytes={"structure": 100})
    cache.get("structure", "a", lambda: Held(30, 40), "built")
    cache.get("structure", "b", lambda: Held(30, 0), "built")  # 70 + 30 <= 100: both kept
    assert cache.contains("structure", "a") and cache.contains("structure", "b")
    cache.get("structure", "c", lambda: Held(20, 0), "built")  # 120 > 100: a (the oldest) goes
    assert [cache.contains("structure", k) for k in "abc"] == [False, True, True]
    from raycomplex_addon.core.measure.cache import held_bytes
    assert held_bytes(Held(30, 40)) == 70 and held_bytes(Sized(30)) == 30 and held_bytes(object()) == 0


def test_runner_counters_are_the_caches():
    runner = Runner(max_structures=1)
    text = textwrap.dedent("""\
        [sweep]
        seed = 2
        [scene]
        c = 10.0
        n = 300
        [rays]
        count = 200
        [[algorithm]]
        name = "grid"
        [[algorithm]]
        name = "naive"
        """)
    rows = [runner.measure(c) for c in parse_text(text, "t.toml").cells]
    assert runner.scene_builds == runner.cache.counters["scene"] == 1
    assert runner.structure_builds == {"grid": 1, "naive": 1}
    assert runner.measure(parse_text(text, "t.toml").cells[0])["counters"]["structure_built"]  # evicted: rebuilt
    assert runner.structure_builds == {"grid": 2, "naive": 1} and rows[1]["counters"]["structure_builds"] == {"grid": 1, "naive": 1}


# --------------------------------------------------------------------------- a new algorithm
class Toy(Accelerator):
    """Brute force in one dense pass, one step per ray (a toy: only what an algorithm must define)."""

    name = "toy"
    OPTIONS = {"spare": Option(1, positive_int(), "an option, to show one flows through every road")}

    def _intersect(self, rays):
        m, n = len(rays), self.scene.n
        ri, si = np.repeat(np.arange(m), n), np.tile(np.arange(n), m)
        keep = si != rays.origin_sphere[ri]
        ri, si = ri[keep], si[keep]
        t = pair_hits(rays.origins[ri], rays.directions[ri], self.scene.centres[si], self.scene.radii[si], self.dtype)
        best_t, best_i = np.full(m, np.inf), np.full(m, -1, np.int64)
        nearest(ri, t, si, best_t, best_i)
        return Hits(best_t, best_i, np.bincount(ri, minlength=m).astype(np.int64), np.ones(m, np.int64))

    def trace(self, origin, direction, origin_sphere=-1):
        """One region: every sphere but the ray's own, tested in index order."""
        h = self._intersect(self._trace_ray(origin, direction, origin_sphere))
        tested = [j for j in range(self.scene.n) if j != origin_sphere]
        return Trace("scene", [0], [tested], int(h.index[0]), float(h.t[0]), int(h.steps[0]))


@pytest.fixture
def toy():
    register(Toy)
    yield Toy
    del ALGORITHMS["toy"]
    assert "toy" not in ALGORITHMS


@pytest.fixture
def blender_engine():
    """raycomplex_addon.blender.engine without bpy: the package's __init__ (which imports bpy) is
    replaced by an empty package of the same folder; the modules are dropped again after."""
    import raycomplex_addon

    saved = {k: v for k, v in sys.modules.items() if k.startswith("raycomplex_addon.blender")}
    for k in saved:
        del sys.modules[k]
    pkg = types.ModuleType("raycomplex_addon.blender")
    pkg.__path__ = [str(Path(raycomplex_addon.__file__).parent / "blender")]
    sys.modules["raycomplex_addon.blender"] = pkg
    try:
        engine = importlib.import_module("raycomplex_addon.blender.engine")
        assert "bpy" not in vars(engine)  # the engine itself imports no bpy
        yield engine
    finally:
        for k in [k for k in sys.modules if k.startswith("raycomplex_addon.blender")]:
            del sys.modules[k]
        sys.modules.update(saved)


def test_a_toy_algorithm_runs_through_measure_the_runner_and_the_blender_engine(toy, blender_engine):
    scene = poisson_scene(n=300, c=10.0, seed=3)
    rec = measure("toy", scene, rays=500, seed=3, spare=2)
    ref = measure("naive", scene, rays=500, seed=3)
    assert rec["algorithm"] == "toy" and rec["options"]["spare"] == 2
    assert rec["N_I_mean"] == ref["N_I_mean"] and rec["hit_rate"] == ref["hit_rate"] and rec["steps_mean"] == 1.0

    text = textwrap.dedent("""\
        [sweep]
        seed = 3
        [scene]
        c = 10.0
        n = 300
        [rays]
        count = 500
        batch = 200
        [[algorithm]]
        name = "toy"
        [algorithm.options]
        spare = 2
        """)
    row = Runner().measure(parse_text(text, "t.toml").cells[0])
    assert row["algorithm"] == "toy" and row["N_I_mean"] == rec["N_I_mean"] and row["hit_rate"] == rec["hit_rate"]

    engine, cache = blender_engine, importlib.import_module("raycomplex_addon.blender.cache")
    cache.reset()
    settings = types.SimpleNamespace(algorithms="toy,naive")
    spec = {"kind": "poisson", "n": 300, "c": 10.0, "r": 1.0, "count": "fixed", "seed": 3, "origin": [0.0, 0.0, 0.0]}
    recs = engine.measure(spec, settings, 500, seed=3)
    assert [r["algorithm"] for r in recs] == ["toy", "naive"]
    assert recs[0]["N_I_mean"] == rec["N_I_mean"] and recs[1]["N_I_mean"] == ref["N_I_mean"]
    engine.measure(spec, settings, 500, seed=3)  # measured again: the structures come from the cache
    assert cache.counters()["build:toy"] == 1 and cache.counters()["hit:structure"] >= 2
    o, d = [2.0, 3.0, 1.0], [0.3, -0.5, 0.8]
    shots = engine.shoot(spec, settings, o, d)
    assert shots[0]["hit"] == shots[1]["hit"] and shots[0]["t"] == shots[1]["t"] and shots[0]["steps"] == 1
    assert not math.isnan(recs[0]["N_I_ci95"])
