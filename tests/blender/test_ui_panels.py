"""The sidebar's results table (ui/panels.py): every number readable in the sidebar's default width.

The table is drawn into a recording layout that gives each label the width Blender would (a row
shares its width equally, a split gives its first part ``factor``); each label's text is measured
in Blender's own font at the UI's text size (11 px at scale 1) and must fit its share.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

SIDEBAR = 220  # px: UI_SIDEBAR_PANEL_WIDTH (Blender 4.2: 220, later 280), the narrower one
MARGINS = 2 * 10 + 2 * 6  # the sub-panel's margins and the box's padding
PAD = 2 * 5  # a label's own padding


class Layout:
    """The part of bpy's UILayout the table uses, recording a tree of layouts and labels."""

    def __init__(self, kind="column", factor=None):
        self.kind, self.factor, self.children = kind, factor, []

    def _add(self, kind, factor=None):
        child = Layout(kind, factor)
        self.children.append(child)
        return child

    def box(self):
        return self._add("box")

    def column(self, align=False):
        return self._add("column")

    def row(self, align=False):
        return self._add("row")

    def split(self, factor=0.5, align=False):
        return self._add("split", factor)

    def label(self, text="", icon="NONE"):
        leaf = self._add("label")
        leaf.text, leaf.icon = text, icon

    def widths(self, width):
        """(text, icon, width) of every label below, in drawing order."""
        if self.kind == "label":
            return [(self.text, self.icon, width)]
        n = len(self.children)
        if self.kind == "row" and n:
            shares = [width / n] * n
        elif self.kind == "split" and n:
            shares = [width * self.factor] + [width * (1 - self.factor) / max(n - 1, 1)] * (n - 1)
        else:
            shares = [width] * n
        return [w for child, share in zip(self.children, shares) for w in child.widths(share)]


def row(**kw):
    base = dict(algorithm="ray_classification", backend="numba", label="Poisson c = 10 %, n = 100,000 · volume",
                rays=1000, n_i=26.3125, n_i_ci=0.5234, steps=1234.5, hit_rate=0.93, hit=-1, ms=12.345,
                theory=26.1)
    return SimpleNamespace(**(base | kw))


@pytest.fixture(scope="module")
def panels(dev_repo, addon_switch):
    module = addon_switch.enable(dev_repo)
    try:
        import importlib

        yield importlib.import_module(module.__name__ + ".blender.ui.panels")
    finally:
        addon_switch.disable(dev_repo)


def text_px(text):
    import blf

    blf.size(0, 11)
    return blf.dimensions(0, text)[0]


@pytest.mark.parametrize("r", [row(), row(rays=1, n_i=100000.0, steps=2345.0, hit=-1, ms=123.4, theory=math.nan),
                               row(rays=1, n_i=7.0, steps=3.0, hit=81234, ms=0.04),
                               row(rays=20000, n_i=12345.678, n_i_ci=123.456, steps=99999.9, theory=12000.5)])
def test_every_number_of_a_result_row_fits_the_default_sidebar(panels, r):
    layout = Layout()
    panels.result_rows(layout, [r])
    labels = layout.widths(SIDEBAR - MARGINS)
    numbers = [(t, w) for t, icon, w in labels if icon == "NONE" and t]  # the first line is the row's name
    assert len(numbers) >= 5  # N_I, theory (or its dash), steps, hit, ms
    for text, width in numbers:
        assert text_px(text) + PAD <= width, (text, round(text_px(text)), round(width))
    shown = " ".join(t for t, _, _ in labels)
    hit = "miss" if r.rays == 1 and r.hit < 0 else (str(r.hit) if r.rays == 1 else f"{r.hit_rate:.2f}")
    for want in (hit, "N_I", "steps", "ms", "theory"):
        assert want in shown, (want, shown)


ICON = 20  # px: a label's icon with its gap


def shot(**kw):
    base = dict(algorithm="ray_classification", backend="numba", n_i=77.0, steps=2.0, hit=2084, ms=7.18)
    return SimpleNamespace(**(base | kw))


@pytest.mark.parametrize("results", [
    [shot(), shot(algorithm="ray_coherence", n_i=1.0, steps=1.0, ms=2.47),
     shot(algorithm="provocative", n_i=89.0, steps=0.0, ms=0.52)],
    [shot(algorithm="naive", n_i=100000.0, steps=0.0, hit=123456, ms=123.45),
     shot(algorithm="voronoi", backend="numpy", n_i=99999.0, steps=99999.0, hit=-1, ms=99.99)],
    [shot(algorithm="naive", n_i=2000000.0, steps=0.0, hit=999999, ms=12345.6)],
])
def test_every_cell_of_the_shot_table_fits_the_default_sidebar(panels, results):
    layout = Layout()
    panels.shot_rows(layout, results)
    labels = layout.widths(SIDEBAR - MARGINS)
    for text, icon, width in labels:
        assert text_px(text) + PAD + (ICON if icon != "NONE" else 0) <= width, (text, round(text_px(text)), round(width))
    names = [t for t, icon, _ in labels if icon != "NONE"]
    assert names == [panels.named(r) for r in results]  # every name whole, on a line of its own
    cells = [(t, w) for t, icon, w in labels if icon == "NONE"]
    assert len(cells) == 4 * (len(results) + 1)
    rows = [cells[i:i + 4] for i in range(0, len(cells), 4)]
    assert [t for t, _ in rows[0]] == ["N_I", "steps", "hit", "ms"]
    for line in rows[1:]:  # each value under its heading, as wide as it
        assert [w for _, w in line] == pytest.approx([w for _, w in rows[0]])
    for r, line in zip(results, rows[1:]):
        assert line[2][0] == (str(r.hit) if r.hit >= 0 else "miss")
