"""The paper run's pipeline: one runner shared by its sweeps, kernels compiled outside a row's clock."""
import pytest

from raycomplex_addon.core.jit import runtime
from raycomplex_addon.core.sweep import Runner
from raycomplex_addon.core.sweep import runner as runner_mod
from raycomplex_addon.core.sweep.paper_cells import one_runner, paper_cell, run_cells, shared_runner


def cells(rays=500):
    return [paper_cell("grid", {"cell_test": "weak"}, 10.0, 400, 3, "volume", rays),
            paper_cell("naive", {}, 10.0, 400, 3, "volume", rays)]


def test_sweeps_inside_one_runner_reuse_its_structures(tmp_path):
    runner = Runner()
    with one_runner(runner):
        assert shared_runner() is runner
        a = run_cells(tmp_path / "a", "first", cells(), None, None)
        b = run_cells(tmp_path / "b", "second", cells(rays=300), None, None)  # another sweep, the same structures
    assert shared_runner() is None
    assert runner.structure_builds == {"grid": 1, "naive": 1}
    assert not any(r["counters"]["structure_built"] for r in b)
    # the second sweep's rays are a prefix of the first's: the same rays, so the same counters
    alone = run_cells(tmp_path / "c", "alone", cells(rays=300), 1, None)
    assert [r["N_I_mean"] for r in b] == [r["N_I_mean"] for r in alone]
    assert all(r["counters"]["structure_built"] for r in alone) and len(a) == 2


@pytest.mark.skipif(not runtime.available(), reason="numba cannot be imported")
def test_kernels_are_warmed_outside_the_row_and_counted_nowhere(monkeypatch):
    monkeypatch.setattr(runner_mod, "_WARM", set())
    cell = paper_cell("grid", {"cell_test": "exact", "mailbox": True}, 10.0, 400, 3, "volume", 500)
    runner = Runner()
    row = runner.measure(cell)
    # the first cell of a (algorithm, options, origins) in a process warms its kernels, the next does not
    assert row["provenance"]["timings"]["compile_s"] > 0
    again = runner.measure(paper_cell("grid", {"cell_test": "exact", "mailbox": True}, 10.0, 400, 3, "volume", 800))
    assert again["provenance"]["timings"]["compile_s"] == 0
    # the warm-up's tiny structure is neither cached nor counted
    assert runner.structure_builds == {"grid": 1} and runner.shoots["grid"] == row["counters"]["shoots"] + again["counters"]["shoots"]
    assert runner_mod.warm_kernels("grid", {"backend": "numpy"}, "volume") == 0.0


def test_quick_growth_skips_a_size_whose_extrapolated_time_passes_the_budget(monkeypatch, tmp_path):
    from raycomplex_addon.core.sweep import paper_extras

    ran = []

    def fake(out, name, cells, workers, progress, notes=None, spec_cells=None):  # a row whose time grows like n^2
        (cell,) = cells
        ran.append((cell.algorithm, cell.scene.kind, cell.scene.case, cell.scene.n))
        n = cell.scene.n
        return [{"algorithm": cell.algorithm, "n": n, "build_s": 0.0, "query_s": 3.0 * (n / 100) ** 2 if cell.algorithm == "grid" else 0.01,
                 "memory_bytes": 1000, "rays_per_s": 1e5, "N_I_mean": 2.0,
                 "effects": {"scene_kind": cell.scene.kind, "case": cell.scene.case}}]

    monkeypatch.setattr(paper_extras, "run_cells", fake)
    sec = paper_extras.growth(tmp_path, 1, True, 1, None)
    # grid: 3 s at n = 100 extrapolates to 48 s at n = 400 (> 20 s): not run, and said so
    assert ("grid", "worst", "packed", 400) not in ran and ("grid", "worst", "packed", 100) in ran
    assert "grid worst packed n=400: skipped (quick run: 3.0 s at n=100, ~n^2, would pass 20 s)" in sec["text"]
    assert ("naive", "worst", "packed", 400) in ran  # fast algorithms keep every size


def test_full_growth_shoots_fewer_rays_on_the_worst_cases_but_where_the_structure_grows_by_demand(monkeypatch, tmp_path):
    # every ray of a worst case tests about n spheres: 20000 rays gave no better N_I, only minutes of query
    from raycomplex_addon.core.sweep import paper_extras

    rays = {}

    def fake(out, name, cells, workers, progress, notes=None, spec_cells=None):
        (cell,) = cells
        rays[(cell.algorithm, cell.scene.kind, cell.scene.case, cell.scene.n)] = cell.rays["count"]
        return [{"algorithm": cell.algorithm, "n": cell.scene.n, "build_s": 0.0, "query_s": 0.01, "memory_bytes": 1000,
                 "rays_per_s": 1e5, "N_I_mean": 2.0, "effects": {"scene_kind": cell.scene.kind, "case": cell.scene.case}}]

    monkeypatch.setattr(paper_extras, "run_cells", fake)
    paper_extras.growth(tmp_path, 1, False, 1, None)
    assert rays[("voronoi", "worst", "packed", 3200)] == rays[("grid", "worst", "common_point", 200)] == paper_extras.WORST_RAYS
    assert paper_extras.WORST_RAYS < 20000
    assert rays[("voronoi", "poisson", None, 128000)] == 20000
    assert rays[("ray_coherence", "worst", "packed", 800)] == rays[("ray_classification", "worst", "packed", 3200)] == 20000
    paper_extras.growth(tmp_path, 1, True, 1, None)  # quick: as before, 1000 rays everywhere
    assert rays[("voronoi", "worst", "packed", 400)] == rays[("grid", "poisson", None, 4000)] == 1000



def _pid_and(x):
    import os
    return os.getpid(), x * 2


def _sleep(path, s):
    import os
    import time
    path.write_text(str(os.getpid()))
    time.sleep(s)
    return s


def test_a_lane_runs_in_another_process_and_dies_with_an_error_in_its_block(tmp_path):
    import os
    import time

    from raycomplex_addon.core.sweep.paper import lane_of

    with lane_of(True, _pid_and, 21) as lane:
        pid, value = lane.result(timeout=120)
    assert pid != os.getpid() and value == 42
    with lane_of(False, _pid_and, 21) as lane:  # off: the caller runs the function itself
        assert lane is None
    start, marker = time.perf_counter(), tmp_path / "pid"
    with pytest.raises(KeyError), lane_of(True, _sleep, marker, 120):
        while not marker.exists() or not marker.read_text():
            time.sleep(0.05)
        raise KeyError("the block failed")
    assert time.perf_counter() - start < 60  # not waited for (120 s)
    child = int(marker.read_text())
    for _ in range(100):  # killed: gone (or a zombie) within a few seconds
        try:
            os.kill(child, 0)
            state = open(f"/proc/{child}/stat").read().split(")")[-1].split()[0] if os.path.exists(f"/proc/{child}/stat") else "X"
        except ProcessLookupError:
            break
        if state in ("Z", "X"):
            break
        time.sleep(0.05)
    else:
        pytest.fail(f"the lane process {child} outlived the failed block")


def test_quick_extras_share_no_scene_with_the_tables(monkeypatch, tmp_path):
    # why --quick may run its extras in a second process: nothing they build is built by the tables
    from raycomplex_addon.core.sweep import paper, paper_extras

    seen = []

    def fake(out, name, cells, workers, progress, notes=None, spec_cells=None):  # rows enough for the sections' text
        seen.extend(cells)
        return [{"algorithm": c.algorithm, "n": c.scene.n, "c": c.scene.c, "rays": 10, "N_I_mean": 1.0,
                 "N_I_ci95": 0.1, "build_s": 0.0, "query_s": 0.01, "memory_bytes": 1, "rays_per_s": 1e3,
                 "origins": c.rays["origins"], "set_options": dict(c.options), "trajectory": [],
                 "extent": c.scene.extent, "target_ci": c.rays.get("target_ci"),
                 "effects": {"scene_kind": c.scene.kind, "case": c.scene.case}, **c.meta} for c in cells]

    monkeypatch.setattr(paper_extras, "run_cells", fake)
    paper.run_extras(tmp_path, 1, True, 1, None, 10.0, plots=False)
    tables = paper.table_cells((3, 4, 5, 6), paper.QUICK_CS, paper.QUICK_NS, 10000, None, 1, [], quick=True)
    assert len(seen) > 30 and tables
    assert not {c.scene.key() for c in seen} & {c.scene.key() for c in tables}


def test_each_table_runs_its_effect_rows_right_after_its_rows_and_the_results_stay_whole(tmp_path, monkeypatch):
    # Table 6's effects answer on the structures of its rows (early stop, mailbox: views; the origin
    # model: other rays): run after every other table's rows, the cache had evicted them
    import json

    from raycomplex_addon.core.sweep.paper import run_paper
    order = []
    steps = runner_mod.Runner.cell_steps

    def record(self, cell, step_s=None):
        order.append((cell.meta["table"], bool(cell.meta.get("effect_name"))))
        return (yield from steps(self, cell, step_s))

    monkeypatch.setattr(runner_mod.Runner, "cell_steps", record)
    out = tmp_path / "p"
    run_paper(out, tables=(6, 3), cs=[10.0], ns=[2000], rays=200, extras=False, unbounded=False, seed=2)
    tables = [t for t, _ in order]
    assert tables == sorted(tables)  # table 3 with its effects, then table 6 with its effects
    for t in (3, 6):
        mine = [e for k, e in order if k == t]
        assert mine == sorted(mine) and mine[-1]  # its rows, then its effect rows
    # the sweep folders hold every row: the tables' in DIR, the effects' of both tables in DIR/protocol
    rows = json.loads((out / "results.json").read_text())
    effects = json.loads((out / "protocol" / "results.json").read_text())
    assert len(rows) == len(order) and len(effects) == sum(e for _, e in order)
    assert {r["table"] for r in effects} == {3, 6}
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["cells"] == sum(not e for _, e in order)
    assert [r["table"] for r in rows[:manifest["cells"]]] == sorted(r["table"] for r in rows[:manifest["cells"]])


def test_an_extra_run_part_by_part_keeps_its_folders_results_whole(tmp_path):
    # the ablations ran one sweep per c, the growth one per cell, the accuracy two, into one folder:
    # each overwrote results.json with its own rows (growth/results.json held its last cell only)
    import json

    cells = [paper_cell("grid", {"cell_test": "weak"}, c, 400, 3, "volume", 300) for c in (5.0, 10.0, 20.0)]
    with one_runner(Runner()):
        so_far = []
        for c in cells:
            so_far.append(c)
            run_cells(tmp_path, f"part-{c.scene.c:g}", [c], None, None, spec_cells=list(so_far))
    rows = json.loads((tmp_path / "results.json").read_text())
    assert [r["cell"] for r in rows] == [c.key for c in cells]
    assert json.loads((tmp_path / "manifest.json").read_text())["cells"] == 3
