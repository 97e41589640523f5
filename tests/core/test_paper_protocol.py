"""Issue 16: each table's protocols as data, rows named by protocol, and the report's protocol section
written from the measured rows."""
import json

from raycomplex_addon.core.measure import unbounded as unbounded_mod
from raycomplex_addon.core.sweep import paper_protocol as pp
from raycomplex_addon.core.sweep import runner as runner_mod
from raycomplex_addon.core.sweep.paper import run_paper
from raycomplex_addon.core.sweep.paper_cells import paper_tables


def test_every_table_declares_the_default_and_a_paper_protocol_as_data():
    for k, t in paper_tables().items():
        settings, _ = pp.protocol_settings(t)
        assert pp.DEFAULT in settings and len(settings) >= 2, k
        # distinct measurements, each with a one-line description
        assert len({(o, tuple(sorted(op.items()))) for o, op, _ in settings.values()}) == len(settings)
        assert all(d and "\n" not in d for _, _, d in settings.values())
        assert t["effects"] and all(e["effect"] in pp.EFFECTS for e in t["effects"].values())
    # Table 6: Marton's OOPOV query (docs/algorithms/voronoi.md) with the box-exit stop
    origins, opts, _ = pp.protocol_settings(paper_tables()[6])[0]["oopov_box"]
    assert (origins, opts) == ("volume", {"cell_test": "oopov", "mailbox": False, "stop": "box", "boundary": "simplex"})


def test_an_effect_switches_each_key_to_its_first_other_value():
    e = {"effect": "early stop", "options": {"stop": ["early", "box"]}, "origins": ["outside", "volume"]}
    assert pp.switched("voronoi", "volume", {"stop": "box"}, e) == ("outside", {"stop": "early"})
    assert pp.switched("voronoi", "outside", {"stop": "early"}, e) == ("volume", {"stop": "box"})
    assert pp.switched("voronoi", "volume", {}, e) == ("outside", {"stop": "box"})  # the default, early, is switched
    # an option the algorithm lacks switches nothing
    assert pp.switched("grid", "volume", {}, {"effect": "early stop", "options": {"stop": ["box"]}}) is None


def _row(protocol, c, n, ni, paper, **kw):
    return {"table": 6, "protocol": protocol, "c": c, "n": n, "N_I_mean": ni, "N_I_ci95": 0.1, "paper_N_I": paper,
            "hit_rate": 0.5, "N_I_hit_mean": ni * 1.25, "rays": 1000, **kw}


def _section(best_ni):
    t = paper_tables()[6]
    settings, _ = pp.protocol_settings(t)
    by = {"default": [_row("default", 5.0, 10000, 8.0, 16.0), _row("default", 50.0, 10000, 8.0, 80.0)],
          "oopov_box": [_row("oopov_box", 5.0, 10000, best_ni, 16.0), _row("oopov_box", 50.0, 10000, best_ni * 5, 80.0)],
          "oopov_walk": [_row("oopov_walk", 5.0, 10000, 40.0, 16.0), _row("oopov_walk", 50.0, 10000, 200.0, 80.0)]}
    best = pp.best_protocol(by)
    eff = [_row(f"{best}:early_stop", 5.0, 10000, best_ni / 2, 16.0, effect_name="early_stop", switched="stop=box -> early"),
           _row(f"{best}:early_stop", 50.0, 10000, best_ni * 5 / 4, 80.0, effect_name="early_stop", switched="stop=box -> early")]
    decomp = pp.decomposition(by[best], eff, t["effects"])
    return best, pp.section_text(6, "voronoi", settings, by, best, decomp, t["effects"])


def test_the_protocol_section_is_written_from_the_rows():
    best, text = _section(16.0)  # ratio 1 on both rows: reproduced
    assert best == "oopov_box"
    assert "Best match: **oopov_box**" in text and "median ratio 1.000 (1.000 to 1.000) over 2 rows; it reproduces the paper" in text
    # early stop measured: factors 0.5 and 0.25 -> median 0.375, range 0.250 to 0.500
    assert "| early stop | stop=box -> early | 2 | 0.375 | 0.250 | 0.500 | 0.375 |" in text
    assert "| counting rule | N_I over the rays that hit only | 2 | 1.250 |" in text
    assert "| finite scene | not measured (no row has an unbounded N_I)" in text
    assert "Not measured for voronoi: origin model, weak criterion, mailbox, resolution rule, finite scene (" in text
    best, text = _section(12.0)  # other rows: other numbers, and the verdict follows them
    assert best == "oopov_box" and "median ratio 0.750 (0.750 to 0.750)" in text and "does not reproduce" in text
    assert "Unexplained: a factor 1.333 on N_I" in text
    # counting hit rays only (x 1.25) would put the median at 0.75 x 1.25: the text says so
    assert ("Switched alone, counting rule (N_I over the rays that hit only: median ratio 0.938, every row within "
            "[0.75, 1.33]) would reproduce the paper.") in text


def test_a_right_median_with_rows_outside_is_called_a_spread_and_the_trend_in_n_is_given():
    rows = [_row("p", 5.0, 10000, 8.0, 16.0), _row("p", 5.0, 50000, 24.0, 16.0), _row("p", 10.0, 10000, 16.0, 16.0)]
    s = pp.summary(rows)
    assert (s["median"], s["outside"], s["reproduces"]) == (1.0, 2, False)
    text = pp._verdict(s, "p", [])
    assert text.startswith("Unexplained: the spread over the rows, a factor 3.000 (max / min ratio, 0.500 to 1.500; "
                           "2 of 3 rows outside [0.75, 1.33]), with the median at 1.000.")
    from raycomplex_addon.core.sweep.paper import _verdict_line  # the printed line says the same
    assert _verdict_line(s) == "does not reproduce the paper (2 of 3 rows outside [0.75, 1.33]; unexplained spread max / min 3.000)"
    assert pp._trend_in_n(rows) == "Ratio at the largest n over the ratio at the smallest n, per c: c = 5 %: 3.000 (n = 10000 to 50000)."


def test_protocols_are_compared_on_the_rows_they_all_ran():
    by = {"default": [_row("default", 5.0, 10000, 16.0, 16.0), _row("default", 50.0, 10000, 8.0, 80.0)],
          "oopov_box": [_row("oopov_box", 50.0, 10000, 60.0, 80.0)]}
    common = pp.common_rows(by)
    assert [r["c"] for r in common["default"]] == [50.0]
    assert pp.best_protocol(common) == "oopov_box"  # on the one common row, not default's perfect extra row
    assert pp.summary(common["oopov_box"])["median"] == 0.75


def test_a_subset_run_makes_rows_of_every_protocol_and_resumes(tmp_path, monkeypatch):
    out = tmp_path / "p"
    # outside is the full run's best match (its effects include switches to two other protocols' rows)
    monkeypatch.setattr(pp, "best_protocol", lambda by: "outside")
    text = run_paper(out, tables=(3,), cs=[10.0], ns=[20000], rays=400, extras=False, seed=2)
    rows = json.loads((out / "results.json").read_text())
    names = {r["protocol"] for r in rows}
    assert {"default", "outside", "outside_width2"} <= names
    best = next(line.split(": ")[1].split(",")[0] for line in text.splitlines() if "best-matching protocol" in line)
    assert {f"{best}:{e}" for e in paper_tables()[3]["effects"]} <= names
    assert all(r["table"] == 3 and r["c"] == 10.0 and r["n"] == 20000 for r in rows)
    report = (out / "report.md").read_text()
    assert "### Table 3: protocol" in report and f"Best match: **{best}**" in report
    # the effect factors in the report are the rows' ratios
    base = next(r for r in rows if r["protocol"] == best)
    mbox = next(r for r in rows if r["protocol"] == f"{best}:mailbox")
    assert f"| {mbox['N_I_mean'] / base['N_I_mean']:.3f} |" in report

    # an effect that switches to another protocol's structure and rays (the origin model back to the
    # default's, the resolution rule to outside_width2's) is that table row's rays: its prefix, not shot again
    by_key = {r["cell"]: r for r in rows if not r.get("effect_name")}
    prefixed = [r for r in rows if r.get("effect_name") and r["provenance"]["timings"].get("prefix_of")]
    assert {r["effect_name"] for r in prefixed} >= {"origin_model", "resolution_rule"}
    for r in prefixed:
        twin = by_key[r["provenance"]["timings"]["prefix_of"]]
        assert (r["N_I_mean"], r["N_I_ci95"], r["hit_rate"], r["origins"]) == (
            twin["N_I_mean"], twin["N_I_ci95"], twin["hit_rate"], twin["origins"])
        assert r["counters"]["shoots"] == 0 and not r["counters"]["structure_built"]

    # the finite scene's factor: the best protocol's row measured on the unbounded scene too
    assert base["unbounded_N_I"] > 0 and f"| {base['unbounded_N_I'] / base['N_I_mean']:.3f} |" in report

    def fail(*a, **k):
        raise AssertionError("a re-run measured something")

    monkeypatch.setattr(runner_mod.Runner, "cell_steps", fail)
    monkeypatch.setattr(unbounded_mod, "paper_column", fail)  # the unbounded column comes from DIR/unbounded.json
    again = run_paper(out, tables=(3,), cs=[10.0], ns=[20000], rays=400, extras=False, seed=2)
    assert again.split("tables:")[0] == text.split("tables:")[0]
    assert json.loads((out / "results.json").read_text()) == rows


def test_quick_runs_other_protocols_on_one_n_with_few_rays():
    from raycomplex_addon.core.sweep.paper import QUICK_PROTOCOL_RAYS, table_cells

    cells = table_cells((3,), [0.5, 10.0], [10000, 20000], 10000, None, 1, [], quick=True)
    other = [c for c in cells if c.meta["protocol"] != "default"]
    # Table 3 has paper values at n = 20000 for both c, at n = 10000 for c = 0.5 % only
    assert {c.scene.n for c in other} == {20000} and {c.rays["count"] for c in other} == {QUICK_PROTOCOL_RAYS}
    assert len([c for c in cells if c.meta["protocol"] == "default"]) == 4
