"""The Markdown report and the PNG plots of a sweep (matplotlib, imported lazily, Agg backend).

Plots (``plots/``): N_I against n per occupancy and memory against n, one figure per algorithm
(log-log, with the 95 % half-widths as error bars), and the accuracy-versus-time curves (relative
95 % half-width of N_I against query seconds, from each row's trajectory).  Every file is written
atomically (:mod:`store`).
"""
from __future__ import annotations

import io
import math
from collections import defaultdict
from pathlib import Path

from ..measure.loop import label
from .store import atomic_write_bytes, atomic_write_text


def fmt(v, spec: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return format(v, spec) if isinstance(v, (int, float)) else str(v)


def md_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """A Markdown table: columns are (key or callable, header, format)."""
    out = ["| " + " | ".join(h for _, h, _ in columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        cells = []
        for key, _, spec in columns:
            v = key(r) if callable(key) else r.get(key)
            cells.append(fmt(v, spec))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def _opts(r: dict) -> str:
    opts = r.get("set_options", r.get("options")) or {}
    return ", ".join(f"{k}={v}" for k, v in opts.items() if k not in ("workers", "block"))


SWEEP_COLUMNS = [("algorithm", "algorithm", "s"), (_opts, "options", "s"), ("origins", "origins", "s"),
                 ("c", "c [%]", ".3g"), ("n", "n", "d"), ("seed", "seed", "d"), ("rays", "rays", "d"),
                 (lambda r: None if r.get("N_I_mean") is None else f"{r['N_I_mean']:.4g} +- {fmt(r.get('N_I_ci95'), '.2g')}", "N_I (95 %)", "s"),
                 ("hit_rate", "hit rate", ".3f"), ("steps_mean", "steps", ".3g"), ("memory_mb", "M [MB]", ".3g"),
                 ("build_s", "build [s]", ".3g"), ("rays_per_s", "rays/s", ".3g"),
                 (lambda r: (r.get("counters") or {}).get("structure_built"), "built here", "s")]


def sweep_markdown(rows: list[dict], spec) -> str:
    lines = [f"# Sweep {spec.name}", "", f"Spec: `{spec.path}` (sha256 {spec.sha256[:12]}), {len(rows)} cells.",
             "N_I: ray-sphere tests per ray, mean +- 95 % half-width (batch means, core/measure/stats.py); "
             "M: structure memory in MB (2^20 bytes).", ""]
    for line in getattr(spec, "skipped", []):
        lines.append(f"- {line}")
    lines += ["", md_table(rows, SWEEP_COLUMNS), ""]
    traj = [r for r in rows if r.get("target_ci")]
    if traj:
        lines += ["## Accuracy against time", "", accuracy_table(traj), ""]
    lines += ["## Plots", "", "![N_I against n](plots/n_i_vs_n.png)", "", "![memory against n](plots/memory_vs_n.png)", "",
              "![accuracy against time](plots/accuracy_vs_time.png)", ""]
    return "\n".join(lines)


def accuracy_table(rows: list[dict]) -> str:
    """Rays shot, relative 95 % half-width of N_I and query seconds along each row's trajectory."""
    out = []
    for r in rows:
        for m, rel, s in r.get("trajectory") or []:
            out.append({"algorithm": r["algorithm"], "options": _opts(r), "c": r["c"], "n": r["n"],
                        "rays": m, "rel": rel, "seconds": s, "target": r.get("target_ci")})
    return md_table(out, [("algorithm", "algorithm", "s"), ("options", "options", "s"), ("c", "c [%]", ".3g"),
                          ("n", "n", "d"), ("target", "target", ".3g"), ("rays", "rays", "d"),
                          ("rel", "rel. half-width", ".3g"), ("seconds", "query [s]", ".3g")])


# --------------------------------------------------------------------------- plots
def _plt():
    """matplotlib.pyplot on the Agg backend, or None where matplotlib is not installed (Blender ships
    without it): every plot function then draws nothing and returns False, and reports say so."""
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _log_axes(ax) -> None:
    """Both axes logarithmic, tick labels as plain numbers ("1e+04", "20"): matplotlib's default
    labels are mathtext, whose parser costs about a third of drawing a small plot."""
    from matplotlib.ticker import LogFormatter

    class Plain(LogFormatter):  # the default's choice of labelled ticks, each as %g
        def _num_to_string(self, x, vmin, vmax):
            return f"{x:g}"
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(Plain())
        axis.set_minor_formatter(Plain(labelOnlyBase=False, minor_thresholds=(1, 0.4)))


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def series_key(r: dict) -> str:
    """A plot's series name: the algorithm, the options set away from their defaults, the rays
    ("grid mailbox=False (volume rays)"), as the accuracy report names them."""
    return label(r["algorithm"], r.get("set_options", r.get("options")) or {}, r.get("origins") or "given")


def plot_vs_n(rows: list[dict], path: Path, y: str, ylabel: str, err: str | None = None, title: str = "") -> bool:
    """One panel per algorithm setting: y against n, one line per occupancy c."""
    rows = [r for r in rows if r.get(y) is not None and r.get("n")]
    if not rows:
        return False
    plt = _plt()
    if plt is None:
        return False
    panels = defaultdict(list)
    for r in rows:
        panels[series_key(r)].append(r)
    k = len(panels)
    cols = min(k, 3)
    fig, axes = plt.subplots((k + cols - 1) // cols, cols, figsize=(5 * cols, 3.6 * ((k + cols - 1) // cols)), squeeze=False)
    for ax, (name, rs) in zip(axes.flat, panels.items()):
        by_c = defaultdict(list)
        for r in rs:
            by_c[round(r["c"], 6)].append(r)
        for c, cr in sorted(by_c.items()):
            cr.sort(key=lambda r: r["n"])
            ax.errorbar([r["n"] for r in cr], [r[y] for r in cr], yerr=[r.get(err) or 0 for r in cr] if err else None,
                        marker="o", ms=3, capsize=2, label=f"c={c:g} %")
            paper = [(r["n"], r.get(f"paper_{'N_I' if y == 'N_I_mean' else 'M_MB'}")) for r in cr]
            paper = [(n, v) for n, v in paper if v is not None]
            if paper and y in ("N_I_mean", "memory_mb"):
                ax.plot(*zip(*paper), ls=":", marker="x", color=ax.lines[-1].get_color())
        _log_axes(ax)
        ax.set_xlabel("n (spheres)")
        ax.set_ylabel(ylabel)
        ax.set_title(name[:60], fontsize=8)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[k:]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=9)
    _save(fig, path)
    plt.close(fig)
    return True


def plot_accuracy(rows: list[dict], path: Path, title: str = "accuracy against time") -> bool:
    rows = [r for r in rows if len(r.get("trajectory") or []) > 1]
    if not rows:
        return False
    plt = _plt()
    if plt is None:
        return False
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for r in rows:
        tr = r["trajectory"]
        ax.plot([t[2] for t in tr], [t[1] for t in tr], marker=".", label=f"{series_key(r)[:40]} c={r['c']:g} n={r['n']}")
    _log_axes(ax)
    ax.set_xlabel("query time [s]")
    ax.set_ylabel("relative 95 % half-width of N_I")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=6)
    _save(fig, path)
    plt.close(fig)
    return True


def write_plots(out, rows: list[dict]) -> list[str]:
    plots = Path(out) / "plots"
    made = []
    if plot_vs_n(rows, plots / "n_i_vs_n.png", "N_I_mean", "N_I (tests per ray)", "N_I_ci95", "N_I against n (dotted: paper)"):
        made.append("n_i_vs_n.png")
    if plot_vs_n(rows, plots / "memory_vs_n.png", "memory_mb", "memory [MB]", None, "memory against n (dotted: paper)"):
        made.append("memory_vs_n.png")
    if plot_accuracy(rows, plots / "accuracy_vs_time.png"):
        made.append("accuracy_vs_time.png")
    return made


def write_report(out, rows: list[dict], spec) -> None:
    """results are written by the store; this writes report.md and the plots."""
    made = write_plots(out, rows)
    text = sweep_markdown(rows, spec)
    if not made:
        text += "\n(no plots: matplotlib is not installed in this interpreter)\n"
    atomic_write_text(Path(out) / "report.md", text)
