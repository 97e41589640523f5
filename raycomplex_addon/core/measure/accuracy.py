"""What accuracy costs in time: the knobs of a measurement, each against the seconds it takes.

* Rays: the relative 95 % half-width of N_I (batch means, :func:`.stats.mean_ci`) falls like
  k / sqrt(rays) (central limit theorem), so halving it costs four times the rays and the time.  One
  trajectory per algorithm comes from the measure loop's checks (here every 1024 rays);
  from it, the rays and query seconds each target needs, the fitted k, and what the paper's 10^6 rays
  per cell buy (k / 1000).
* Cell criterion (grid, octree, Voronoi): exact against weak changes N_I (more spheres on a cell's
  list), never the answer.
* Kernel precision: float32 against float64 on the same rays: speed, the largest |t32 - t64| where
  both answer the same sphere, and the share of rays answered with another sphere.
* The theory: the quadrature tolerance of eq. 11 against its evaluation time (report.md only, from
  :func:`..sweep.paper_extras.theory_tolerance`).
Scenes: the Poisson model of Section 5 (occupancy c [%], n spheres, r = 1); an eye-ray algorithm
gets its eye in free space, as its analysis assumes.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..accelerator import ALGORITHMS, build
from ..model.spec import SceneSpec, make_scene
from .loop import eye_options, label, measure_steps, run
from .stats import mean_ci

TARGETS = (0.1, 0.05, 0.02, 0.01)
PAPER_RAYS = 1_000_000
TRAJECTORY_CHECK = 1024  # finer than the loop's CHECK: a 0.1 target needs only a few hundred rays


def scene_for(algorithm: str, c: float, n: int, seed: int):
    """The Poisson scene an algorithm is measured on (the eye in free space for eye rays)."""
    origins = ALGORITHMS[algorithm].DEFAULT_ORIGINS
    return origins, make_scene(SceneSpec(kind="poisson", c=c, n=n, seed=seed, free_eye=origins == "eye"))


def law(trajectory: list) -> float:
    """k of rel = k / sqrt(rays), fitted in log space (least squares with slope -1/2) to the checks."""
    pts = [(m, r) for m, r, _ in trajectory if r > 0 and math.isfinite(r)]
    if not pts:
        return 0.0
    return float(math.exp(np.mean([math.log(r) + 0.5 * math.log(m) for m, r in pts])))


def trajectory(algorithm: str, *, c: float, n: int, seed: int = 0, target: float = 0.01,
               max_rays: int = PAPER_RAYS, max_seconds: float | None = None, options: dict | None = None) -> dict:
    """One measure-loop run of ``algorithm`` down to ``target`` (at most ``max_rays`` rays or
    ``max_seconds`` [s]): its checks [rays, relative half-width, query s], the law's k, build [s]."""
    origins, scene = scene_for(algorithm, c, n, seed)
    model, eye, opts = eye_options(algorithm, scene, origins, None, options or {})
    acc = build(algorithm, scene, **opts)
    tally = run(measure_steps(acc, scene, origins=model, seed=seed, count=None, target_ci=target, max_count=max_rays,
                              max_seconds=max_seconds, eye=eye, check=TRAJECTORY_CHECK))
    mean, hw = mean_ci(tally.tests)
    traj = [[int(m), float(r), float(s)] for m, r, s in tally.trajectory]
    return {"algorithm": algorithm, "options": dict(options or {}), "origins": model,
            "label": label(algorithm, options or {}, model), "c": c, "n": n, "seed": seed, "rays": tally.rays,
            "N_I_mean": mean, "N_I_ci95": hw, "build_s": acc.build_s, "query_s": tally.query_s,
            "time_capped": tally.time_capped, "trajectory": traj, "k": law(traj)}


def needs(run_: dict, targets) -> list[dict]:
    """Per target: the rays and query seconds of the first check meeting it (None where the run
    stopped first), the rays the 1/sqrt law predicts, and the half-width at the paper's 10^6 rays."""
    rows = []
    for target in targets:
        hit = next((row for row in run_["trajectory"] if row[1] <= target), None)
        k = run_["k"]
        rows.append({"algorithm": run_["algorithm"], "label": run_["label"], "target": target,
                     "rays": hit[0] if hit else None, "seconds": hit[2] if hit else None,
                     "law_rays": math.ceil((k / target) ** 2) if k > 0 else 0,
                     "rel_at_paper_rays": k / math.sqrt(PAPER_RAYS)})
    return rows


def _same_rays(algorithm: str, c: float, n: int, seed: int, rays: int, options: dict):
    """Build with ``options`` and shoot ``rays`` rays (the same rays whatever the options)."""
    origins, scene = scene_for(algorithm, c, n, seed)
    model, eye, opts = eye_options(algorithm, scene, origins, None, options)
    acc = build(algorithm, scene, **opts)
    # a discarded warm-up shoot first: the first call pays for caches and lazy set-up, not for the knob
    run(measure_steps(acc, scene, origins=model, seed=seed + 1, count=min(rays, 1024), eye=eye))
    tally = run(measure_steps(acc, scene, origins=model, seed=seed, count=rays, batch=max(rays, 1), eye=eye))
    return acc, tally


def cell_criterion(algorithm: str, *, c: float, n: int, seed: int = 0, rays: int = 20000) -> list[dict]:
    """Exact against weak sphere/cell criterion on the same rays: N_I, rays/s, and the answers agree."""
    rows, answers = [], []
    for crit in ("exact", "weak"):
        acc, tally = _same_rays(algorithm, c, n, seed, rays, {"cell_test": crit})
        mean, hw = mean_ci(tally.tests)
        answers.append(tally.index)
        rows.append({"algorithm": algorithm, "cell_test": crit, "rays": tally.rays, "N_I_mean": mean, "N_I_ci95": hw,
                     "rays_per_s": tally.rays / tally.query_s if tally.query_s > 0 else None,
                     "build_s": acc.build_s, "memory_bytes": acc.memory_bytes})
    rows[1]["N_I_ratio"] = rows[1]["N_I_mean"] / rows[0]["N_I_mean"] if rows[0]["N_I_mean"] else None
    rows[1]["other_sphere"] = int(np.sum(answers[0] != answers[1]))
    return rows


def precision(algorithm: str, *, c: float, n: int, seed: int = 0, rays: int = 20000) -> dict:
    """float32 against float64 on the same rays: speeds, largest |t32 - t64| (same sphere), other sphere."""
    got = {}
    for dtype in ("float64", "float32"):
        _, tally = _same_rays(algorithm, c, n, seed, rays, {"dtype": dtype})
        got[dtype] = tally
    a, b = got["float64"], got["float32"]
    same = (a.index == b.index) & (a.index >= 0)
    dt = np.abs(a.t[same] - b.t[same].astype(np.float64))
    speed = {d: (t.rays / t.query_s if t.query_s > 0 else None) for d, t in got.items()}
    return {"algorithm": algorithm, "rays": a.rays, "float64_rays_per_s": speed["float64"],
            "float32_rays_per_s": speed["float32"], "t_error_max": float(dt.max()) if dt.size else 0.0,
            "t_error_rel_max": float((dt / a.t[same]).max()) if dt.size else 0.0,
            "other_sphere_share": float(np.mean(a.index != b.index)) if a.rays else 0.0}


def report(algorithms, *, c: float = 5.0, n: int = 10000, seed: int = 0, targets=TARGETS, max_rays: int = PAPER_RAYS,
           max_seconds: float | None = 60.0, knob_rays: int = 20000, knobs: bool = True, log=None) -> dict:
    """Everything the ``accuracy`` command shows: trajectories, needs per target, and the knobs."""
    t0 = time.perf_counter()
    runs, table, crit, prec = [], [], [], []
    for alg in algorithms:
        if log:
            log(f"accuracy: {alg} down to {min(targets)}")
        r = trajectory(alg, c=c, n=n, seed=seed, target=min(targets), max_rays=max_rays, max_seconds=max_seconds)
        runs.append(r)
        table += needs(r, targets)
    if knobs:
        for alg in algorithms:
            if "cell_test" in ALGORITHMS[alg].all_options():
                crit += cell_criterion(alg, c=c, n=n, seed=seed, rays=knob_rays)
            prec.append(precision(alg, c=c, n=n, seed=seed, rays=knob_rays if alg != "naive" else knob_rays // 20))
    return {"c": c, "n": n, "seed": seed, "targets": list(targets), "max_rays": max_rays, "max_seconds": max_seconds,
            "runs": runs, "needs": table, "cell_criterion": crit, "precision": prec,
            "seconds": time.perf_counter() - t0}


# --------------------------------------------------------------------------- output
NEEDS_COLUMNS = [("label", "algorithm", "s"), ("target", "target", ".3g"), ("rays", "rays needed", "d"),
                 ("seconds", "query s", ".3g"), ("law_rays", "1/sqrt law rays", "d"),
                 ("rel_at_paper_rays", "rel. hw at 10^6 rays", ".2g")]


def text_table(result: dict) -> str:
    """The stdout table: algorithm, target, rays needed, seconds (blank: not reached in the caps)."""
    from ..sweep.report import md_table
    return md_table(result["needs"], NEEDS_COLUMNS)


def markdown(result: dict, command: str, plotted: bool) -> str:
    from ..sweep.report import md_table
    lines = ["# What accuracy costs in time", "", f"`{command}`", "",
             f"Poisson scene, c = {result['c']:g} %, n = {result['n']}, seed {result['seed']}; at most "
             f"{result['max_rays']} rays or {result['max_seconds']} s per algorithm.", "",
             "## Rays: relative 95 % half-width of N_I against time", "",
             "The half-width is checked every 1024 rays (batch means, core/measure/stats.py). The half-width falls like "
             "k / sqrt(rays): halving it costs four times the rays. `1/sqrt law rays` = (k / target)^2 with k fitted to "
             "the run's checks; the last column is what the paper's 10^6 rays per cell buy.", "",
             md_table(result["needs"], NEEDS_COLUMNS), ""]
    lines += ["![relative half-width against query time](accuracy.png)", ""] if plotted else \
             ["(no plot: matplotlib is not installed in this interpreter)", ""]
    if result["cell_criterion"]:
        lines += ["## Cell criterion: exact against weak (same rays)", "",
                  "The weak criterion lists more spheres per cell: N_I grows, the answers do not change.", "",
                  md_table(result["cell_criterion"], [
                      ("algorithm", "algorithm", "s"), ("cell_test", "criterion", "s"), ("rays", "rays", "d"),
                      ("N_I_mean", "N_I", ".4g"), ("N_I_ci95", "+- 95 %", ".2g"), ("N_I_ratio", "weak / exact", ".3f"),
                      ("rays_per_s", "rays/s", ".3g"), ("build_s", "build s", ".3g"), ("memory_bytes", "memory B", "d"),
                      ("other_sphere", "other sphere", "d")]), ""]
    if result["precision"]:
        lines += ["## Kernel precision: float32 against float64 (same rays)", "",
                  md_table(result["precision"], [
                      ("algorithm", "algorithm", "s"), ("rays", "rays", "d"), ("float64_rays_per_s", "float64 rays/s", ".3g"),
                      ("float32_rays_per_s", "float32 rays/s", ".3g"), ("t_error_max", "max abs dt", ".3g"),
                      ("t_error_rel_max", "max abs dt / t", ".3g"), ("other_sphere_share", "other sphere (share)", ".2g")]), ""]
    if result.get("theory", True):
        from ..sweep.paper_extras import theory_tolerance  # the theory's quadrature tolerance against its time
        lines += [theory_tolerance().replace("### ", "## ", 1), ""]
    return "\n".join(lines)


def plot(result: dict, path) -> bool:
    """Relative half-width against query seconds, one line per algorithm, the 1/sqrt(rays) law dashed
    beside each (rel = k / sqrt(rays) at the run's own seconds); False where matplotlib is missing."""
    from ..sweep.report import _plt, _save
    runs = [r for r in result["runs"] if sum(row[1] > 0 for row in r["trajectory"]) > 1]
    plt = _plt() if runs else None
    if plt is None:
        return False
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in runs:
        tr = [row for row in r["trajectory"] if row[1] > 0 and row[2] > 0]
        line, = ax.plot([row[2] for row in tr], [row[1] for row in tr], marker=".", ms=3, label=r["label"])
        ax.plot([row[2] for row in tr], [r["k"] / math.sqrt(row[0]) for row in tr], ls="--", lw=0.8,
                color=line.get_color(), label=f"{r['algorithm']}: {r['k']:.3g} / sqrt(rays)")
    for target in result["targets"]:
        ax.axhline(target, color="grey", lw=0.5, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("query time [s]")
    ax.set_ylabel("relative 95 % half-width of N_I")
    ax.set_title(f"accuracy against time (Poisson, c = {result['c']:g} %, n = {result['n']}; dotted: targets)",
                 fontsize=9)
    ax.legend(fontsize=7)
    _save(fig, path)
    plt.close(fig)
    return True


def write(out, result: dict, command: str) -> None:
    """DIR/results.json, DIR/accuracy.png (where matplotlib is) and DIR/report.md, each atomically."""
    from pathlib import Path

    from ..sweep.store import atomic_write_text, to_json
    out = Path(out)
    plotted = plot(result, out / "accuracy.png")
    atomic_write_text(out / "results.json", to_json(result, indent=1) + "\n")
    atomic_write_text(out / "report.md", markdown(result, command, plotted))
