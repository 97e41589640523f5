"""The sweep runner: counters, provenance, determinism, resume, atomic writes, pool and Dask."""
import json
import os
import textwrap

import numpy as np
import pytest

from raycomplex_addon.core import poisson_scene, random_rays
from raycomplex_addon.core.measure.loop import measure_poisson
from raycomplex_addon.core.model.rays import BLOCK
from raycomplex_addon.core.sweep import Runner, parse_text
from raycomplex_addon.core.sweep import store as store_mod
from raycomplex_addon.core.sweep.execute import run_sweep
from raycomplex_addon.core.sweep.runner import ray_block

SPEC = textwrap.dedent("""\
    [sweep]
    seed = 5
    [scene]
    c = [5.0, 30.0]
    n = 400
    [rays]
    count = 600
    batch = 200
    [[algorithm]]
    name = "grid"
    [algorithm.options]
    cell_test = "weak"
    [[algorithm]]
    name = "naive"
    """)


def spec(text=SPEC):
    return parse_text(text, "t.toml")


def test_ray_blocks_are_the_blocks_of_random_rays():
    scene = poisson_scene(n=50, c=10.0, seed=2)
    for model in ("volume", "surface", "outside"):
        whole = random_rays(scene, BLOCK + 10, model, seed=7)
        for b in (0, 1):
            blk = ray_block(scene, model, 7, b)
            k = min(BLOCK, len(whole) - b * BLOCK)
            np.testing.assert_array_equal(blk.origins[:k], whole.origins[b * BLOCK:b * BLOCK + k])
            np.testing.assert_array_equal(blk.directions[:k], whole.directions[b * BLOCK:b * BLOCK + k])
            np.testing.assert_array_equal(blk.origin_sphere[:k], whole.origin_sphere[b * BLOCK:b * BLOCK + k])


def test_a_row_equals_the_measure_command_record():
    cell = spec().cells[0]
    row = Runner().measure(cell)
    rec = measure_poisson("grid", c=5.0, n=400, rays=600, seed=5, cell_test="weak")
    assert row["N_I_mean"] == rec["N_I_mean"] and row["hit_rate"] == rec["hit_rate"]
    assert row["memory_bytes"] == rec["memory_bytes"] and row["rays"] == 600
    assert row["backend"] == rec["backend"] and row["backend"] in ("numba", "numpy")  # the backend that ran


def test_grid_spec_never_builds_voronoi_and_ray_counts_reuse_structures():
    text = SPEC.replace("count = 600", "count = [300, 600]")
    runner = Runner()
    rows = [runner.measure(c) for c in spec(text).cells]
    # 2 scenes x (grid + naive), each built once although every one answers two ray counts
    assert runner.structure_builds == {"grid": 2, "naive": 2} and runner.scene_builds == 2
    assert "voronoi" not in runner.structure_builds
    assert sum(r["counters"]["structure_built"] for r in rows) == 4 and len(rows) == 8
    assert all(r["counters"]["shoots"] >= 1 for r in rows)
    # the same runner again (the Blender UI keeps one alive): nothing is rebuilt
    again = [runner.measure(c) for c in spec(text).cells]
    assert runner.structure_builds == {"grid": 2, "naive": 2}
    assert not any(r["counters"]["structure_built"] for r in again)
    assert [r["N_I_mean"] for r in again] == [r["N_I_mean"] for r in rows]


def test_only_requested_metrics_are_computed():
    text = SPEC.replace("seed = 5", 'seed = 5\nmetrics = ["N_I"]')
    runner = Runner()
    row = runner.measure(spec(text).cells[0])
    assert "N_I_mean" in row and "hit_rate" not in row and "steps_mean" not in row and "memory_bytes" not in row
    text = SPEC.replace("seed = 5", 'seed = 5\nmetrics = ["N_I", "t_error"]').replace('cell_test = "weak"', 'dtype = "float32"')
    runner = Runner()
    row = runner.measure(spec(text).cells[0])
    assert runner.structure_builds == {"grid": 2}  # float32 and its float64 reference, nothing else
    assert row["t_error_max"] < 1e-3 and row["index_mismatches"] <= 2


def test_default_options_spelled_out_share_one_structure():
    # a float32 cell's t_error reference is the float64 structure a cell without options already built
    # (the accuracy extra's target and dtype cells): one build, not two
    text = SPEC.replace("seed = 5", 'seed = 5\nmetrics = ["N_I", "t_error"]').replace('cell_test = "weak"', 'dtype = "float32"')
    f32 = spec(text).cells[0]
    plain = spec(SPEC.replace('cell_test = "weak"', 'mailbox = true')).cells[0]  # the default, spelled out
    runner = Runner()
    runner.measure(plain)
    row = runner.measure(f32)
    assert runner.structure_builds == {"grid": 2}  # float64 (for both) and float32
    assert row["counters"]["structure_built"] and row["t_error_max"] < 1e-3
    again = Runner().measure(f32)  # the numbers do not depend on which cell built the reference
    assert (again["t_error_max"], again["index_mismatches"]) == (row["t_error_max"], row["index_mismatches"])


def test_cells_on_one_scene_and_rays_draw_their_ray_blocks_once():
    # a table's protocols on one row shoot the same rays: drawn once ('outside' rejection: ~0.3 s a block)
    text = SPEC.replace("c = [5.0, 30.0]", "c = 5.0").replace("count = 600", "count = 600\norigins = \"outside\"")
    grid, naive = spec(text).cells
    runner = Runner()
    rows = [runner.measure(grid), runner.measure(naive)]
    assert runner.ray_blocks.draws == 1 and runner.ray_blocks.hits >= 1  # 600 rays: one block, three batches
    alone = [Runner().measure(grid), Runner().measure(naive)]  # the same numbers as rays drawn afresh
    assert [(r["N_I_mean"], r["hit_rate"]) for r in rows] == [(r["N_I_mean"], r["hit_rate"]) for r in alone]
    other = spec(text.replace("seed = 5", "seed = 6")).cells[0]  # another seed: other rays
    runner.measure(other)
    assert runner.ray_blocks.draws == 2


def test_rows_carry_full_provenance():
    row = Runner(context={"spec_path": "t.toml", "spec_sha256": "abc"}).measure(spec().cells[0])
    prov = row["provenance"]
    assert prov["spec_path"] == "t.toml" and prov["seed"] == 5
    assert prov["options"]["cell_test"] == "weak" and "mailbox" in prov["options"] and "dtype" in prov["options"]
    assert prov["effects"]["origins"] == "volume" and prov["effects"]["cell_test"] == "weak" and prov["effects"]["count"] == "fixed"
    env = prov["environment"]
    assert env["numpy"] == np.__version__ and env["python"] and env["cpu_count"] and "machine" in env
    assert "numba" in env and "numba_threads" in env
    assert prov["timings"]["query_s"] > 0 and prov["timings"]["build_s"] >= 0


def numbers(rows):
    keys = ("N_I_mean", "N_I_ci95", "hit_rate", "steps_mean", "memory_bytes", "rays", "spheres")
    return [[r[k] for k in keys] for r in rows]


def test_same_spec_and_seed_give_the_same_numbers_and_another_seed_does_not():
    a = [Runner().measure(c) for c in spec().cells]
    b = [Runner().measure(c) for c in spec().cells]
    c = [Runner().measure(x) for x in spec(SPEC.replace("seed = 5", "seed = 6")).cells]
    assert numbers(a) == numbers(b) and numbers(a) != numbers(c)


def test_stepping_granularity_does_not_change_numbers_and_steps_are_short():
    cell = spec(SPEC.replace("count = 600", "count = 20000").replace("batch = 200", "batch = 20000")).cells[0]
    whole = Runner().measure(cell)
    gen = Runner().cell_steps(cell, step_s=0.001)  # short enough for a compiled grid: about one check block a step
    steps = 0
    while True:
        try:
            next(gen)
            steps += 1
        except StopIteration as stop:
            row = stop.value
            break
    assert steps > 3 and row["N_I_mean"] == whole["N_I_mean"] and row["counters"]["shoots"] > whole["counters"]["shoots"]


def test_target_ci_stops_early_and_records_the_trajectory():
    text = SPEC.replace("count = 600", "target_ci = 0.05\nmax_count = 50000").replace("batch = 200", "batch = 1000")
    row = Runner().measure(spec(text).cells[0])
    assert row["rays"] < 50000 and row["N_I_rel_hw"] <= 0.05
    traj = row["trajectory"]
    assert [t[0] for t in traj] == list(range(1000, row["rays"] + 1, 1000))
    assert traj[-1][1] <= 0.05 < traj[0][1] or len(traj) == 1
    assert all(b[2] >= a[2] for a, b in zip(traj, traj[1:]))


def test_resume_after_an_interrupted_run(tmp_path):
    s = spec()
    runner = Runner()
    finished_rows = []
    cancel = {"now": False}

    def on_row(row):
        store_mod.Store(tmp_path).write_cell(row)
        finished_rows.append(row)
        cancel["now"] = len(finished_rows) == 2

    for _ in runner.steps(s.cells, cancel=lambda: cancel["now"], on_row=on_row):
        pass
    assert len(finished_rows) == 2 and len(list((tmp_path / "cells").glob("*.json"))) == 2
    fresh = Runner()
    rows = run_sweep(s, tmp_path, workers=1, runner=fresh, report=False, note=lambda m: None)
    assert len(rows) == 4
    assert fresh.structure_builds == {"grid": 1, "naive": 1}  # only the two unfinished cells ran
    assert numbers(rows) == numbers([Runner().measure(c) for c in s.cells])
    again = Runner()
    run_sweep(s, tmp_path, workers=1, runner=again, report=False, note=lambda m: None)
    assert again.structure_builds == {}
    data = json.loads((tmp_path / "results.json").read_text())
    assert len(data) == 4 and (tmp_path / "results.csv").read_text().count("\n") == 5


def test_atomic_write_keeps_the_old_file_when_a_write_fails(tmp_path, monkeypatch):
    path = tmp_path / "results.json"
    store_mod.atomic_write_text(path, '{"old": true}')

    real_fdopen = os.fdopen

    class Boom:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.f.close()

        def write(self, data):
            self.f.write(data[: len(data) // 2])
            self.f.flush()
            raise OSError("disk full")

    monkeypatch.setattr(store_mod.os, "fdopen", lambda fd, mode: Boom(real_fdopen(fd, mode)))
    with pytest.raises(OSError, match="disk full"):
        store_mod.atomic_write_text(path, json.dumps({"new": list(range(1000))}))
    assert json.loads(path.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]  # no temporary file left


def test_process_pool_gives_the_serial_numbers(tmp_path):
    s = spec()
    serial = run_sweep(s, tmp_path / "a", workers=1, report=False, note=lambda m: None)
    pooled = run_sweep(s, tmp_path / "b", workers=2, report=False, note=lambda m: None)
    assert numbers(serial) == numbers(pooled)
    assert all(r["options"]["workers"] == 1 for r in pooled)


def test_local_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed in this venv")
    s = spec()
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        rows = run_sweep(s, tmp_path, scheduler=cluster.scheduler_address, report=False, note=lambda m: None)
    assert numbers(rows) == numbers([Runner().measure(c) for c in s.cells])
    assert len(list((tmp_path / "cells").glob("*.json"))) == 4


def test_a_wall_time_cap_stops_a_cell_and_says_so():
    text = SPEC.replace("count = 600", "count = 100000\nmax_seconds = 0.000001").replace("batch = 200", "batch = 50000")
    row = Runner().measure(spec(text).cells[0])
    assert row["time_capped"] is True and 0 < row["rays"] < 100000 and row["trajectory"][-1][0] == row["rays"]
    row = Runner().measure(spec().cells[0])
    assert row["time_capped"] is False and row["rays"] == 600


def test_cells_run_scene_by_scene_so_a_scene_and_its_rays_are_made_once():
    # a table's effect rows come effect by effect (every scene per effect): run in that order, each
    # evicted the scene and rays the next row on its scene needed; scene-major order makes them once
    text = SPEC.replace('[[algorithm]]\nname = "naive"\n', "").replace('cell_test = "weak"', 'cell_test = ["weak", "exact"]')
    text = text.replace("count = 600", 'count = 600\norigins = "outside"')
    cells = spec(text).cells
    effect_major = sorted(cells, key=lambda c: c.options["cell_test"] != "weak")
    assert [c.scene.c for c in effect_major] == [5.0, 30.0, 5.0, 30.0]
    runner = Runner(max_structures=1, max_scenes=1)
    runner.ray_blocks = type(runner.ray_blocks)(max_blocks=1)
    rows = [p.row for p in runner.steps(effect_major, step_s=None) if p.row is not None]
    assert [r["cell"] for r in rows] == [c.key for c in sorted(cells, key=lambda c: c.scene.c)]
    assert runner.scene_builds == 2 and runner.ray_blocks.draws == 2 and runner.structure_builds == {"grid": 4}
    alone = {r["cell"]: r["N_I_mean"] for r in (Runner().measure(c) for c in cells)}
    assert {r["cell"]: r["N_I_mean"] for r in rows} == alone


def test_ray_blocks_serve_a_shorter_block_from_a_longer_one_and_stay_within_their_bytes():
    from raycomplex_addon.core.measure.loop import RayBlocks
    scene = poisson_scene(n=50, c=10.0, seed=2)
    blocks = RayBlocks()
    long = blocks.get(scene, "outside", 7, 1, None, 1000)
    short = blocks.get(scene, "outside", 7, 1, None, 300)  # an effect row's 10^5 rays after its table row's 10^6
    assert blocks.draws == 1 and blocks.hits == 1
    np.testing.assert_array_equal(short.origins, ray_block(scene, "outside", 7, 1, None, 300).origins)
    np.testing.assert_array_equal(short.directions, long.directions[:300])
    blocks.get(scene, "outside", 7, 1, None, 2000)  # longer than kept: drawn again, kept in its place
    assert blocks.draws == 2 and len(blocks) == 1
    one = blocks.nbytes
    small = RayBlocks(max_bytes=int(2.5 * one))
    for b in range(5):
        small.get(scene, "volume", 7, b, None, 2000)
    assert len(small) == 2 and small.nbytes <= 2.5 * one
    small.get(scene, "volume", 7, 4, None, 2000)
    assert small.hits == 1  # the most recent blocks are the ones kept


def prefix_spec():
    return spec(SPEC.replace("count = 600", "count = [1800, 600]").replace("c = [5.0, 30.0]", "c = 5.0")
                .replace('[[algorithm]]\nname = "naive"\n', ""))


def test_a_row_on_the_first_rays_of_a_longer_row_is_its_prefix_with_the_same_numbers():
    # a table's effect row (10^5 rays) on a table row's structure and rays (10^6): nothing built or shot
    long, short = prefix_spec().cells
    runner = Runner()
    runner.prefix_counts = (600,)
    runner.measure(long)
    before = (dict(runner.structure_builds), runner.ray_blocks.draws, dict(runner.shoots))
    row = runner.measure(short)
    assert runner.prefix_rows == 1 and before == (dict(runner.structure_builds), runner.ray_blocks.draws, dict(runner.shoots))
    assert row["provenance"]["timings"]["prefix_of"] == long.key and row["counters"]["shoots"] == 0
    assert not row["counters"]["structure_built"] and row["query_s"] > 0
    ref = Runner().measure(short)  # measured on its own
    timing = {"provenance", "counters", "query_s", "rays_per_s", "build_s", "trajectory"}
    assert {k: v for k, v in row.items() if k not in timing} == {k: v for k, v in ref.items() if k not in timing}
    assert [e[:2] for e in row["trajectory"]] == [e[:2] for e in ref["trajectory"]]
    # the longer row's numbers do not change with its mark at 600 rays
    plain = Runner().measure(long)
    marked = Runner()
    marked.prefix_counts = (600,)
    assert numbers([marked.measure(long)]) == numbers([plain])
    # off by default: a runner kept alive (the Blender UI) measures a cell again
    again = Runner()
    again.measure(long), again.measure(short)
    assert again.prefix_rows == 0


def test_results_files_are_rewritten_at_most_a_share_of_the_run(tmp_path, monkeypatch):
    # a write of a few hundred rows takes 0.1-0.5 s on a loaded machine: every 5 s it was a tenth of the run
    import time as time_mod

    from raycomplex_addon.core.sweep import execute
    writes = []
    slow = store_mod.Store.write_results

    def write(self, rows):
        writes.append(len(rows))
        time_mod.sleep(0.2)
        slow(self, rows)

    monkeypatch.setattr(store_mod.Store, "write_results", write)
    monkeypatch.setattr(execute, "RESULTS_EVERY_S", 0.0)  # was: after every row
    text = SPEC.replace("c = [5.0, 30.0]", "c = [5.0, 10.0, 20.0, 30.0, 40.0]").replace("count = 600", "count = [100, 200]")
    s = spec(text.replace("n = 400", "n = 50"))
    rows = run_sweep(s, tmp_path, workers=1, report=False, note=lambda m: None)
    assert len(rows) == 20 and writes[-1] == 20
    assert len(writes) <= 3  # the first row's write, perhaps one more, the end's
    assert len(json.loads((tmp_path / "results.json").read_text())) == 20


def _rows_for_store(k):
    # what rows hold: nested dicts and lists, tuples, NumPy scalars, NaN and inf (null), None, text with
    # quotes, a newline and non-ASCII letters, empty containers; keys that appear only in later rows
    rows = []
    for i in range(k):
        r = {"cell": f"c{i:03d}", "algorithm": "grid", "c": 5.0 + i, "n": np.int64(100 + i), "N_I_mean": np.float64(1.5 * i),
             "N_I_ci95": float("nan") if i % 3 == 0 else 0.25, "ratio": float("inf") if i == 2 else None,
             "trajectory": [[i, 0.5, 1e-3 * i], (1, 2)], "provenance": {"note": 'a "b"\nc é', "e": {}, "l": []},
             "counters": {"shoots": {"grid": i}}}
        if i >= k // 2:
            r[f"extra{i % 2}"] = {"x": [np.float32(0.1)]}
        rows.append(r)
    return rows


def test_results_files_are_the_full_encoding_whatever_was_kept(tmp_path):
    rows = _rows_for_store(9)
    st = store_mod.Store(tmp_path)
    for r in rows[:6]:
        st.write_cell(r)  # kept encoded
    st.write_results(rows)  # three of them this Store has not seen
    full_json, full_csv = store_mod.to_json(rows, indent=1), store_mod.rows_to_csv(rows)
    assert (tmp_path / "results.json").read_text() == full_json
    assert (tmp_path / "results.csv").read_text() == full_csv
    # a row changed into another dict of the same cell is encoded afresh, not taken from what was kept
    rows[1] = {**rows[1], "ratio_N_I": 0.5}
    st.write_results(rows)
    assert (tmp_path / "results.json").read_text() == store_mod.to_json(rows, indent=1)
    assert (tmp_path / "results.csv").read_text() == store_mod.rows_to_csv(rows)
    # rows read back from the cell files (a resumed run): the same bytes
    for r in rows[6:]:
        st.write_cell(r)
    again = store_mod.Store(tmp_path)
    back = list(again.finished().values())
    again.write_results(back)
    assert (tmp_path / "results.json").read_text() == store_mod.to_json(back, indent=1)
    assert (tmp_path / "results.csv").read_text() == store_mod.rows_to_csv(back)
    again.write_results([])
    assert (tmp_path / "results.json").read_text() == "[]"
    # a row the Store never wrote, changed in place between two writes: both files follow it
    loose = {"cell": "loose", "algorithm": "naive", "N_I_mean": 1.0}
    again.write_results([loose])
    loose["N_I_mean"] = 2.0
    again.write_results([loose])
    assert (tmp_path / "results.csv").read_text() == store_mod.rows_to_csv([loose])
    assert json.loads((tmp_path / "results.json").read_text()) == [loose]


def test_results_writes_encode_each_row_once(tmp_path, monkeypatch):
    # the whole results.json was re-encoded at every write while it grew: quadratic in a run's rows
    # (the full paper sweep: 23 s of 154 writes)
    encoded = []
    real = store_mod.clean

    def clean(x):
        if isinstance(x, dict) and "cell" in x:
            encoded.append(x["cell"])
        return real(x)

    monkeypatch.setattr(store_mod, "clean", clean)
    st, rows = store_mod.Store(tmp_path), _rows_for_store(30)
    for i, r in enumerate(rows):
        st.write_cell(r)
        st.write_results(rows[: i + 1])
    assert len(encoded) == len(rows)  # by write_cell; was 30 + 465
    assert (tmp_path / "results.json").read_text() == store_mod.to_json(rows, indent=1)
