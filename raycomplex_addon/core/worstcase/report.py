"""The complexity report (``python scripts/sweep.py -- complexity --out DIR``): section 4's price of
logarithmic time as a picture.

Measures, for growing n: the 2D complementer plane (query time per ray, storage [B], preprocessing
[s]) against 2D analogues of the heuristics (uniform grid, provocative, brute force) on random disc
scenes and adversarial ones (a row of touching discs, a cluster of tiny discs); the core's 3D grid
and provocative algorithms on Poisson and worst-case sphere scenes (their O(n) storage); the 3D
complementer plane counted (diagrams by Euler's formula, storage per diagram sampled); the lower
bound (outcomes and decision depth).  Fits log-log exponents (least squares over the measured n),
extrapolates the largest n whose 2D structure fits in 8 GB, writes PNG plots (matplotlib, Agg),
``summary.md`` and ``records.json``.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from .complementer3d import count_3d, random_disjoint_spheres
from .flatland import ComplementerPlane
from .flatscene import brute_force, flat_rays
from .heuristics2d import FlatGrid, FlatProvocative
from .lower_bound import lower_bound_table
from .scenes2d import cluster_scene, random_discs, random_flat_rays, row_scene

GB8 = 8 * 1024**3
MODES = {
    "smoke": dict(ns=(4, 8, 12), rays=500, ns3=(2, 3, 4), dirs3=3, ns_core=(50, 100), ns_worst=(20, 40),
                  rays_core=200, lb=(2, 4, 8)),
    "quick": dict(ns=(8, 16, 32, 64), rays=20000, ns3=(2, 4, 6, 8, 12), dirs3=20, ns_core=(500, 2000, 8000),
                  ns_worst=(125, 250, 500), rays_core=4000, lb=(2, 4, 8, 16, 32)),
    "full": dict(ns=(8, 16, 32, 64, 128, 256), rays=100000, ns3=(2, 4, 6, 8, 12, 16, 24, 32), dirs3=100,
                 ns_core=(1000, 4000, 16000, 64000), ns_worst=(250, 500, 1000, 2000), rays_core=20000,
                 lb=(2, 4, 8, 16, 32, 64, 128)),
}


def fit_exponent(n, y) -> tuple[float, float]:
    """Least-squares fit of log y = log A + b log n over the points with y > 0: (b, A)."""
    n, y = np.asarray(n, float), np.asarray(y, float)
    ok = (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return float("nan"), float("nan")
    b, a = np.polyfit(np.log(n[ok]), np.log(y[ok]), 1)
    return float(b), float(math.exp(a))


def largest_n_within(bytes_limit: float, b: float, A: float) -> float:
    """n with A n^b = bytes_limit."""
    return (bytes_limit / A) ** (1.0 / b) if b > 0 and A > 0 else float("nan")


def _timed(fn):
    start = time.perf_counter()
    res = fn()
    return res, time.perf_counter() - start


SCENES_2D = {"random discs": lambda n: random_discs(n, 10.0, seed=n), "row (touching)": row_scene,
             "cluster": lambda n: cluster_scene(n, 10.0, seed=n)}


def measure_2d(ns, rays: int, log=print) -> list[dict]:
    recs = []
    for scene_name, make in SCENES_2D.items():
        for n in ns:
            scene = make(n)
            o, d = random_flat_rays(scene, rays, seed=1)
            batch = flat_rays(o, d)
            lo, hi = scene.bounds()
            eye_rays = flat_rays(np.tile(0.5 * (lo + hi) + 0.0123, (rays, 1)), d)
            _, ref = brute_force(scene, batch)
            algs = [("complementer plane", lambda: ComplementerPlane(scene), batch),
                    ("grid 2D", lambda: FlatGrid(scene), batch),
                    ("provocative 2D", lambda: FlatProvocative(scene, eye_rays.origins[0]), eye_rays)]
            for name, make_alg, rr in algs:
                alg = make_alg()
                res, sec = _timed(lambda: alg.query(rr))
                if rr is batch:
                    assert np.array_equal(res[1], ref), f"{name} disagrees with the brute force on {scene_name} n={n}"
                rec = {"dim": 2, "scene": scene_name, "algorithm": name, "n": scene.n, "rays": len(rr),
                       "query_us": 1e6 * sec / len(rr), "memory_bytes": alg.memory_bytes, "build_s": alg.build_s}
                if name == "complementer plane":
                    rec.update(alg.storage())
                    rec["depth_mean"] = float(res[2].mean())
                recs.append(rec)
                log(f"  2D {scene_name:15s} {name:18s} n={scene.n:4d} query {rec['query_us']:8.2f} us  "
                    f"memory {rec['memory_bytes']:>12d} B  build {rec['build_s']:.3g} s")
            _, sec = _timed(lambda: brute_force(scene, batch))
            recs.append({"dim": 2, "scene": scene_name, "algorithm": "brute force 2D", "n": scene.n, "rays": rays,
                         "query_us": 1e6 * sec / rays, "memory_bytes": 0, "build_s": 0.0})
    return recs


def measure_core(ns, ns_worst, rays: int, log=print) -> list[dict]:
    """The core's 3D grid and provocative algorithms on Poisson and worst-case sphere scenes."""
    from .. import build, poisson_scene
    from ..measure.loop import eye_options, measure_steps, run
    from ..model.worst_case_scenes import packed_scene

    recs = []
    for scene_name, make, sizes in (("poisson c=10%", lambda n: poisson_scene(n=n, c=10.0, seed=1), ns),
                                    ("packed (worst)", lambda n: packed_scene(n, seed=1), ns_worst)):
        for n in sizes:
            scene = make(n)
            for alg, model in (("grid", "volume"), ("provocative", "eye")):
                model, eye, opts = eye_options(alg, scene, model, None, {})
                acc = build(alg, scene, **opts)
                hits = run(measure_steps(acc, scene, origins=model, seed=1, count=rays, batch=max(rays, 1), eye=eye))
                rec = {"dim": 3, "scene": scene_name, "algorithm": f"{alg} 3D (core)", "n": n, "rays": rays,
                       "query_us": 1e6 * hits.query_s / rays, "memory_bytes": acc.memory_bytes, "build_s": acc.build_s,
                       "N_I_mean": float(hits.tests.mean())}
                recs.append(rec)
                log(f"  3D {scene_name:15s} {alg:18s} n={n:6d} query {rec['query_us']:8.2f} us  memory "
                    f"{rec['memory_bytes']:>12d} B  N_I {rec['N_I_mean']:.1f}")
    return recs


def measure_3d(ns, dirs: int, log=print) -> list[dict]:
    recs = []
    for scene_name, make in (("random spheres c=5%", lambda n: (random_disjoint_spheres(n, 5.0, seed=n), 1.0)),
                             ("row of spheres", lambda n: (np.stack([2.5 * np.arange(n), np.zeros(n), np.zeros(n)], 1),
                                                           1.0 + 0.1 * (np.arange(n) % 3)))):
        for n in ns:
            c, r = make(n)
            res, sec = _timed(lambda: count_3d(c, r, directions=dirs, samples=0))
            res.update(scene=scene_name, count_s=sec)
            recs.append(res)
            log(f"  3D count {scene_name:20s} n={n:3d} circles {res['circles']:6d} diagrams {res['faces']:9d} "
                f"per-diagram items {res['mean_storage_items']:9.1f} total {res['total_storage_items']:.3g}")
    return recs


def complexity_report(out: str | Path, mode: str = "quick", log=print) -> dict:
    """Measure, fit, plot and summarise into ``out``; returns the summary dict (also records.json).

    ``mode`` is a key of MODES (``smoke``, ``quick``, ``full``): flatland structures (the complementer
    plane against the 2D heuristics), the core's grid and provocative algorithms on Poisson and worst-case
    scenes, the 3D complementer plane counted for small n, and the lower-bound table.  Fits exponents b of
    y ~ A n^b (query time per ray [us], memory [bytes], build [s]; 3D diagram counts and storage items) and
    the largest n within 8 GB; writes records.json, summary.md and the plots (:func:`_plots`); ``log`` gets
    one line per step.  Raises ValueError for an unknown mode."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    cfg = MODES[mode]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    log(f"complexity report ({mode}) -> {out}")
    r2 = measure_2d(cfg["ns"], cfg["rays"], log)
    rc = measure_core(cfg["ns_core"], cfg["ns_worst"], cfg["rays_core"], log)
    r3 = measure_3d(cfg["ns3"], cfg["dirs3"], log)
    lb = lower_bound_table(cfg["lb"], rays=cfg["rays"])
    for row in lb:
        log(f"  lower bound n={row['n']:4d} outcomes {row['outcomes']:4d}/{row['possible']:4d} depth mean "
            f"{row['depth_mean']:.1f} max {row['depth_max']} log2(n+1) {row['log2_n1']:.2f}")
    fits = []
    for key in ("query_us", "memory_bytes", "build_s"):
        groups = {}
        for rec in r2 + rc:
            groups.setdefault((rec["scene"], rec["algorithm"]), []).append(rec)
        for (scene, alg), rows in groups.items():
            b, A = fit_exponent([r["n"] for r in rows], [r[key] for r in rows])
            fits.append({"quantity": key, "scene": scene, "algorithm": alg, "exponent": b, "A": A})
    for key in ("faces", "mean_storage_items", "total_storage_items"):
        for scene in sorted({r["scene"] for r in r3}):
            rows = [r for r in r3 if r["scene"] == scene and r["n"] >= 4]
            b, A = fit_exponent([r["n"] for r in rows], [r[key] for r in rows])
            fits.append({"quantity": key, "scene": scene, "algorithm": "complementer plane 3D (count)", "exponent": b, "A": A})
    cp2 = [r for r in r2 if r["algorithm"] == "complementer plane"]
    n8 = {}
    for scene in SCENES_2D:
        rows = [r for r in cp2 if r["scene"] == scene]
        big = [r for r in rows if r["n"] >= 16] or rows
        b, A = fit_exponent([r["n"] for r in big], [r["memory_bytes"] for r in big])
        n8[scene] = {"exponent": b, "largest_n_8GB": largest_n_within(GB8, b, A),
                     "territories_exponent": fit_exponent([r["n"] for r in big], [r["territories"] for r in big])[0],
                     "entries_exponent": fit_exponent([r["n"] for r in big], [r["list_entries"] for r in big])[0]}
    q = {r["n"]: r["query_us"] for r in cp2 if r["scene"] == "random discs"}
    ratio = q[max(q)] / q[min(q)] if q else float("nan")
    summary = {"mode": mode, "seconds": time.perf_counter() - start, "fits": fits, "n_within_8GB": n8,
               "query_ratio": {"from_n": min(q), "to_n": max(q), "ratio": ratio}, "lower_bound": lb,
               "records_2d": r2, "records_core": rc, "records_3d": r3}
    (out / "records.json").write_text(json.dumps(summary, indent=1, default=float))
    pngs = _plots(out, r2, rc, r3, lb)
    summary["plots"] = pngs
    (out / "summary.md").write_text(_markdown(summary, pngs))
    log(f"wrote {out / 'summary.md'}, {out / 'records.json'} and {len(pngs)} plots in {summary['seconds']:.1f} s")
    return summary


def _plots(out: Path, r2, rc, r3, lb) -> list[str]:
    """The report's figures as PNG files in ``out`` (none without matplotlib); returns their names.

    ``r2``, ``rc``, ``r3`` are the 2D, core and 3D records, ``lb`` the lower-bound rows:
    complexity_2d.png (query time per ray [us], storage [bytes] with the 8 GB line, preprocessing [s]
    against n, log-log), complementer_3d.png (diagrams and total storage items against n, with n^4 and n^8)
    and lower_bound.png (decision depth against log2(n + 1))."""
    try:
        import matplotlib
    except ImportError:
        return []
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    for ax, key, label in zip(axes, ("query_us", "memory_bytes", "build_s"),
                              ("query time per ray [us]", "storage [bytes]", "preprocessing [s]")):
        algs = sorted({r["algorithm"] for r in r2 + rc})
        scenes = sorted({r["scene"] for r in r2 + rc})
        for (scene, alg) in sorted({(r["scene"], r["algorithm"]) for r in r2 + rc}):
            rows = sorted((r for r in r2 + rc if r["scene"] == scene and r["algorithm"] == alg), key=lambda r: r["n"])
            x, y = [r["n"] for r in rows], [r[key] for r in rows]
            if all(v <= 0 for v in y):
                continue
            ax.loglog(x, y, color=f"C{algs.index(alg)}", ls=("-", "--", ":", "-.", (0, (1, 3)))[scenes.index(scene) % 5],
                      marker="os^vD"[scenes.index(scene) % 5], lw=2.2 if alg == "complementer plane" else 1.2, ms=4,
                      label=f"{alg} / {scene}")
        ax.set_xlabel("n (objects)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[1].axhline(GB8, color="k", lw=0.8)
    axes[1].text(10, GB8 * 1.3, "8 GB", fontsize=8)
    axes[0].legend(fontsize=6, loc="upper left")
    fig.suptitle("Worst-case optimal (complementer plane, 2D) against the heuristics: O(log n) queries, polynomial storage")
    fig.tight_layout()
    fig.savefig(out / "complexity_2d.png", dpi=110)
    plt.close(fig)
    files.append("complexity_2d.png")

    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for scene in sorted({r["scene"] for r in r3}):
        rows = sorted((r for r in r3 if r["scene"] == scene), key=lambda r: r["n"])
        x = np.array([r["n"] for r in rows], float)
        axes[0].loglog(x, [r["faces"] for r in rows], "-o", label=f"diagrams / {scene}")
        axes[1].loglog(x, [r["total_storage_items"] for r in rows], "-o", label=f"total storage / {scene}")
    xs = np.array([2, max(r["n"] for r in r3)], float)
    for ax, ref in ((axes[0], 4), (axes[1], 8)):
        ax.loglog(xs, xs**ref * 0.5, "k:", label=f"n^{ref} (paper)")
        ax.set_xlabel("n (spheres)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("projection diagrams (faces on the direction sphere)")
    axes[1].set_ylabel("storage items (diagrams x mean per diagram)")
    fig.suptitle("3D complementer plane: counted, not built")
    fig.tight_layout()
    fig.savefig(out / "complementer_3d.png", dpi=110)
    plt.close(fig)
    files.append("complementer_3d.png")

    fig, ax = plt.subplots(figsize=(6, 4.5))
    n = np.array([r["n"] for r in lb], float)
    ax.semilogx(n, [r["depth_mean"] for r in lb], "-o", label="mean decision depth (complementer plane)")
    ax.semilogx(n, [r["depth_max"] for r in lb], "-s", label="max decision depth")
    ax.semilogx(n, [r["log2_n1"] for r in lb], "k--", label="log2(n + 1): the lower bound")
    ax.semilogx(n, [r["log2_outcomes"] for r in lb], "k:", label="log2(outcomes observed)")
    ax.set_xlabel("n")
    ax.set_ylabel("comparisons")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "lower_bound.png", dpi=110)
    plt.close(fig)
    files.append("lower_bound.png")
    return files


def _markdown(s: dict, pngs: list[str]) -> str:
    lines = [f"# Complexity report ({s['mode']}, {s['seconds']:.0f} s)", "",
             "Section 4 of the paper: logarithmic query time is possible (the complementer plane algorithm) but",
             "its storage grows polynomially; the heuristics of section 5 keep O(n) storage.", ""]
    lines += [f"![{p}]({p})" for p in pngs] + [""]
    qr = s["query_ratio"]
    lines += [f"2D complementer plane, random discs: query time x{qr['ratio']:.2f} from n = {qr['from_n']} to n = {qr['to_n']}.", ""]
    lines += ["## Fitted exponents (y ~ A n^b, least squares in log-log)", "", "| quantity | scene | algorithm | b |",
              "|---|---|---|---|"]
    for f in s["fits"]:
        lines.append(f"| {f['quantity']} | {f['scene']} | {f['algorithm']} | {f['exponent']:.2f} |")
    lines += ["", "## 2D complementer plane in 8 GB (extrapolated from the fit over n >= 16)", "",
              "| scene | storage exponent | territories exponent | list entries exponent | largest n in 8 GB |", "|---|---|---|---|---|"]
    for scene, v in s["n_within_8GB"].items():
        lines.append(f"| {scene} | {v['exponent']:.2f} | {v['territories_exponent']:.2f} | {v['entries_exponent']:.2f} | {v['largest_n_8GB']:.0f} |")
    lines += ["", "## Lower bound (section 4.1)", "", "| n | outcomes observed | n + 1 | depth mean | depth max | log2(n+1) |",
              "|---|---|---|---|---|---|"]
    for r in s["lower_bound"]:
        lines.append(f"| {r['n']} | {r['outcomes']} | {r['possible']} | {r['depth_mean']:.1f} | {r['depth_max']} | {r['log2_n1']:.2f} |")
    lines += ["", "## 3D complementer plane (counted)", "", "| scene | n | circles | diagrams (Euler) | mean items per diagram | total items |",
              "|---|---|---|---|---|---|"]
    for r in s["records_3d"]:
        lines.append(f"| {r['scene']} | {r['n']} | {r['circles']} | {r['faces']} | {r['mean_storage_items']:.0f} | {r['total_storage_items']:.3g} |")
    lines += ["", "Notes: storage in bytes of the arrays kept; provocative rays start at one eye (its model), the other",
              "algorithms' rays are uniform in the scene's bounds; 3D storage per diagram is the mean over random",
              "directions (area-weighted), the diagram count is exact for the paper's arrangement of tangency circles."]
    return "\n".join(lines) + "\n"
