"""Reproduction of the paper's section 5.3: Tables 3 to 6 side by side, and what Tables 1 and 2 claim.

Tables 3 to 6 (values in ``paper_tables.toml``): one row per (c, n) of the paper, including the rows
its copy lacks (paper values null), 10^6 rays per row by default, ``volume`` origins, the paper's
Poisson scenes with fixed n, r = 1; a table whose algorithm is not registered is skipped with a line.
Extras, each a resumable sweep in its own subfolder of DIR: ``protocol/`` (which origin model and
mailbox setting reproduces the paper best), ``ablations/`` (one effect switched at a time),
``growth/`` (Tables 1 and 2: log-log slopes in n) and ``accuracy/`` (what accuracy costs in time).

Invariant: every table and extra is run as a sweep (:func:`execute.run_sweep`) into DIR, so a re-run
resumes.  Each extra in full: docs/sweep.md.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

try:
    import tomllib
except ImportError:  # pragma: no cover
    tomllib = None

import numpy as np

from ..accelerator import ALGORITHMS
from .execute import run_sweep
from .spec import DEFAULT_METRICS, Cell, Spec, canonical
from .store import Store, atomic_write_text

TABLES_FILE = Path(__file__).with_name("paper_tables.toml")
PAPER_C = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
PROTOCOL = {"origins": "volume", "grid": {"mailbox": False}}  # see the protocol study in the report
ROW_SECONDS = {"cap": None}  # wall-time cap of every cell of a run (set by run_paper; capped rows say so)


def paper_tables() -> dict[int, dict]:
    """Tables 3 to 6: title, algorithm, options, c, n, theory {c: [lo, hi]}, rows {(c, n): (N_I, M)}."""
    data = tomllib.loads(TABLES_FILE.read_text(encoding="utf-8"))
    out = {}
    for key, t in data.items():
        k = int(key.replace("table", ""))
        out[k] = {"title": t["title"], "algorithm": t["algorithm"], "options": dict(t["options"]),
                  "c": [float(c) for c in t["c"]], "n": [int(n) for n in t["n"]],
                  "theory": {float(c): tuple(v) for c, v in t["theory"].items()},
                  "rows": {(float(c), int(n)): (float(ni), float(m)) for c, n, ni, m in t["rows"]}}
    return out


def table_origins(algorithm: str) -> str:
    """The origin model of the tables: uniform in the cube (``volume``) where the algorithm answers
    such rays, else its own default (ray coherence: rays from the eye, the protocol closest to Table 4;
    it answers rays leaving sphere surfaces too)."""
    return PROTOCOL["origins"] if accepts(algorithm, PROTOCOL["origins"]) else ALGORITHMS[algorithm].DEFAULT_ORIGINS


def accepts(algorithm: str, origins: str) -> bool:
    """Whether ``algorithm`` answers rays of origin model ``origins`` (its declared ``ORIGINS``)."""
    return origins in ALGORITHMS[algorithm].ORIGINS


def adapt_options(algorithm: str, options: dict) -> tuple[dict, list[str]]:
    """The options of the paper's protocol that ``algorithm`` has; a note for each it lacks."""
    known = ALGORITHMS[algorithm].all_options()
    kept = {k: v for k, v in options.items() if k in known}
    notes = [f"{algorithm} has no option {k!r} (the paper's {k} = {v}); ran with its default (known: {', '.join(known)})"
             for k, v in options.items() if k not in known]
    return kept, notes


def table_cells(tables, cs, ns, rays, target_ci, seed, notes) -> list[Cell]:
    spec_tables = paper_tables()
    cells = []
    for k in tables:
        t = spec_tables[k]
        alg = t["algorithm"]
        if alg not in ALGORITHMS:
            notes.append(f"Table {k} skipped: algorithm {alg!r} is not registered yet (its module has not landed)")
            continue
        opts, why = adapt_options(alg, {**t["options"], **PROTOCOL.get(alg, {})})
        notes += [f"Table {k}: {w}" for w in why]
        for c in cs or t["c"]:
            for n in ns or t["n"]:
                paper = t["rows"].get((float(c), int(n)))
                th = t["theory"].get(float(c))
                meta = {"table": k, "paper_N_I": paper[0] if paper else None, "paper_M_MB": paper[1] if paper else None,
                        "paper_theory_lo": th[0] if th else None, "paper_theory_hi": th[1] if th else None}
                cells.append(_cell(alg, opts, c, n, seed, table_origins(alg), rays, target_ci, meta))
    return cells


def _cell(alg, opts, c, n, seed, origins, rays, target_ci=None, meta=None, metrics=DEFAULT_METRICS, scene=None):
    sc = scene or {"kind": "poisson", "c": float(c), "rho": None, "n": int(n), "count": "fixed", "free_eye": False,
                   "radii": [1.0], "proportions": None, "eye": None, "case": None, "seed": int(seed)}
    ry = {"origins": origins, "count": None if target_ci else int(rays), "target_ci": target_ci,
          "max_count": int(rays) if target_ci else None, "batch": 65536 if rays > 65536 else max(1, int(rays) // 4)}
    if ROW_SECONDS["cap"]:
        ry["max_seconds"] = float(ROW_SECONDS["cap"])
    return Cell(sc, ry, alg, dict(opts), tuple(metrics), dict(meta or {}))


def _spec(name: str, cells: list[Cell], skipped: list[str]) -> Spec:
    text = canonical({"paper": name, "cells": [c.key for c in cells]})
    return Spec({"sweep": {"name": name}}, f"paper:{name}", text, cells, skipped)


def _run(out, name, cells, workers, progress, notes=None) -> list[dict]:  # noqa: D103
    if not cells:
        return []
    return run_sweep(_spec(name, cells, []), out, workers=workers, progress=progress, report=False,
                     note=(notes.append if notes is not None else (lambda s: None)))


def run_paper(out, *, tables=(3, 4, 5, 6), cs=None, ns=None, rays=None, target_ci=None, quick=False, workers=None,
              seed=1, extras=True, progress=None, max_row_seconds=None) -> str:
    """Run the reproduction into ``out``; returns the side-by-side text (also in report.md).
    ``max_row_seconds`` caps each cell's wall time (default 180 s, quick 10 s; 0: no cap): an
    algorithm too slow for 10^6 rays gives a row with fewer rays, flagged ``time_capped``."""
    out = Path(out)
    cap = (10.0 if quick else 180.0) if max_row_seconds is None else float(max_row_seconds)
    ROW_SECONDS["cap"] = cap or None
    notes: list[str] = []
    if quick:
        cs = cs or [0.5, 10.0, 50.0]
        ns = ns or [10000, 20000]
    rays = int(rays or (10000 if quick else 1_000_000))
    t0 = time.perf_counter()
    cells = table_cells(tables, cs, ns, rays, target_ci, seed, notes)
    rows = run_sweep(_spec("paper-tables", cells, notes), out, workers=workers, progress=progress, report=False,
                     note=lambda s: None)
    for r in rows:
        r["ratio_N_I"] = r["N_I_mean"] / r["paper_N_I"] if r.get("paper_N_I") else None
        r["ratio_M"] = r["memory_mb"] / r["paper_M_MB"] if r.get("paper_M_MB") else None
    Store(out).write_results(rows)
    tables_s = time.perf_counter() - t0
    sections = {}
    if extras:
        from . import paper_extras as ex
        small = quick
        sections["protocol"] = ex.protocol(out / "protocol", rows, seed, small, workers, progress)
        sections["ablations"] = ex.ablations(out / "ablations", seed, small, workers, progress)
        sections["growth"] = ex.growth(out / "growth", seed, small, workers, progress)
        sections["accuracy"] = ex.accuracy(out / "accuracy", seed, small, workers, progress)
    text = side_by_side(rows)
    from .paper_report import write_paper_report
    write_paper_report(out, rows, notes, sections, {"rays": rays, "quick": quick, "tables_s": tables_s,
                                                     "total_s": time.perf_counter() - t0, "target_ci": target_ci,
                                                     "cap": cap})
    capped = [r for r in rows if r.get("time_capped")]
    if capped:
        notes.append(f"{len(capped)} rows stopped at the {cap:g} s cap per row, with fewer rays than asked (marked *): "
                     + ", ".join(sorted({r['algorithm'] for r in capped})))
    return "\n".join(notes + ["", text, "", f"tables: {tables_s:.0f} s; total {time.perf_counter() - t0:.0f} s; "
                              f"report: {out / 'report.md'}"])


def side_by_side(rows: list[dict]) -> str:
    """Plain text: per table, paper N_I, ours +- 95 %, ratio, paper M, ours M, ratio."""
    from .report import fmt
    lines = []
    for k in sorted({r["table"] for r in rows}):
        rs = [r for r in rows if r["table"] == k]
        lines.append(f"Table {k}: {rs[0]['algorithm']} ({', '.join(f'{a}={b}' for a, b in rs[0]['set_options'].items())}), "
                     f"origins {rs[0]['origins']}, {rs[0]['provenance']['rays']['count'] or rs[0]['provenance']['rays']['max_count']} rays per row")
        head = (f"{'c [%]':>6} {'n':>7} {'paper N_I':>9} {'ours N_I +- 95%':>19} {'ratio':>6} {'paper M':>8} {'ours M':>8} "
                f"{'ratio':>6} {'rays':>8} {'wall [s]':>8}")
        lines += [head, "-" * len(head)]
        for r in rs:
            ours = f"{r['N_I_mean']:.4g} +- {r['N_I_ci95']:.2g}" + ("*" if r.get("time_capped") else "")
            lines.append(f"{r['c']:>6g} {r['n']:>7d} {fmt(r.get('paper_N_I'), '.4g'):>9} {ours:>19} "
                         f"{fmt(r.get('ratio_N_I'), '.3f'):>6} {fmt(r.get('paper_M_MB'), '.3g'):>8} "
                         f"{r['memory_mb']:>8.3g} {fmt(r.get('ratio_M'), '.3f'):>6} {r['rays']:>8d} "
                         f"{r['provenance']['timings']['wall_s']:>8.1f}")
        lines.append("")
    return "\n".join(lines)


def log_slope(x, y) -> float | None:
    """Least-squares slope of log y against log x (None with fewer than two positive points)."""
    pts = [(a, b) for a, b in zip(x, y) if a and b and a > 0 and b > 0 and math.isfinite(b)]
    if len(pts) < 2:
        return None
    lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(lx, ly, 1)[0])
