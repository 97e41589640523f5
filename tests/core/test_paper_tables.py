"""The paper's values the sweep prints beside ours are the paper's: checked against the copy in
shared/paper (beside the repository, as on every machine of the project; skipped where absent)."""
import re
from pathlib import Path

import pytest

from raycomplex_addon.core.sweep.paper import paper_tables

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT.parent / "shared" / "paper" / "ray-shooting-complexity.md"
HEADINGS = {3: "REGULAR SPACE PARTITIONING", 4: "RAY COHERENCE", 5: "RAY CLASSIFICATION", 6: "VORONOI-DIAGRAM"}
ROW = re.compile(r"^\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|\s*\[([\d.]+),\s*([\d.]+)\]\s*\|\s*(\d+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|$")


def parse(text: str) -> dict[int, dict]:
    out, current = {}, None
    for line in text.splitlines():
        for k, head in HEADINGS.items():
            if line.startswith(f"**{head}"):
                current = out.setdefault(k, {"rows": {}, "theory": {}})
        m = ROW.match(line.strip())
        if m and current is not None:
            c, _, lo, hi, n, ni, mb = m.groups()
            current["rows"][(float(c), int(n))] = (float(ni), float(mb))
            current["theory"][float(c)] = (float(lo), float(hi))
    return out


@pytest.mark.skipif(not PAPER.exists(), reason=f"the paper's copy is not at {PAPER}")
def test_transcribed_tables_match_the_papers_copy():
    ours, theirs = paper_tables(), parse(PAPER.read_text(encoding="utf-8"))
    assert set(theirs) == {3, 4, 5, 6}
    for k, table in theirs.items():
        assert ours[k]["rows"] == table["rows"], f"Table {k} rows differ"
        assert ours[k]["theory"] == table["theory"], f"Table {k} theory intervals differ"
        # every row of the copy is a row we run; the rows the copy lacks are run too
        assert {c for c, _ in table["rows"]} <= set(ours[k]["c"]) and {n for _, n in table["rows"]} <= set(ours[k]["n"])
    assert {2.0, 20.0} <= set(ours[3]["c"])
