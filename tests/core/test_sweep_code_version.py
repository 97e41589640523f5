"""A results folder resumes only rows written by the same code (the row's ``code`` stamp)."""
import json

from raycomplex_addon.core.sweep import Runner, parse_text
from raycomplex_addon.core.sweep import store as store_mod
from raycomplex_addon.core.sweep.execute import run_sweep

SPEC = """\
[sweep]
seed = 3
[scene]
c = 10.0
n = 300
[rays]
count = 400
[[algorithm]]
name = "naive"
[[algorithm]]
name = "grid"
"""


def test_rows_carry_the_code_version_and_resume_under_the_same_code(tmp_path):
    spec = parse_text(SPEC, "t.toml")
    run_sweep(spec, tmp_path, workers=1, runner=Runner(), report=False, note=lambda m: None)
    cells = sorted((tmp_path / "cells").glob("*.json"))
    assert len(cells) == 2
    assert {json.loads(p.read_text())["code"] for p in cells} == {store_mod.code_version()}
    again, notes = Runner(), []
    run_sweep(spec, tmp_path, workers=1, runner=again, report=False, note=notes.append)
    assert again.structure_builds == {} and "resuming: 2 of 2 cells" in " ".join(notes)


def test_rows_written_by_other_code_are_recomputed_not_resumed(tmp_path):
    spec = parse_text(SPEC, "t.toml")
    run_sweep(spec, tmp_path, workers=1, runner=Runner(), report=False, note=lambda m: None)
    for p in (tmp_path / "cells").glob("*.json"):
        row = json.loads(p.read_text())
        row["code"], row["N_I_mean"] = "0123456789ab", -1.0  # an older checkout's row
        p.write_text(json.dumps(row))
    fresh, notes = Runner(), []
    rows = run_sweep(spec, tmp_path, workers=1, runner=fresh, report=False, note=notes.append)
    assert fresh.structure_builds == {"naive": 1, "grid": 1}
    assert all(r["N_I_mean"] > 0 and r["code"] == store_mod.code_version() for r in rows)
    assert any("recomputing 2 cells" in m for m in notes) and not any("resuming" in m for m in notes)


def test_the_code_version_changes_with_the_core_source(tmp_path, monkeypatch):
    core = tmp_path / "core"
    (core / "sweep").mkdir(parents=True)
    (core / "a.py").write_text("x = 1\n")
    (core / "sweep" / "t.toml").write_text("k = 1\n")
    monkeypatch.setattr(store_mod, "CORE", core)
    store_mod.code_version.cache_clear()
    try:
        first = store_mod.code_version()
        (core / "notes.txt").write_text("not source")
        store_mod.code_version.cache_clear()
        assert store_mod.code_version() == first
        (core / "sweep" / "t.toml").write_text("k = 2\n")
        store_mod.code_version.cache_clear()
        assert store_mod.code_version() != first
    finally:
        store_mod.code_version.cache_clear()
