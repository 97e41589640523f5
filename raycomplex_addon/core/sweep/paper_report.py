"""report.md and plots of the paper reproduction (:mod:`paper`)."""
from __future__ import annotations

from pathlib import Path

from .report import fmt, md_table, plot_accuracy, plot_vs_n
from .store import atomic_write_text

COLUMNS = [("c", "c [%]", ".3g"), ("n", "n", "d"),
           (lambda r: None if r.get("paper_theory_lo") is None else f"[{r['paper_theory_lo']:g}, {r['paper_theory_hi']:g}]", "paper E[N_I] (theory)", "s"),
           ("paper_N_I", "paper N_I", ".4g"),
           (lambda r: f"{r['N_I_mean']:.4g} +- {r['N_I_ci95']:.2g}" + (" *" if r.get("time_capped") else ""), "ours N_I +- 95 %", "s"),
           ("ratio_N_I", "ratio", ".3f"),
           (lambda r: None if r.get("unbounded_N_I") is None else f"{r['unbounded_N_I']:.4g} +- {r['unbounded_ci95']:.2g}",
            "unbounded N_I +- 95 %", "s"),
           ("paper_M_MB", "paper M [MB]", ".3g"), ("memory_mb", "ours M [MB]", ".3g"),
           ("ratio_M", "ratio", ".3f"), ("hit_rate", "hit rate", ".3f"), ("build_s", "build [s]", ".3g"),
           ("query_s", "query [s]", ".3g"), ("rays", "rays", "d")]


def plot_tables(out, rows) -> dict[int, list[str]]:
    """Per table, its default protocol's plots of N_I and memory against n, drawn into ``out``/plots;
    returns {table: the report's image lines}."""
    plots, made = Path(out) / "plots", {}
    rows = [r for r in rows if r.get("protocol", "default") == "default"]
    for k in sorted({r["table"] for r in rows}):
        rs, lines = [r for r in rows if r["table"] == k], []
        if plot_vs_n(rs, plots / f"table{k}_n_i.png", "N_I_mean", "N_I", "N_I_ci95", f"Table {k}: N_I against n (dotted: paper)"):
            lines += ["", f"![Table {k} N_I](plots/table{k}_n_i.png)"]
        if plot_vs_n(rs, plots / f"table{k}_memory.png", "memory_mb", "M [MB]", None, f"Table {k}: memory against n (dotted: paper)"):
            lines += ["", f"![Table {k} memory](plots/table{k}_memory.png)"]
        made[k] = lines
    return made


def plot_extras(out, sections) -> None:
    """The extras' plot: the accuracy section's trajectories (``out``/plots/accuracy_vs_time.png)."""
    acc = sections.get("accuracy")
    if acc:
        plot_accuracy([r for r in acc["rows"] if r.get("target_ci")], Path(out) / "plots" / "accuracy_vs_time.png")


def write_paper_report(out, rows, notes, sections, protocols, info, table_plots=None) -> None:
    """report.md: per table its default protocol's rows and plots (``table_plots``: from
    :func:`plot_tables`, else drawn here), then its protocol section (``protocols[k]["text"]``,
    :func:`.paper.protocol_study`), then the extras' ``sections`` (their plot: :func:`plot_extras`)."""
    out = Path(out)
    if table_plots is None:
        table_plots = plot_tables(out, rows)
    rows = [r for r in rows if r.get("protocol", "default") == "default"]
    lines = ["# Reproduction of the paper's Tables 3 to 6", "",
             f"{info['rays']} rays per row{' (target relative half-width ' + str(info['target_ci']) + ')' if info.get('target_ci') else ''}; "
             f"{'quick run (reduced rows); ' if info['quick'] else ''}tables in {info['tables_s']:.0f} s, everything in "
             f"{info['total_s']:.0f} s (wall).",
             "N_I: ray-sphere intersection tests per ray, ours with its 95 % half-width (batch means over the rays, "
             "core/measure/stats.py). M: the structure's arrays in MB (2^20 bytes). ratio = ours / paper. Paper values are "
             "null where its copy has none (c = 2 % and 20 %, Table 3 n = 10000 at c >= 1 %): those rows are ours alone.",
             "Scenes: fixed count n, r = 1, centres uniform in a cube (section 5); rays: origins uniform in the cube "
             "(`volume`), directions uniform; one scene and one ray set per row (seed in results.json).",
             f"Rows marked * stopped at the wall-time cap of {info.get('cap') or 0:g} s per row with fewer rays "
             "(column rays): their algorithm is too slow for the asked count on this machine.", ""]
    lines += [f"- {n}" for n in notes]
    for k in sorted({r["table"] for r in rows}):
        rs = [r for r in rows if r["table"] == k]
        opts = ", ".join(f"{a} = {b}" for a, b in rs[0]["set_options"].items())
        lines += ["", f"## Table {k}: {rs[0]['algorithm']} ({opts})", "", md_table(rs, COLUMNS)] + table_plots.get(k, [])
        if k in (protocols or {}):
            lines += ["", f"### Table {k}: protocol", "", protocols[k]["text"]]
    for key in ("ablations", "growth", "accuracy"):
        sec = sections.get(key)
        if sec:
            lines += ["", f"## {sec['title']}", "", sec["text"]]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
