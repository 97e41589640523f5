"""Sweep specs: parsing, axes, and every error path naming the key and the line."""
import re
import textwrap

import pytest

from raycomplex_addon.core import ALGORITHMS
from raycomplex_addon.core.sweep import SpecError, builtin_spec, parse_file, parse_text
from raycomplex_addon.core.sweep.spec import key_lines

GOOD = textwrap.dedent("""\
    [sweep]
    seed = 3
    replicates = 2

    [scene]
    c = [1.0, 10.0]
    n = 300

    [rays]
    count = [100, 200]

    [[algorithm]]
    name = "grid"
    [algorithm.options]
    cell_test = ["weak", "exact"]
    mailbox = false

    [[algorithm]]
    name = "naive"
    """)


def test_axes_make_the_cartesian_product():
    spec = parse_text(GOOD, "good.toml")
    # 2 c x 2 seeds x 2 ray counts x (2 grid variants + naive)
    assert len(spec.cells) == 2 * 2 * 2 * 3
    grid = [c for c in spec.cells if c.algorithm == "grid"]
    assert {c.options["cell_test"] for c in grid} == {"weak", "exact"}
    assert all(c.options["mailbox"] is False for c in grid)
    assert {c.scene.seed for c in spec.cells} == {3, 4}
    assert {c.rays["count"] for c in spec.cells} == {100, 200}
    assert len({c.key for c in spec.cells}) == len(spec.cells)


def test_builtin_default_spec_parses():
    spec = parse_file(builtin_spec("default"))
    assert spec.cells and {c.algorithm for c in spec.cells} <= set(ALGORITHMS)
    with pytest.raises(SpecError, match="no built-in spec 'nope'"):
        builtin_spec("nope")


def test_key_lines_follow_tables_and_array_tables():
    lines = key_lines(GOOD)
    assert lines["sweep.seed"] == 2 and lines["scene.c"] == 6
    assert lines["algorithm[0].name"] == 13 and lines["algorithm[0].options.cell_test"] == 15
    assert lines["algorithm[1].name"] == 19


def bad(text, key, line, message):
    with pytest.raises(SpecError) as err:
        parse_text(text, "s.toml")
    msg = str(err.value)
    assert msg.startswith(f"s.toml:{line}: {key}:"), msg
    assert re.search(message, msg), msg


def edit(old, new):
    assert old in GOOD
    return GOOD.replace(old, new, 1)


@pytest.mark.parametrize("text, key, line, message", [
    (edit("seed = 3", "seed = 3\nsed = 4"), "sweep.sed", 3, "unknown key"),
    (edit("n = 300", "n = 300\nwidht = 2"), "scene.widht", 8, "unknown key; known in \\[scene\\]"),
    (edit("[sweep]", "[swep]\nx = 1\n[sweep]"), "swep", 1, "unknown key; known top-level"),
    (edit("seed = 3", 'seed = "three"'), "sweep.seed", 2, "must be an integer"),
    (edit("n = 300", "n = 2.5"), "scene.n", 7, "must be an integer"),
    (edit("n = 300", "n = 0"), "scene.n", 7, "out of range"),
    (edit("c = [1.0, 10.0]", "c = [1.0, 150.0]"), "scene.c", 6, "\\(0, 100\\).*out of range"),
    (edit("c = [1.0, 10.0]", "c = []"), "scene.c", 6, "axis must not be empty"),
    (edit("count = [100, 200]", "count = -5"), "rays.count", 10, "out of range"),
    (edit("count = [100, 200]", "target_ci = 1.5"), "rays.target_ci", 10, "out of range"),
    (edit("count = [100, 200]", 'count = 10\norigins = "sky"'), "rays.origins", 11, "must be one of volume"),
    (edit('name = "naive"', 'name = "nosuch"'), "algorithm[1].name", 19, "unknown algorithm 'nosuch'"),
    (edit("mailbox = false", "mailbox = false\nmailboks = true"), "algorithm[0].options.mailboks", 17, "unknown option for grid"),
    (edit("mailbox = false", 'mailbox = "yes"'), "algorithm[0].options.mailbox", 16, "must be true or false"),
    (edit('cell_test = ["weak", "exact"]', 'cell_test = "strong"'), "algorithm[0].options.cell_test", 15, "must be one of exact, weak"),
    (edit("mailbox = false", "mailbox = false\nblock = 0"), "algorithm[0].options.block", 17, r"must be an integer >= 1 \(out of range\), got 0"),
    (edit("[rays]", "extent = \"sideways\"\n[rays]"), "scene.extent", 9, "must be 'finite' or 'unbounded', got 'sideways'"),
    (edit("[rays]", "extent = \"unbounded\"\n[rays]"), "scene.n", 7, "n is not used by an unbounded scene"),
    (edit("[rays]", "horizon = 50.0\n[rays]"), "scene.horizon", 9, "belongs to extent = 'unbounded'"),
    (edit("metrics" if "metrics" in GOOD else "replicates = 2", 'replicates = 2\nmetrics = ["N_I", "joy"]'), "sweep.metrics", 4, "unknown metric 'joy'"),
    (edit("c = [1.0, 10.0]", "c = 1.0\nrho = 0.01"), "scene", 5, "exactly one of c and rho"),
    (edit("count = [100, 200]", "count = 10\ntarget_ci = 0.1"), "rays.count", 10, "not both"),
])
def test_every_error_names_the_key_and_the_line(text, key, line, message):
    bad(text, key, line, message)


def test_not_toml_and_missing_file_are_spec_errors(tmp_path):
    with pytest.raises(SpecError, match="s.toml: not valid TOML"):
        parse_text("[sweep\n", "s.toml")
    with pytest.raises(SpecError, match="cannot read spec"):
        parse_file(tmp_path / "missing.toml")


def test_an_unregistered_algorithm_is_a_spec_error_naming_it(monkeypatch):
    from raycomplex_addon.core import accelerator
    monkeypatch.delitem(accelerator.ALGORITHMS, "voronoi")
    with pytest.raises(SpecError, match=r"s.toml:19: .*unknown algorithm 'voronoi'"):
        parse_text(edit('name = "naive"', 'name = "voronoi"'), "s.toml")


UNBOUNDED = textwrap.dedent("""\
    [sweep]
    seed = 3
    [scene]
    c = [5.0, 50.0]
    extent = "unbounded"
    horizon = 2000.0
    [rays]
    origins = "outside"
    count = 100
    [[algorithm]]
    name = "grid"
    [algorithm.options]
    cell_test = ["weak", "exact"]
    [[algorithm]]
    name = "provocative"
    """)


def test_unbounded_extent_makes_field_cells_with_their_horizon_and_width():
    spec = parse_text(UNBOUNDED.replace('horizon = 2000.0', 'horizon = 2000.0\nwidth = 1.2'), "u.toml")
    assert len(spec.cells) == 2 * 3 and not spec.skipped
    assert all(c.scene.extent == "unbounded" and c.scene.horizon == 2000.0 and c.scene.n == 0 for c in spec.cells)
    grid = [c for c in spec.cells if c.algorithm == "grid"]
    assert {c.options["cell_test"] for c in grid} == {"weak", "exact"} and all(c.options["width"] == 1.2 for c in grid)
    assert "unbounded" in spec.cells[0].label() and "n=" not in spec.cells[0].label()


@pytest.mark.parametrize("text, key, line, message", [
    (UNBOUNDED.replace('name = "provocative"', 'name = "voronoi"'), "algorithm[1].name", 15,
     "voronoi cannot run on an unbounded scene: .*needs a finite scene"),
    (UNBOUNDED.replace('name = "provocative"', 'name = "ray_coherence"'), "algorithm[1].name", 15,
     "ray_coherence cannot run on an unbounded"),
    (UNBOUNDED.replace('name = "provocative"', 'name = "octree"'), "rays.origins", 8, "octree on an unbounded scene answers origins 'eye' only"),
    (UNBOUNDED.replace('cell_test = ["weak", "exact"]', 'resolution = "pow2"'), "algorithm[0].options.resolution", 13,
     "option resolution is not used by grid on an unbounded scene"),
    (UNBOUNDED.replace('origins = "outside"', 'origins = "surface"'), "rays.origins", 8,
     "origins 'surface' do not exist on an unbounded scene"),
    (UNBOUNDED.replace("horizon = 2000.0", "horizon = 2000.0\nr = [1.0, 2.0]"), "scene.r", 7, "must be a finite number"),
    (UNBOUNDED.replace("horizon = 2000.0", "horizon = -1.0"), "scene.horizon", 6, "must be > 0"),
    (UNBOUNDED.replace("horizon = 2000.0", "count = \"poisson\""), "scene.count", 6, "count is not used by an unbounded"),
    (UNBOUNDED.replace('name = "grid"', 'name = "naive"').replace('cell_test = ["weak", "exact"]', "").replace(
        "horizon = 2000.0", "width = 1.5"), "scene.width", 6, "the spec has no grid"),
])
def test_unbounded_errors_name_the_key_and_the_line(text, key, line, message):
    bad(text, key, line, message)


def test_an_extent_axis_keeps_finite_cells_and_leaves_the_finite_only_parts_out_of_the_unbounded_ones():
    text = UNBOUNDED.replace('extent = "unbounded"', 'extent = ["finite", "unbounded"]\nn = [300, 600]').replace(
        'cell_test = ["weak", "exact"]', 'cell_test = ["weak", "exact"]\nresolution = "pow2"') + '[[algorithm]]\nname = "voronoi"\n'
    spec = parse_text(text.replace('name = "provocative"', 'name = "provocative"\norigins = "eye"'), "a.toml")
    finite = [c for c in spec.cells if c.scene.extent == "finite"]
    unb = [c for c in spec.cells if c.scene.extent == "unbounded"]
    assert len(finite) == 2 * 2 * 4 and {c.scene.n for c in finite} == {300, 600}
    assert all(c.options["resolution"] == "pow2" for c in finite if c.algorithm == "grid")
    # one unbounded cell per (c, algorithm variant): the n axis does not repeat them, the finite-only option is left out
    assert len(unb) == 2 * 3 and len({c.key for c in unb}) == 6 and {c.algorithm for c in unb} == {"grid", "provocative"}
    assert all("resolution" not in c.options for c in unb) and all(c.scene.horizon == 2000.0 for c in unb)
    assert any(s.startswith("voronoi: left out of the unbounded cells") for s in spec.skipped)
    assert any(s.startswith("grid: left out of the unbounded cells: option resolution") for s in spec.skipped)
