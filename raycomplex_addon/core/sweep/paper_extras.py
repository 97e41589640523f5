"""The measurements behind the paper report's explanations (see :mod:`paper`): protocol study,
one-effect ablations, growth exponents (Tables 1 and 2), and what accuracy costs in time.

Each function runs its cells as a resumable sweep in its own folder and returns a section:
``{"title", "text" (Markdown), "rows"}``; ``max_seconds`` caps each cell's wall time (None: no cap).
"""
from __future__ import annotations

import math
import time

from ..accelerator import ALGORITHMS
from ..model.spec import SceneSpec
from .paper_cells import PROTOCOL, accepts, adapt_options, log_slope, paper_cell, paper_tables, run_cells
from .report import md_table

ORIGINS = ("volume", "outside", "surface", "boundary")


def _opts_of(table: int) -> tuple[str, dict] | None:
    t = paper_tables()[table]
    if t["algorithm"] not in ALGORITHMS:
        return None
    opts, _ = adapt_options(t["algorithm"], {**t["options"], **PROTOCOL.get(t["algorithm"], {})})
    return t["algorithm"], opts


def protocol(out, table_rows, seed, small, workers, progress, max_seconds=None) -> dict:
    """Origin models and mailboxing against the paper's numbers for a few rows per table.

    Runs, into ``out``/protocol, the picked (c [%], n) rows of each table's algorithm (where registered)
    with each origin model of ORIGINS (volume / outside / surface / boundary) it accepts and, for
    algorithms with a ``mailbox`` option, mailbox off and on (``small``: fewer rows, 4000 rays; else
    100,000 rays per row), and ranks the protocols by the mean |log(ours / paper)| of N_I.
    Returns {title, text (markdown), rows, ranked}."""
    rays = 4000 if small else 100000
    picks = {3: [(0.5, 20000), (10.0, 50000), (50.0, 20000)], 4: [(5.0, 10000), (50.0, 20000)],
             5: [(10.0, 10000)], 6: [(10.0, 10000), (50.0, 10000)]}
    if small:
        picks = {3: [(0.5, 20000), (50.0, 20000)], 4: [(50.0, 10000)], 5: [(10.0, 10000)], 6: [(50.0, 10000)]}
    tables = paper_tables()
    cells = []
    for k, pts in picks.items():
        got = _opts_of(k)
        if got is None:
            continue
        alg, opts = got
        variants = [opts]
        if "mailbox" in ALGORITHMS[alg].all_options():
            variants = [dict(opts, mailbox=False), dict(opts, mailbox=True)]
        for c, n in pts:
            paper = tables[k]["rows"].get((c, n))
            for o in [o for o in ORIGINS if accepts(alg, o)]:
                for v in variants:
                    cells.append(paper_cell(alg, v, c, n, seed, o, rays, meta={"table": k, "paper_N_I": paper[0] if paper else None},
                                            max_seconds=max_seconds))
    rows = run_cells(out, "protocol", cells, workers, progress)
    score: dict[tuple, list] = {}
    for r in rows:
        if r.get("paper_N_I"):
            key = (r["origins"], r["set_options"].get("mailbox", "-"))
            score.setdefault(key, []).append(abs(math.log(r["N_I_mean"] / r["paper_N_I"])))
    ranked = sorted(({"origins": o, "mailbox": mb, "score": sum(v) / len(v), "rows": len(v),
                      "factor": math.exp(sum(v) / len(v))} for (o, mb), v in score.items()), key=lambda d: d["score"])
    text = [f"{rays} rays per row; score = mean |log(ours / paper)| over the rows with a paper value (0: identical; "
            "the factor exp(score) is the typical ratio).", "",
            md_table(ranked, [("origins", "origins", "s"), ("mailbox", "mailbox", "s"), ("rows", "rows", "d"),
                              ("score", "score", ".3f"), ("factor", "typical factor", ".3f")]), ""]
    if ranked:
        best = ranked[0]
        text.append(f"Best match: origins **{best['origins']}**, mailbox **{best['mailbox']}** (typical factor "
                    f"{best['factor']:.2f}). The tables above use origins {PROTOCOL['origins']} and the grid's mailbox "
                    f"{PROTOCOL['grid']['mailbox']}.")
    text += ["", md_table(rows, [("table", "table", "d"), ("algorithm", "algorithm", "s"), ("origins", "origins", "s"),
                                 (lambda r: r["set_options"].get("mailbox", "-"), "mailbox", "s"), ("c", "c [%]", ".3g"),
                                 ("n", "n", "d"), ("paper_N_I", "paper N_I", ".4g"), ("N_I_mean", "ours N_I", ".4g"),
                                 ("N_I_ci95", "+-", ".2g"), ("hit_rate", "hit rate", ".3f")])]
    return {"title": "Which protocol reproduces the paper", "text": "\n".join(text), "rows": rows, "ranked": ranked}


def ablations(out, seed, small, workers, progress, max_seconds=None) -> dict:
    """One effect switched at a time, all else equal, into ``out``/ablations subfolders.

    The finite scene (the grid's hit rate and N_I against n at c = 0.5 and 50 %, and the provocative
    algorithm from a free eye against its Poisson-model E[N_I] = 8/a^2 + 8/a + 4), the cell criterion
    (weak / exact, Tables 3 and 6), the grid's resolution rule (pow2 / proportional with k = 0.35) and its
    mailbox.  ``small``: 5000 rays and small n; else 200,000 rays.  Returns {title, text, rows}."""
    rays = 5000 if small else 200000
    text, all_rows = [], []
    grid = _opts_of(3)
    # 1. finite scene: at fixed c, larger n approaches the unbounded model
    if grid:
        alg, opts = grid
        ns = [2000, 20000] if small else [10000, 100000, 1000000]
        cells = [paper_cell(alg, opts, c, n, seed, "volume", rays, meta={"ablation": "finite"}, max_seconds=max_seconds)
                 for c in (0.5, 50.0) for n in ns]
        # each study's section has one shape (run its cells, then heading, prose, table); the tables'
        # columns differ, so they stay parallel (e.g. the float32 study below)
        rows = run_cells(out, "finite", cells, workers, progress)
        all_rows += rows
        text += ["### Finite scene (first deviation: low occupancy)", "",
                 "The grid of Table 3 at fixed c, n growing (the side grows as n^(1/3)): the hit rate and N_I rise "
                 "towards the unbounded model's, in which every ray hits; N_I of the rays that hit is far above "
                 "that of the rays that leave the scene.", "",
                 md_table(rows, [("c", "c [%]", ".3g"), ("n", "n", "d"), ("hit_rate", "hit rate", ".3f"),
                                 ("N_I_mean", "N_I", ".4g"), ("N_I_ci95", "+-", ".2g"),
                                 ("N_I_hit_mean", "N_I (hits)", ".4g"), ("N_I_miss_mean", "N_I (misses)", ".4g")]), ""]
    n_eye = 20000 if not small else 5000
    cells = [paper_cell("provocative", {}, c, n_eye, seed, "eye", rays // 4, meta={"ablation": "provocative"},
                        metrics=("N_I", "hit_rate", "memory", "time", "theory"), max_seconds=max_seconds,
                        scene=SceneSpec(kind="poisson", c=c, n=n_eye, free_eye=True, seed=seed))
             for c in (0.5, 5.0, 50.0)]
    rows = run_cells(out, "provocative", cells, workers, progress)
    from ..measure.unbounded import paper_column
    paper_column(rows, rays=rays // 4, seed=seed)  # the same c without walls: the finite-scene effect, measured
    all_rows += rows
    text += ["The same effect, measured against an exact prediction: the provocative algorithm from an eye in free "
             "space, whose Poisson-model E[N_I] = 8/a^2 + 8/a + 4 (a = rho pi r^3, core/theory). At low c the finite "
             "scene caps N_I at n and most rays leave it unhit.", "",
             md_table(rows, [("c", "c [%]", ".3g"), ("n", "n", "d"), ("hit_rate", "hit rate", ".3f"),
                             ("N_I_mean", "N_I", ".5g"), ("N_I_ci95", "+-", ".2g"),
                             ("theory_provocative_N_I", "Poisson model E[N_I]", ".5g"),
                             (lambda r: r["N_I_mean"] / r["theory_provocative_N_I"] if r.get("theory_provocative_N_I") else None,
                              "measured / model", ".3f"),
                             (lambda r: None if r.get("unbounded_N_I") is None else
                              f"{r['unbounded_N_I']:.5g} +- {r['unbounded_ci95']:.2g}", "unbounded N_I", "s")]), ""]
    # 2. weak vs exact, 3. pow2 vs proportional, 4. mailbox: one effect at a time
    switches = []
    for k in (3, 6):
        got = _opts_of(k)
        if got and "cell_test" in ALGORITHMS[got[0]].all_options():
            switches.append(("cell_test", got, [("weak",), ("exact",)], [(10.0, 50000 if not small else 10000),
                                                                          (50.0, 50000 if not small else 10000)]))
    if grid:
        ns = [20000, 50000] if small else [20000, 50000, 100000, 200000, 500000]
        switches.append(("resolution", grid, [("pow2",), ("proportional",)], [(10.0, n) for n in ns]))
        switches.append(("mailbox", grid, [(False,), (True,)], [(50.0, 50000 if not small else 10000)]))
    for key, (alg, opts), values, pts in switches:
        extra = {"k": 0.35} if key == "resolution" else {}
        cells = [paper_cell(alg, {**opts, **extra, key: v[0]}, c, n, seed, "volume", rays, meta={"ablation": key},
                            max_seconds=max_seconds)
                 for c, n in pts for v in values]
        rows = run_cells(out, f"{alg}-{key}", cells, workers, progress)
        all_rows += rows
        text += [f"### {alg}: {key} switched ({', '.join(str(v[0]) for v in values)}), all else equal", ""]
        if key == "resolution":
            text += ["proportional: cells = k n with k = 0.35 (about the mean of the pow2 rule's cells per sphere, "
                     "which ranges over (1/8, 1]); pow2 jumps 8-fold at n = 8^k: the sawtooth of Table 3.", ""]
        if key == "cell_test":
            text += ["The second deviation (high occupancy): the weak criterion puts a sphere on every cell its "
                     "bounding box meets. Cost of exactness: build time; gain: N_I saved.", ""]
        text += [md_table(rows, [("c", "c [%]", ".3g"), ("n", "n", "d"), (lambda r: r["set_options"][key], key, "s"),
                                 ("N_I_mean", "N_I", ".4g"), ("N_I_ci95", "+-", ".2g"), ("memory_mb", "M [MB]", ".3g"),
                                 ("build_s", "build [s]", ".3g"), ("rays_per_s", "rays/s", ".3g")]), ""]
    return {"title": "Deviations explained: one effect at a time", "text": "\n".join(text), "rows": all_rows}


MEMORY_BUDGET = 1e9  # bytes of a structure above which growth() stops increasing n (24 GB machines)


def growth(out, seed, small, workers, progress, max_seconds=None) -> dict:
    """Fitted log-log slopes in n (Tables 1 and 2).

    For each registered algorithm, on Poisson scenes (c = 10 %) and on the packed and common-point worst
    cases, measures query time per ray [s], N_I, build time [s] and memory [bytes] over growing n and fits
    the exponent k of y ~ n^k.  A size is skipped, with its reason in the text, when the previous one took
    longer than the time budget (20 s small, 60 s; small: or would, its time extrapolated like its memory), when memory extrapolated like n (Poisson) or n^2
    (worst cases) would pass MEMORY_BUDGET, or when its build runs out of memory; naive stops at n = 16000.
    Returns {title, text, rows, fits}."""
    rays = 1000 if small else 20000
    poisson_n = [1000, 4000] if small else [2000, 8000, 32000, 128000]
    worst_n = [100, 400] if small else [200, 800, 3200]
    budget = 20.0 if small else 60.0  # seconds of build + query above which larger n are skipped
    rows, skipped = [], []
    for alg in sorted(ALGORITHMS):
        origins = ALGORITHMS[alg].DEFAULT_ORIGINS
        for kind, ns, cases in (("poisson", poisson_n, [None]), ("worst", worst_n, ["packed", "common_point"])):
            for case in cases:
                for n in ns:
                    if alg == "naive" and n > 16000:
                        skipped.append(f"{alg} {kind} n={n}: skipped (naive, O(n) per ray)")
                        continue
                    prev = [r for r in rows if r["algorithm"] == alg and r["effects"]["scene_kind"] == kind
                            and r["effects"]["case"] == case]
                    if prev and prev[-1]["build_s"] + prev[-1]["query_s"] > budget:
                        skipped.append(f"{alg} {kind} {case or ''} n={n}: skipped (previous n took "
                                       f"{prev[-1]['build_s'] + prev[-1]['query_s']:.0f} s > {budget:.0f} s)")
                        continue
                    # structures grow like n on Poisson scenes (Table 1) and up to n^2 on worst
                    # cases (Table 2): extrapolate so, and skip a size whose structure alone would
                    # pass the budget (build temporaries take several times more)
                    k = 2 if kind == "worst" else 1
                    took = prev[-1]["build_s"] + prev[-1]["query_s"] if prev else 0.0
                    if small and prev and took * (n / prev[-1]["n"]) ** k > budget:  # quick: the time extrapolated too
                        skipped.append(f"{alg} {kind} {case or ''} n={n}: skipped (quick run: {took:.1f} s at "
                                       f"n={prev[-1]['n']}, ~n^{k}, would pass {budget:.0f} s)")
                        continue
                    if prev and prev[-1]["memory_bytes"] * (n / prev[-1]["n"]) ** k > MEMORY_BUDGET:
                        skipped.append(f"{alg} {kind} {case or ''} n={n}: skipped (memory ~n^{k} from "
                                       f"{prev[-1]['memory_bytes'] / 1e6:.0f} MB at n={prev[-1]['n']} would pass "
                                       f"{MEMORY_BUDGET / 1e9:.0f} GB)")
                        continue
                    sc = SceneSpec(kind=kind, c=10.0 if kind == "poisson" else None, n=n, case=case, seed=seed,
                                   free_eye=origins == "eye" and kind == "poisson")
                    cell = paper_cell(alg, {}, 10.0, n, seed, origins, rays, meta={"growth": kind}, scene=sc,
                                      max_seconds=max_seconds)
                    try:
                        rows += run_cells(out, f"growth-{alg}", [cell], workers, progress)
                    except MemoryError as exc:  # a worst-case build can ask for more than the machine has
                        skipped.append(f"{alg} {kind} {case or ''} n={n}: skipped ({type(exc).__name__}: {exc})")
    fits = []
    for alg in sorted(ALGORITHMS):
        for kind, case in (("poisson", None), ("worst", "packed"), ("worst", "common_point")):
            rs = sorted([r for r in rows if r["algorithm"] == alg and r["effects"]["scene_kind"] == kind
                         and r["effects"]["case"] == case], key=lambda r: r["n"])
            if len(rs) < 2:
                continue
            ns = [r["n"] for r in rs]
            fits.append({"algorithm": alg, "scene": case or "poisson c=10 %", "n": f"{ns[0]}..{ns[-1]}",
                         "Q": log_slope(ns, [1 / r["rays_per_s"] for r in rs]), "N_I": log_slope(ns, [r["N_I_mean"] for r in rs]),
                         "P": log_slope(ns, [r["build_s"] for r in rs]), "M": log_slope(ns, [r["memory_bytes"] for r in rs])})
    text = ["Exponent k of the fit y ~ n^k (least squares on log-log) over the n shown: Q = query time per ray, "
            "N_I, P = build time, M = memory. Table 1 (average case, Poisson) predicts Q, N_I ~ n^0 for the "
            "heuristic algorithms (octree up to log n), P ~ n (grid) .. n^(7/3) log n (ray coherence), M ~ n "
            "(n^(7/3) for ray coherence); Table 2 (worst case) Q ~ n. Small build times are noisy (timer, "
            "load from other processes): read P's exponent with care below about 0.1 s.", "",
            md_table(fits, [("algorithm", "algorithm", "s"), ("scene", "scene", "s"), ("n", "n", "s"),
                            ("Q", "Q exp.", ".2f"), ("N_I", "N_I exp.", ".2f"), ("P", "P exp.", ".2f"), ("M", "M exp.", ".2f")]),
            ""] + [f"- {s}" for s in skipped]
    return {"title": "Tables 1 and 2: growth exponents in n", "text": "\n".join(text), "rows": rows, "fits": fits}


def accuracy(out, seed, small, workers, progress, max_seconds=None) -> dict:
    """Target-ci trajectories, float32 against float64, the theory's tolerance against time.

    Into ``out``/accuracy: per algorithm (naive excepted) a target-ci run at c = 10 % (the relative
    95 % half-width of N_I against rays and query seconds), float32 against float64 (speed, largest
    t error [unit]) and the Poisson-model quadrature's tolerance against its evaluation time.
    Returns {title, text, rows}."""
    n = 5000 if small else 20000
    target, max_rays = (0.02, 40000) if small else (0.003, 1_000_000)
    rows, text = [], []
    cells = []
    for alg in sorted(ALGORITHMS):
        if alg == "naive":
            continue  # N_I = n for every ray: no variance to estimate
        origins = ALGORITHMS[alg].DEFAULT_ORIGINS
        sc = SceneSpec(kind="poisson", c=10.0, n=n, free_eye=origins == "eye", seed=seed)
        cell = paper_cell(alg, {}, 10.0, n, seed, origins, max_rays, target_ci=target, meta={"accuracy": "target"},
                          scene=sc, max_seconds=max_seconds)
        cell.rays["batch"] = 8192 if small else 32768
        cells.append(cell)
    traj = run_cells(out, "target", cells, workers, progress)
    rows += traj
    from .report import accuracy_table
    text += [f"### Relative half-width against time (c = 10 %, n = {n}, target {target}, at most {max_rays} rays)", "",
             "Each row: after that many rays, the relative 95 % half-width of N_I (batch means) and the query "
             "seconds so far. The half-width falls like 1/sqrt(rays): halving it costs four times the time.", "",
             accuracy_table(traj), "", "![accuracy against time](plots/accuracy_vs_time.png)", ""]
    # float32 against float64
    m = 10000 if small else 200000
    cells = []
    for alg in sorted(ALGORITHMS):
        origins = ALGORITHMS[alg].DEFAULT_ORIGINS
        sc = SceneSpec(kind="poisson", c=10.0, n=n, free_eye=origins == "eye", seed=seed)
        cells.append(paper_cell(alg, {"dtype": "float32"}, 10.0, n, seed, origins, m if alg != "naive" else m // 20,
                                meta={"accuracy": "dtype"}, metrics=("N_I", "hit_rate", "memory", "time", "t_error"),
                                scene=sc, max_seconds=max_seconds))
    f32 = run_cells(out, "dtype", cells, workers, progress)  # section parallel to the finite-scene one
    rows += f32
    text += ["### float32 against float64", "",
             "The same structure built with the kernel in float32 and in float64 (the reference, built only for this "
             "metric) on the same rays: speed, the largest |t32 - t64| among rays both answer with the same sphere, "
             "and the rays answered with a different sphere.", "",
             md_table(f32, [("algorithm", "algorithm", "s"), ("rays", "rays", "d"), ("rays_per_s", "float32 rays/s", ".3g"),
                            ("reference_rays_per_s", "float64 rays/s", ".3g"),
                            (lambda r: r["rays_per_s"] / r["reference_rays_per_s"] if r.get("reference_rays_per_s") else None, "speed-up", ".2f"),
                            ("t_error_max", "max |dt|", ".3g"), ("t_error_rel_max", "max |dt|/t", ".3g"),
                            ("index_mismatches", "other sphere", "d")]), ""]
    text += [theory_tolerance(), ""]
    return {"title": "What accuracy costs in time", "text": "\n".join(text), "rows": rows}


def theory_tolerance() -> str:
    """The quadrature tolerance of the theory's eq. 11 integral against its evaluation time."""
    try:
        from ..theory import provocative as tp
        integral = tp.provocative_expected_tests_integral
        closed = tp.provocative_expected_tests
    except (ImportError, AttributeError):
        return ("### Theory: quadrature tolerance against time\n\nskipped: core/theory has no quad-based function "
                "with a tol argument (provocative_expected_tests_integral) in this checkout.")
    from ..model.scene import rho_from_c
    out = []
    for c in (0.5, 10.0, 50.0):
        rho = rho_from_c(c)
        exact = closed(rho)
        for tol in (1e-2, 1e-4, 1e-6, 1e-8, 1e-10, 1e-12):
            reps, t0 = 0, time.perf_counter()
            while True:
                val = integral(rho, tol=tol)
                reps += 1
                if time.perf_counter() - t0 > 0.05 or reps >= 200:
                    break
            out.append({"c": c, "tol": tol, "value": val, "err": abs(val - exact) / exact,
                        "ms": 1000 * (time.perf_counter() - t0) / reps})
    return "\n".join(["### Theory: quadrature tolerance against time", "",
                      "provocative_expected_tests_integral (scipy quad, epsrel = tol) against the closed form "
                      "8/a^2 + 8/a + 4: relative error and milliseconds per evaluation.", "",
                      md_table(out, [("c", "c [%]", ".3g"), ("tol", "tol", ".0e"), ("value", "E[N_I]", ".10g"),
                                     ("err", "rel. error", ".2e"), ("ms", "ms / call", ".3f")])])


__all__ = ["ablations", "accuracy", "growth", "protocol", "theory_tolerance"]
