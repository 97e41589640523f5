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

    def fake(out, name, cells, workers, progress, notes=None):  # a row whose time grows like n^2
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
