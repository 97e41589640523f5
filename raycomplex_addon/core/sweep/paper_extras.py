"""The measurements behind the paper report's explanations (see :mod:`paper`; each table's protocols
and their decomposition are :mod:`paper_protocol`'s): one-effect ablations on the unbounded scene,
growth exponents (Tables 1 and 2), and what accuracy costs in time.

Each function runs its cells as a resumable sweep in its own folder and returns a section:
``{"title", "text" (Markdown), "rows"}``; ``max_seconds`` caps each cell's wall time (None: no cap).
"""
from __future__ import annotations

import time

from ..accelerator import ALGORITHMS
from ..model.spec import SceneSpec
from .paper_cells import log_slope, paper_cell, run_cells
from .report import md_table


def ablations(out, seed, small, workers, progress, max_seconds=None) -> dict:
    """One effect of :data:`..measure.effects.EFFECTS` switched on at a time against the reference
    (the unbounded scene, exact cell criterion, width fixed in rho^(-1/3), mailbox, float64, origins
    in free space), into ``out``/ablations: for the grid of Table 3 at each c, the reference and one
    row per effect (the finite scene: the grid of n spheres with the width of the reference; the
    resolution rule: the pow2 rule's width for n = 8^k and just below, without the cube); for the
    provocative algorithm, the reference against the finite scene (free eye) and eq. 11's value.
    Every row names the effects it had on (``effects_on``).  ``small``: c = 10 %, 1,000 grid rays and
    300 provocative rays per row (each about 0.2 s on the compiled backend, loaded); else c = 1, 10, 50 % and 50,000 / 2,000 rays.
    Returns {title, text, rows}."""
    from ..measure.effects import EFFECTS, effects_on
    from ..measure.unbounded import GRID_CELL

    cs = (10.0,) if small else (1.0, 10.0, 50.0)
    rays, prov_rays = (1000, 300) if small else (50000, 2000)
    n = 2000 if small else 100000
    low, high = (8**4 - 200, 8**4) if small else (8**6 - 20000, 8**6)  # the pow2 rule's widest and narrowest cells
    ref = {"cell_test": "exact", "mailbox": True, "dtype": "float64"}
    metrics = ("N_I", "steps", "hit_rate", "memory", "time", "theory", "t_error")
    text, all_rows, so_far = [], [], []  # so_far: the folder's cells, so its results files hold every row

    def unb(c):
        return SceneSpec(kind="poisson", c=c, extent="unbounded", seed=seed)

    for c in cs:
        variants = [("reference", unb(c), ref, "outside"),
                    ("finite_scene", SceneSpec(kind="poisson", c=c, n=n, seed=seed),
                     {**ref, "resolution": "proportional", "k": 1.0 / GRID_CELL**3}, "outside"),
                    ("cell_criterion", unb(c), {**ref, "cell_test": "weak"}, "outside"),
                    ("resolution_rule", unb(c), {**ref, "pow2_n": low}, "outside"),
                    ("resolution_rule", unb(c), {**ref, "pow2_n": high}, "outside"),
                    ("mailbox", unb(c), {**ref, "mailbox": False}, "outside"),
                    ("float32", unb(c), {**ref, "dtype": "float32"}, "outside"),
                    ("origin_model", unb(c), ref, "volume")]
        cells = [paper_cell("grid", opts, c, sc.n, seed, origins, rays, meta={"ablation": name}, metrics=metrics,
                            scene=sc, max_seconds=max_seconds) for name, sc, opts, origins in variants]
        cells += [paper_cell("provocative", {}, c, 0, seed, "outside", prov_rays, meta={"ablation": "reference"},
                             metrics=metrics, scene=unb(c), max_seconds=max_seconds),
                  paper_cell("provocative", {}, c, n, seed, "eye", prov_rays, meta={"ablation": "finite_scene"},
                             metrics=metrics, max_seconds=max_seconds,
                             scene=SceneSpec(kind="poisson", c=c, n=n, free_eye=True, seed=seed))]
        so_far += cells
        rows = run_cells(out, f"one-effect-c{c:g}", cells, workers, progress, spec_cells=list(so_far))
        for r in rows:
            r["effects_on"] = effects_on({**r, "extent": r.get("extent", "finite")})
            base = next((q for q in rows if q["algorithm"] == r["algorithm"] and q["ablation"] == "reference"), None)
            r["vs_reference"] = r["N_I_mean"] / base["N_I_mean"] if base and base.get("N_I_mean") else None
            # the model has no walls: a finite row is read against its reference's value
            r["model_N_I"] = (base or {}).get("theory_N_I") if r.get("extent") != "unbounded" and r["algorithm"] == "grid" \
                else r.get("theory_N_I", r.get("theory_provocative_N_I"))
        all_rows += rows
        text += [f"### c = {c:g} %: one effect at a time against the unbounded reference", "",
                 md_table(rows, [("algorithm", "algorithm", "s"), ("ablation", "switched", "s"),
                                 (lambda r: ", ".join(r["effects_on"]) or "none (reference)", "effects on", "s"),
                                 (lambda r: "unbounded" if r.get("extent") == "unbounded" else f"n = {r['n']}", "scene", "s"),
                                 ("origins", "origins", "s"),
                                 (lambda r: _ablation_setting(r), "setting", "s"),
                                 ("rays", "rays", "d"), ("N_I_mean", "N_I", ".4g"), ("N_I_ci95", "+-", ".2g"),
                                 ("vs_reference", "/ reference", ".3f"), ("model_N_I", "Poisson model", ".4g"),
                                 ("hit_rate", "hit rate", ".3f"), ("index_mismatches", "other sphere", "d"),
                                 ("t_error_rel_max", "max |dt|/t", ".2g"),
                                 ("rays_per_s", "rays/s", ".3g")]), ""]
    text = ["Each row switches one effect on (column 'effects on', from core/measure/effects.py) and keeps the "
            "others at the reference: the unbounded scene (every ray hits; its horizon misses would be counted), "
            f"the exact cell criterion, a grid width of {GRID_CELL} rho^(-1/3), the mailbox, float64 and origins in "
            "free space. '/ reference' is N_I over the reference row's; 'Poisson model' the core's prediction "
            "(core/theory: the grid's E[N_I] for its width, criterion and mailbox; eq. 11 for provocative), "
            "which has no finite scene; 'other sphere' the rays whose sphere differs from float64's (float32 rounds "
            "every coordinate, and free eyes lie up to 500 mean free paths from 0: its largest |dt|/t is that "
            "rounding over a short t).", "",
            *[f"- **{k}**: {v}" for k, v in EFFECTS.items()], "",
            f"The resolution rule's rows use the pow2 rule's width for n = {low} and n = {high} spheres (about "
            "2 and 1 rho^(-1/3): the two ends of Table 3's sawtooth) on the unbounded scene, so the rule is "
            f"measured without the finite scene; the finite scene's row has n = {n} spheres and the reference's width "
            "(the proportional rule, k = 1/1.5^3).", ""] + text
    return {"title": "Deviations explained: one effect at a time", "text": "\n".join(text), "rows": all_rows}


def _ablation_setting(r: dict) -> str:
    o = r.get("set_options") or {}
    parts = [f"{k}={o[k]}" for k in ("cell_test", "mailbox", "dtype", "pow2_n") if k in o and r["algorithm"] == "grid"
             and (k == "pow2_n" or o[k] != {"cell_test": "exact", "mailbox": True, "dtype": "float64"}[k])]
    if "pow2_n" in o:
        from ..measure.unbounded import pow2_width
        from ..model.spec import make_field

        parts.append(f"width {pow2_width(make_field(SceneSpec(kind='poisson', c=r['c'], extent='unbounded')), o['pow2_n']):.3f}")
    return ", ".join(parts) or "-"


MEMORY_BUDGET = 1e9  # bytes of a structure above which growth() stops increasing n (24 GB machines)
# Rays of a worst-case row (full run; Poisson rows: 20000).  There every ray tests n or nearly n spheres
# (N_I's 95 % half-width is well under 1 % at this count) and costs O(n): 20000 rays made the Voronoi
# packed row at n = 3200 11 s of query.  Not for the algorithms that complete their structure by demand
# (LAZY_STRUCTURES): their query time per ray holds the build of what the rays reach, so it depends on
# the count.
WORST_RAYS = 4000
LAZY_STRUCTURES = ("ray_classification", "ray_coherence")  # lists built for the cells the rays reach; the eye cube


def growth(out, seed, small, workers, progress, max_seconds=None) -> dict:
    """Fitted log-log slopes in n (Tables 1 and 2).

    For each registered algorithm, on Poisson scenes (c = 10 %) and on the packed and common-point worst
    cases, measures query time per ray [s], N_I, build time [s] and memory [bytes] over growing n and fits
    the exponent k of y ~ n^k; 20000 rays a row, WORST_RAYS on the worst cases but for LAZY_STRUCTURES
    (small: 1000).  A size is skipped, with its reason in the text, when the previous one took
    longer than the time budget (20 s small, 60 s; small: or would, its time extrapolated like its memory), when memory extrapolated like n (Poisson) or n^2
    (worst cases) would pass MEMORY_BUDGET, or when its build runs out of memory; naive stops at n = 16000.
    Returns {title, text, rows, fits}."""
    rays = 1000 if small else 20000
    worst_rays = rays if small else WORST_RAYS
    poisson_n = [1000, 4000] if small else [2000, 8000, 32000, 128000]
    worst_n = [100, 400] if small else [200, 800, 3200]
    budget = 20.0 if small else 60.0  # seconds of build + query above which larger n are skipped
    rows, skipped, so_far = [], [], []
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
                    m = worst_rays if kind == "worst" and alg not in LAZY_STRUCTURES else rays
                    cell = paper_cell(alg, {}, 10.0, n, seed, origins, m, meta={"growth": kind}, scene=sc,
                                      max_seconds=max_seconds)
                    try:
                        so_far.append(cell)
                        rows += run_cells(out, f"growth-{alg}", [cell], workers, progress, spec_cells=list(so_far))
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
            "load from other processes): read P's exponent with care below about 0.1 s. "
            f"Rays a row: {rays}" + ("" if small else f", {worst_rays} on the worst cases (every ray tests about n spheres) "
            f"but for {' and '.join(LAZY_STRUCTURES)}, whose query time holds the build of what the rays reach") + ".", "",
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
    so_far = list(cells)  # the folder's cells, so its results files hold every row
    traj = run_cells(out, "target", cells, workers, progress, spec_cells=list(so_far))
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
    so_far += cells
    f32 = run_cells(out, "dtype", cells, workers, progress, spec_cells=list(so_far))  # parallel to the finite-scene one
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


__all__ = ["ablations", "accuracy", "growth", "theory_tolerance"]
