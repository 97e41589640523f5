"""Reproduction of the paper's section 5.3: Tables 3 to 6 side by side, and what Tables 1 and 2 claim.

Tables 3 to 6 (values in ``paper_tables.toml``): one row per (c, n) of the paper, including the rows
its copy lacks (paper values null), 10^6 rays per row by default, ``volume`` origins, the paper's
Poisson scenes with fixed n, r = 1; a table whose algorithm is not registered is skipped with a line.
Every row is run under each protocol the table declares (``paper_tables.toml``; rows carry a
``protocol`` key); the best-matching protocol's effects, switched one at a time, run into ``protocol/``
(:func:`protocol_study`, :mod:`paper_protocol`).  Extras, each a resumable sweep in its own subfolder
of DIR: ``ablations/`` (one effect switched at a time on the unbounded scene), ``growth/`` (Tables 1
and 2: log-log slopes in n) and ``accuracy/`` (what accuracy costs in time).

Invariant: every table and extra is run as a sweep (:func:`execute.run_sweep`) into DIR, so a re-run
resumes.  With ``workers`` None or 1 all of them run in this process on one
:class:`~.runner.Runner` (:func:`paper_cells.one_runner`): a structure the tables built is reused by
the extras (a full run's accuracy extra answers on Table 5's ray classification at c = 10 %,
n = 20000), and the kernels (parallel over rays on every core) are compiled or loaded once;
``workers`` K > 1 runs each sweep on a pool of K processes instead.  --quick with ``workers`` None
on two cores or more runs its extras in a second process (a "lane", :func:`lane_of`) while the
tables run: their scenes and options share no structure with the tables' (n <= 5000 against
10000 and 20000), so nothing is built twice, and the single-core builds of one lane overlap the
other's.  Each extra in full: docs/sweep.md.
"""
from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from pathlib import Path

from ..accelerator import ALGORITHMS
from . import paper_extras as ex
from . import paper_protocol as pp
from .execute import run_sweep
from .paper_cells import TABLES_FILE, one_runner, paper_cell, paper_spec, paper_tables, run_cells, shared_runner
from .runner import Runner
from .store import Store, atomic_write_text, code_version

UNBOUNDED_RAYS = 20000  # rays of the unbounded-scene column per (c, options); quick: QUICK_UNBOUNDED_RAYS
QUICK_UNBOUNDED_RAYS = 2000  # +- 5 % at c = 0.5 %; chosen when the walks were NumPy (~5 ms a ray there), now compiled
QUICK_PROTOCOL_RAYS = 2000  # rays per row of a protocol other than the default and per effect row (--quick)
QUICK_CS, QUICK_NS = (0.5, 10.0, 50.0), (10000, 20000)  # --quick's rows of every table
EFFECT_RAYS = 100000  # at most, per effect row of a full run


def table_cells(tables, cs, ns, rays, target_ci, seed, notes, max_seconds=None, quick=False) -> list:
    """The cells of Tables ``tables`` (rows (c, n) of ``cs`` x ``ns``, default the paper's), one per row
    and declared protocol (``paper_tables.toml``; meta ``protocol``), each with the paper's values in its
    meta; a note in ``notes`` per skipped table or missing option.  ``quick``: protocols other than the
    default run only on the rows of one n (the one with the most paper values, ties the smallest), those
    marked ``quick = false`` not at all, with QUICK_PROTOCOL_RAYS rays."""
    spec_tables = paper_tables()
    cells, keys = [], {}
    for k in tables:
        t = spec_tables[k]
        alg = t["algorithm"]
        if alg not in ALGORITHMS:
            notes.append(f"Table {k} skipped: algorithm {alg!r} is not registered yet (its module has not landed)")
            continue
        settings, why = pp.protocol_settings(t)
        notes += [f"Table {k}: {w}" for w in why]
        row_cs, row_ns = cs or t["c"], ns or t["n"]
        # --quick: the other protocols on the n with the most paper values (ties: the smallest n)
        quick_n = min(row_ns, key=lambda n: (-sum((float(c), int(n)) in t["rows"] for c in row_cs), n))
        for c in row_cs:
            for n in row_ns:
                paper = t["rows"].get((float(c), int(n)))
                th = t["theory"].get(float(c))
                meta = {"table": k, "paper_N_I": paper[0] if paper else None, "paper_M_MB": paper[1] if paper else None,
                        "paper_theory_lo": th[0] if th else None, "paper_theory_hi": th[1] if th else None}
                for name, (origins, opts, _) in settings.items():
                    m, ci = rays, target_ci
                    if name != pp.DEFAULT and quick:
                        if n != quick_n or not t["protocols"][name]["quick"]:
                            continue
                        m, ci = min(rays, QUICK_PROTOCOL_RAYS), None
                    cell = paper_cell(alg, opts, c, n, seed, origins, m, ci, {**meta, "protocol": name},
                                      max_seconds=max_seconds)
                    if cell.key in keys:
                        raise ValueError(f"{TABLES_FILE.name}: table {k}'s protocols {keys[cell.key]} and {name} are the "
                                         "same measurement (same origins and options)")
                    keys[cell.key] = name
                    cells.append(cell)
    return cells


def effect_cells(k, table, best, base_rows, rays, seed, max_seconds=None, quick=False) -> tuple[list, list[str]]:
    """Table ``k``'s declared effects switched one at a time from protocol ``best``, on the (c, n) of
    ``base_rows`` (its rows), ``rays`` rays each (``quick``: not those marked ``quick = false``); and a
    note per effect that switches nothing or is left out."""
    alg = table["algorithm"]
    settings, _ = pp.protocol_settings(table)
    origins, opts, _ = settings[best]
    cells, notes = [], []
    for name, e in table["effects"].items():
        if quick and not e.get("quick", True):
            notes.append(f"Table {k}: effect {name} not run by --quick (quick = false in {TABLES_FILE.name})")
            continue
        got = pp.switched(alg, origins, opts, e)
        if got is None:
            notes.append(f"Table {k}: effect {name} switches nothing from {best} ({alg} lacks its options)")
            continue
        what = pp.what_switched(alg, (origins, opts), got)
        for r in base_rows:
            meta = {"table": k, "paper_N_I": r.get("paper_N_I"), "protocol": f"{best}:{name}", "effect_name": name,
                    "effect": e["effect"], "switched": what, "base_protocol": best}
            cells.append(paper_cell(alg, got[1], r["c"], r["n"], seed, got[0], rays, meta=meta, max_seconds=max_seconds))
    return cells, notes


UNBOUNDED_FILE = "unbounded.json"  # DIR's unbounded column by cell, rays, seed and code: a re-run measures it once


def unbounded_column(out, rows, rays, seed) -> None:
    """:func:`..measure.unbounded.paper_column` on ``rows``, kept in DIR/unbounded.json: a row whose
    (cell, rays, seed, code version) is there takes its values from it, the others are measured and added."""
    from ..measure.unbounded import paper_column

    path = Path(out) / UNBOUNDED_FILE
    kept = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    stamp = code_version()  # other code: measured again, as the sweep's cells are
    key = {id(r): f"{r['cell']}:{rays}:{seed}:{stamp}" for r in rows}
    todo = [r for r in rows if key[id(r)] not in kept]
    if todo:
        paper_column(todo, rays=rays, seed=seed)
        kept.update({key[id(r)]: [r["unbounded_N_I"], r["unbounded_ci95"]] for r in todo if r.get("unbounded_N_I") is not None})
        kept.update({key[id(r)]: None for r in todo if r.get("unbounded_N_I") is None})  # the algorithm needs walls
        atomic_write_text(path, json.dumps(kept, indent=1, sort_keys=True))
    for r in rows:
        if kept.get(key[id(r)]):
            r["unbounded_N_I"], r["unbounded_ci95"] = kept[key[id(r)]]


def _ratios(rows) -> None:
    for r in rows:
        r["ratio_N_I"] = r["N_I_mean"] / r["paper_N_I"] if r.get("paper_N_I") and r.get("N_I_mean") else None
        r["ratio_M"] = r["memory_mb"] / r["paper_M_MB"] if r.get("paper_M_MB") and r.get("memory_mb") else None


def protocol_study(out, rows, rays, quick, seed, cap, workers, progress, notes, unbounded_rays, earlier=None) -> dict:
    """Per table: the best-matching protocol of ``rows`` (the tables' cells, every protocol), its
    effects run one at a time into ``out``/protocol (a resumable sweep; ``quick``: one row, the median c
    of those with a paper value, QUICK_PROTOCOL_RAYS rays; else every row of the best protocol,
    at most EFFECT_RAYS rays), the finite scene's unbounded column of those rows (``unbounded_rays``;
    0: none), and the report's section.  Appends the effect rows to ``rows``;
    returns {table: {best, summary, summaries, text}}.  ``earlier``: the effect cells of the tables
    studied before (in the same sweep folder; this call's are appended to it)."""
    spec_tables, found = paper_tables(), {}
    for k in sorted({r["table"] for r in rows}):
        by = {}
        for r in rows:
            if r["table"] == k and not r.get("effect_name"):
                by.setdefault(r.get("protocol", pp.DEFAULT), []).append(r)
        found[k] = {"by": pp.common_rows(by)}
        found[k]["best"] = pp.best_protocol(found[k]["by"])
    cells = []
    for k, f in found.items():
        base = sorted(f["by"][f["best"]], key=lambda r: (r["n"], r["c"]))
        if quick:
            withp = [r for r in base if r.get("paper_N_I")] or base
            withp = sorted((r for r in withp if r["n"] == min(q["n"] for q in withp)), key=lambda r: r["c"])
            base = [withp[(len(withp) - 1) // 2]] if withp else []
        if unbounded_rays and f["best"] != pp.DEFAULT:  # the default's rows have their column already
            unbounded_column(out, base, unbounded_rays, seed)
        more, why = effect_cells(k, spec_tables[k], f["best"], base, min(rays, QUICK_PROTOCOL_RAYS if quick else EFFECT_RAYS),
                                 seed, cap or None, quick)
        cells += more
        notes += why
    spec_cells = None
    if earlier is not None:
        earlier += cells
        spec_cells = list(earlier)
    eff = run_cells(out / "protocol", "protocol-effects", cells, workers, progress, spec_cells=spec_cells)
    _ratios(eff)
    rows += eff
    sections = {}
    for k, f in found.items():
        t = spec_tables[k]
        settings, _ = pp.protocol_settings(t)
        mine = [r for r in eff if r["table"] == k]
        decomp = pp.decomposition(f["by"][f["best"]], mine, t["effects"])
        sections[k] = {"best": f["best"], "summary": pp.summary(f["by"][f["best"]]),
                       "summaries": {p: pp.summary(rs) for p, rs in f["by"].items()}, "decomposition": decomp,
                       "text": pp.section_text(k, t["algorithm"], settings, f["by"], f["best"], decomp, t["effects"])}
    return sections


def run_paper(out, *, tables=(3, 4, 5, 6), cs=None, ns=None, rays=None, target_ci=None, quick=False, workers=None,
              seed=1, extras=True, progress=None, max_row_seconds=None, unbounded=True, lanes=None) -> str:
    """Run the reproduction into ``out``; returns the side-by-side text (also in report.md).
    ``workers`` None or 1: every sweep in this process on one shared runner (module docstring); K > 1:
    each sweep on a pool of K processes.  ``lanes`` (default: LANES for --quick with ``workers`` None
    on two cores or more outside Blender, else 1): 2 runs the extras in a second process meanwhile.
    ``max_row_seconds`` caps each cell's wall time (default 180 s, quick 10 s; 0: no cap): an
    algorithm too slow for 10^6 rays gives a row with fewer rays, flagged ``time_capped``.  ``unbounded``:
    each row of an algorithm that runs on the unbounded scene gains its N_I there (column "unbounded")."""
    if lanes is None:
        lanes = LANES if quick and workers is None and (os.cpu_count() or 1) >= 2 and "bpy" not in sys.modules else 1
    if workers in (None, 1):
        with one_runner(paper_runner()):
            return _run_paper(out, tables, cs, ns, rays, target_ci, quick, 1, seed, extras, progress,
                              max_row_seconds, unbounded, lanes)
    return _run_paper(out, tables, cs, ns, rays, target_ci, quick, workers, seed, extras, progress, max_row_seconds,
                      unbounded, 1)


PAPER_STRUCTURES = 256  # a table's structures, kept for its effect rows (the cache's bytes bound them first)
# bytes the paper runner's structures may hold, their compiled copies included (measure.cache.held_bytes;
# it was 1 GiB of memory_bytes alone, with up to 2.5 times more held beside them)
PAPER_CACHE_BYTES = 2 << 30
LANES = 2  # processes of a default --quick run: the tables (and their protocol study) in this one, the extras in a second


def paper_runner() -> Runner:
    """The runner of a one-process paper run (tables and extras): a table's structures kept for its
    effect rows, bounded by the bytes they hold."""
    return Runner(max_structures=PAPER_STRUCTURES, max_scenes=8, cache_bytes=PAPER_CACHE_BYTES)


def run_extras(out, seed, quick, workers, progress, cap, plots=True) -> dict:
    """The extras, each a resumable sweep in its own subfolder of ``out`` (:mod:`paper_extras`):
    {ablations, growth, accuracy: section}; ``plots``: and their plot (the accuracy's).  ``workers``
    1 (a lane): on one runner of its own, which shares nothing with the tables' (other scenes)."""
    out = Path(out)
    each = {"max_seconds": cap or None}

    def run():
        return {"ablations": ex.ablations(out / "ablations", seed, quick, workers, progress, **each),
                "growth": ex.growth(out / "growth", seed, quick, workers, progress, **each),
                "accuracy": ex.accuracy(out / "accuracy", seed, quick, workers, progress, **each)}
    if shared_runner() is None and workers == 1:
        with one_runner(paper_runner()):
            sections = run()
    else:
        sections = run()
    if plots:
        from .paper_report import plot_extras
        plot_extras(out, sections)
    return sections


def _run_paper(out, tables, cs, ns, rays, target_ci, quick, workers, seed, extras, progress, max_row_seconds,
               unbounded, lanes=1) -> str:
    out = Path(out)
    cap = (10.0 if quick else 180.0) if max_row_seconds is None else float(max_row_seconds)
    notes: list[str] = []
    if quick:
        cs = cs or list(QUICK_CS)
        ns = ns or list(QUICK_NS)
    rays = int(rays or (10000 if quick else 1_000_000))
    t0 = time.perf_counter()
    if shared_runner() is not None:  # an effect row that shoots a table row's first rays on its structure is its prefix
        shared_runner().prefix_counts = (min(rays, QUICK_PROTOCOL_RAYS if quick else EFFECT_RAYS),)
    from .paper_report import plot_tables, write_paper_report
    # the extras share no scene or structure with the tables: with lanes, on the other core meanwhile
    with lane_of(extras and lanes > 1, run_extras, out, seed, quick, 1, None, cap, True) as lane:
        cells = table_cells(tables, cs, ns, rays, target_ci, seed, notes, cap or None, quick)
        spec = paper_spec("paper-tables", cells, notes)
        m = min(rays, QUICK_UNBOUNDED_RAYS if quick else UNBOUNDED_RAYS) if unbounded else 0
        if unbounded:
            notes.append(f"unbounded N_I: {m} rays from free space per (c, options) on the unbounded scene "
                         "(core/measure/unbounded.py)")
        rows, effect_rows, protocols, effects = [], [], {}, []
        # table by table, its effect rows right after its rows, while the structures they share are kept
        for k in sorted({c.meta["table"] for c in cells}) or [None]:
            rk = run_sweep(spec, out, workers=workers, runner=shared_runner(), progress=progress, report=False,
                           cells=[c for c in cells if c.meta["table"] == k], note=lambda s: None)
            _ratios(rk)
            if unbounded:  # the finite-scene effect as a measured difference, row by row
                unbounded_column(out, [r for r in rk if r.get("protocol") == pp.DEFAULT], m, seed)
            rows += rk
            more = list(rk)
            protocols.update(protocol_study(out, more, rays, quick, seed, cap, workers, progress, notes, m, effects))
            effect_rows += more[len(rk):]
        rows += effect_rows
        Store(out).write_results(rows)
        tables_s = time.perf_counter() - t0
        table_plots = plot_tables(out, rows)  # while the lane, if any, still runs the extras
        if lane is not None:
            sections = lane.result()
            notes.append("extras (ablations, growth, accuracy) ran in a second process beside the tables "
                         "(sweep.paper.lane_of); they share no structure with them")
        else:
            sections = run_extras(out, seed, quick, workers, progress, cap) if extras else {}
    text = side_by_side(rows, protocols)
    write_paper_report(out, rows, notes, sections, protocols, {"rays": rays, "quick": quick, "tables_s": tables_s,
                                                     "total_s": time.perf_counter() - t0, "target_ci": target_ci,
                                                     "cap": cap}, table_plots)
    capped = [r for r in rows if r.get("time_capped")]
    if capped:
        notes.append(f"{len(capped)} rows stopped at the {cap:g} s cap per row, with fewer rays than asked (marked *): "
                     + ", ".join(sorted({r['algorithm'] for r in capped})))
    return "\n".join(notes + ["", text, "", f"tables: {tables_s:.0f} s; total {time.perf_counter() - t0:.0f} s; "
                              f"report: {out / 'report.md'}"])


@contextlib.contextmanager
def lane_of(on: bool, fn, *args):
    """``on``: ``fn(*args)`` in a spawned process (spawn, not fork: this process may already run
    kernel threads), as a future; the block's end waits for the process, an error in the block
    kills it.  Off: None (the caller runs ``fn`` itself)."""
    if not on:
        yield None
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from .execute import die_with_parent
    pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=die_with_parent)
    try:
        yield pool.submit(fn, *args)
    except BaseException:
        for proc in list((getattr(pool, "_processes", None) or {}).values()):  # no public kill
            proc.kill()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _unbounded(r: dict) -> str:
    """The row's N_I on the unbounded scene (measure/unbounded.py), '-' for an algorithm that needs a finite one."""
    if r.get("unbounded_N_I") is None:
        return "-"
    return f"{r['unbounded_N_I']:.4g} +- {r['unbounded_ci95']:.2g}"


def _verdict_line(s: dict) -> str:
    """One line on a protocol's summary (:func:`paper_protocol.summary`) against the issue's rule."""
    if s["reproduces"]:  # on the rows compared: --quick's few rows can pick a protocol a full run refutes
        return f"reproduces the paper on the {s['rows']} rows compared"
    lo, hi = pp.ROW_RANGE
    if pp.MEDIAN_RANGE[0] <= s["median"] <= pp.MEDIAN_RANGE[1]:
        return (f"does not reproduce the paper ({s['outside']} of {s['rows']} rows outside [{lo}, {hi}]; unexplained "
                f"spread max / min {s['hi'] / s['lo']:.3f})")
    return f"does not reproduce the paper (unexplained factor {1 / s['median']:.3f} on N_I, paper / ours)"


def side_by_side(rows: list[dict], protocols: dict | None = None) -> str:
    """Plain text: per table, the default protocol's rows (paper N_I, ours +- 95 %, ratio, paper M, ours M,
    ratio), then each protocol's median ratio and the best-matching one's (``protocols``: from
    :func:`protocol_study`)."""
    from .report import fmt
    lines = []
    for k in sorted({r["table"] for r in rows}):
        rs = [r for r in rows if r["table"] == k and r.get("protocol", pp.DEFAULT) == pp.DEFAULT]
        opts = ", ".join(f"{a}={b}" for a, b in rs[0]["set_options"].items())
        lines.append(f"Table {k}: {rs[0]['algorithm']}{f' ({opts})' if opts else ''}, "
                     f"origins {rs[0]['origins']}, {rs[0]['provenance']['rays']['count'] or rs[0]['provenance']['rays']['max_count']} rays per row"
                     " (protocol default)")
        head = (f"{'c [%]':>6} {'n':>7} {'paper N_I':>9} {'ours N_I +- 95%':>19} {'ratio':>6} {'paper M':>8} {'ours M':>8} "
                f"{'ratio':>6} {'rays':>8} {'wall [s]':>8} {'unbounded N_I +- 95%':>21}")
        lines += [head, "-" * len(head)]
        for r in rs:
            ours = f"{r['N_I_mean']:.4g} +- {r['N_I_ci95']:.2g}" + ("*" if r.get("time_capped") else "")
            lines.append(f"{r['c']:>6g} {r['n']:>7d} {fmt(r.get('paper_N_I'), '.4g'):>9} {ours:>19} "
                         f"{fmt(r.get('ratio_N_I'), '.3f'):>6} {fmt(r.get('paper_M_MB'), '.3g'):>8} "
                         f"{r['memory_mb']:>8.3g} {fmt(r.get('ratio_M'), '.3f'):>6} {r['rays']:>8d} "
                         f"{r['provenance']['timings']['wall_s']:>8.1f} {_unbounded(r):>21}")
        p = (protocols or {}).get(k)
        if p:
            for name, s in p["summaries"].items():
                lines.append(f"  protocol {name}: " + ("no row with a paper value" if not s["rows"] else
                             f"median ratio {s['median']:.3f} ({s['lo']:.3f} to {s['hi']:.3f}, {s['rows']} rows)"))
            s = p["summary"]
            verdict = "" if not s["rows"] else " - " + _verdict_line(s)
            lines.append(f"  best-matching protocol: {p['best']}" + ("" if not s["rows"] else
                         f", ratio {s['median']:.3f} (median; {s['lo']:.3f} to {s['hi']:.3f}){verdict}"))
        lines.append("")
    return "\n".join(lines)
