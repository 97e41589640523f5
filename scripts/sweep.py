"""Headless measurements: ``python scripts/sweep.py -- COMMAND ...`` (or ``blender -b -P scripts/sweep.py -- ...``).

Commands:
  measure   build one algorithm on one Poisson scene, shoot rays, print one record (table or JSON)
  demo      the README's main job: naive against provocative, measured and against the theory
  stability the hard-case catalogue, every algorithm scored against an exact reference (exit 1 on a mismatch):
            stability [--algorithms LIST] [--dtype float64,float32] [--families LIST] [--out DIR] [--reduced]
  run       run a sweep spec (TOML, or a built-in name such as "default") into an output folder:
            run SPEC --out DIR [--workers K] [--scheduler ADDRESS]
  paper     reproduce the paper's Tables 3 to 6 (and measure Tables 1 and 2's growth exponents):
            paper --out DIR [--tables 3,4,5,6] [--c LIST] [--n LIST] [--rays M] [--target-ci X]
                  [--quick] [--workers K]
  complexity  section 4's worst case: the 2D complementer plane against the heuristics, the 3D count,
            the lower bound; log-log plots and a Markdown summary: complexity --out DIR [--full]
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # blender -P does not add it; python does
import _cli  # noqa: F401  (puts the repository on sys.path)
from _cli import arg_type, fail, out_dir, script_args, table, to_json

from raycomplex_addon.core import ALGORITHMS, ORIGIN_MODELS
from raycomplex_addon.core.accelerator import Boolean, Integer, Number, Option
from raycomplex_addon.core.measure.loop import RECORD_KEYS, measure
from raycomplex_addon.core.model.spec import SceneSpec, make_scene


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _point(text: str) -> tuple[float, float, float]:
    v = _floats(text)
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"expected x,y,z, got {text!r}")
    return tuple(v)


SEED = arg_type(Integer(0), "seed")
COUNT = arg_type(Integer(0), "count")
POSITIVE = arg_type(Number(0.0, open_lo=True), "positive number")


def option_type(algorithm: str, key: str, opt: Option):
    """The argparse type of an algorithm option: its declaration parses and range-checks it."""
    return arg_type(lambda text: opt.parse(algorithm, key, text), key)


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, non-zero exit
        fail(f"{self.prog}: {message}")


def measure_parser(algorithm: str | None) -> Parser:
    p = Parser(prog="sweep.py measure", description="Measure one algorithm on one Poisson scene.")
    p.add_argument("--algorithm", required=True, choices=sorted(ALGORITHMS))
    # --occupancy is the spelling that works under Blender too: Cycles parses the arguments after --
    # with abbreviations and takes --c for its own --cycles-* options
    p.add_argument("--c", "--occupancy", dest="c", type=float, required=True, help="occupancy [%%], in (0, 100)")
    p.add_argument("--n", type=COUNT, default=None,
                   help="number of spheres (expected number for --count poisson); not used with --extent unbounded")
    p.add_argument("--rays", type=COUNT, required=True, help="rays (with --target-ci: the most rays)")
    p.add_argument("--target-ci", type=float, default=None,
                   help="stop at this relative 95 %% half-width of N_I, in (0, 1); the record says the rays it took")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--origins", choices=ORIGIN_MODELS, default=None,
                   help="origin model (default: volume; eye for the provocative algorithm)")
    p.add_argument("--radius", type=POSITIVE, default=1.0, help="sphere radius r")
    p.add_argument("--radii", type=_floats, default=None, help="radius mix, e.g. 1,2 (section 5.4)")
    p.add_argument("--proportions", type=_floats, default=None, help="proportions of the radius mix, e.g. 0.8,0.2")
    p.add_argument("--count", choices=("fixed", "poisson"), default="fixed")
    p.add_argument("--eye", type=_point, default=None, help="eye x,y,z for --origins eye (default: the cube's centre)")
    p.add_argument("--free-eye", action="store_true",
                   help="condition the scene on the eye lying in free space (remove spheres containing it)")
    p.add_argument("--format", choices=("table", "json"), default="table")
    u = p.add_argument_group("unbounded scene (--extent unbounded: no walls, no finite-scene effect)")
    u.add_argument("--extent", choices=("finite", "unbounded"), default="finite",
                   help="finite: n spheres in a cube; unbounded: the Poisson field generated where rays go")
    # prefixed names: algorithm options become flags too (ray classification has a --horizon of its own)
    u.add_argument("--unbounded-horizon", dest="horizon", type=POSITIVE, default=None,
                   help="unbounded: how far a ray looks before it is a miss [unit] (default 40 mean free paths)")
    u.add_argument("--unbounded-width", dest="width", type=POSITIVE, default=None,
                   help="unbounded grid: cell width in units of rho^(-1/3) (default 1.5)")
    if algorithm in ALGORITHMS:
        group = p.add_argument_group(f"{algorithm} options")
        for key, opt in ALGORITHMS[algorithm].all_options().items():
            if key == "eye":
                continue  # the eye of the rays is the algorithm's eye
            flag = "--" + key.replace("_", "-")
            kind = option_type(algorithm, key, opt)
            text = f"{opt.help} ({opt.allowed}; default {opt.default})" if opt.allowed else opt.help
            if isinstance(opt.type, Boolean):  # --mailbox, --mailbox false, --no-mailbox
                group.add_argument(flag, dest=f"opt_{key}", nargs="?", const=True, type=kind, default=opt.default, help=text)
                group.add_argument("--no-" + flag[2:], dest=f"opt_{key}", action="store_false", help=argparse.SUPPRESS)
            else:
                group.add_argument(flag, dest=f"opt_{key}", type=kind, default=opt.default, help=text)
    return p


def cmd_measure(argv: list[str]) -> int:
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--algorithm")
    known, _ = pre.parse_known_args(argv)
    args = measure_parser(known.algorithm).parse_args(argv)
    options = {k[4:]: v for k, v in vars(args).items() if k.startswith("opt_")}
    if args.proportions is not None and args.radii is None:
        fail(f"proportions need radii, got proportions={args.proportions!r} without radii")
    if args.extent == "unbounded":
        return _measure_unbounded(args, options)
    if args.n is None:
        fail("sweep.py measure: the following arguments are required: --n (for --extent finite)")
    try:
        spec = SceneSpec(kind="poisson", c=args.c, n=args.n, seed=args.seed, count=args.count,
                         radii=tuple(args.radii) if args.radii is not None else (args.radius,),
                         proportions=None if args.proportions is None else tuple(args.proportions),
                         free_eye=args.free_eye, eye=args.eye)
        # scene and rays from one seed, independent of the algorithm: records of two algorithms pair ray for ray
        rec = measure(args.algorithm, make_scene(spec), rays=args.rays, origins=args.origins, seed=args.seed,
                      eye=args.eye, target_ci=args.target_ci, **options)
        rec["free_eye"] = spec.free_eye
    except (ValueError, ImportError) as exc:
        fail(str(exc))
    return print_record(rec, args.format)


def print_record(rec: dict, fmt: str) -> int:
    """One record on stdout: a JSON line, or aligned "key  value" lines."""
    if fmt == "json":
        print(to_json(rec))
    else:
        width = max(len(k) for k in rec)
        for key, value in rec.items():
            print(f"{key.ljust(width)}  {value:.6g}" if isinstance(value, float) else f"{key.ljust(width)}  {value}")
    return 0


def _measure_unbounded(args, options: dict) -> int:
    """``measure --extent unbounded``: the record, the theory's value where one exists, the horizon's misses."""
    from raycomplex_addon.core.measure.unbounded import GRID_CELL, UnboundedError, check_algorithm, measure_unbounded, theory
    from raycomplex_addon.core.model.spec import make_field
    from raycomplex_addon.core.model.unbounded import unbounded_rays

    for flag, value in (("--n", args.n), ("--target-ci", args.target_ci), ("--radii", args.radii), ("--eye", args.eye)):
        if value is not None:
            fail(f"{flag} is not used with --extent unbounded (no cube; each ray has its own eye), got {flag} {value}")
    if args.count != "fixed" or args.free_eye:
        fail("--count and --free-eye are not used with --extent unbounded (origins 'outside' are in free space)")
    try:
        check_algorithm(args.algorithm)
        spec = SceneSpec(kind="poisson", c=args.c, extent="unbounded", horizon=args.horizon, seed=args.seed,
                         radii=(args.radius,))
        field = make_field(spec)
        origins = args.origins or "outside"
        rays = unbounded_rays(field, args.rays, origins=origins, seed=args.seed)
        opts = {}
        if args.algorithm == "grid":
            opts = {"cell_test": options.get("cell_test", "exact"), "mailbox": options.get("mailbox", True),
                    "width": GRID_CELL if args.width is None else args.width}
        elif args.width is not None:
            fail(f"--unbounded-width is the unbounded grid's cell width, not used by {args.algorithm}")
        rec = {k: v for k, v in measure_unbounded(args.algorithm, field, rays, options=opts).items() if not k.startswith("_")}
        rec["theory"] = theory(args.algorithm, field, rays.model, opts)
        if rec["theory"] is not None:  # the theory has no horizon: with misses the comparison is off
            rec["theory_in_ci95"] = (bool(abs(rec["N_I_mean"] - rec["theory"]) <= rec["N_I_ci95"])
                                     if rec["horizon_misses"] == 0 else None)
    except (UnboundedError, ValueError) as exc:
        fail(str(exc))
    return print_record(rec, args.format)


def cmd_demo(argv: list[str]) -> int:
    """Naive against provocative from an eye at the centre, at a low and a high occupancy."""
    p = Parser(prog="sweep.py demo", description="Naive against provocative: a small measurement.")
    p.add_argument("--n", type=COUNT, default=20000)
    p.add_argument("--rays", type=COUNT, default=20000)
    p.add_argument("--c", "--occupancy", dest="c", type=_floats, default=[5.0, 10.0, 50.0], help="occupancies [%%]")
    p.add_argument("--seed", type=SEED, default=1)
    p.add_argument("--format", choices=("table", "json"), default="table")
    args = p.parse_args(argv)
    from raycomplex_addon.core.theory import provocative_expected_tests

    rows = []
    try:
        for c in args.c:
            # the analysis assumes the eye in free space: an eye inside a sphere hits that sphere's exit
            scene = make_scene(SceneSpec(kind="poisson", n=args.n, c=c, seed=args.seed, free_eye=True))
            for alg in ("naive", "provocative"):
                rec = measure(alg, scene, rays=args.rays, origins="eye", seed=args.seed)
                rec["theory"] = provocative_expected_tests(scene.rho) if alg == "provocative" else float(scene.n)
                rows.append(rec)
    except (ValueError, ImportError) as exc:
        fail(f"sweep.py demo: {exc}")
    if args.format == "json":
        for rec in rows:
            print(to_json(rec))
        return 0
    print(f"Rays from an eye at the centre of a cube of {args.n} spheres (r = 1, the eye in free space);")
    print("N_I = ray-sphere tests per ray, with its 95 % confidence half-width.")
    print("theory: naive tests all n; provocative 8/a^2 + 8/a + 4 (a = rho pi r^3) for an unbounded scene,")
    print("so a finite scene, where rays can leave without a hit, needs fewer tests at low occupancy.\n")
    for rec in rows:
        rec["ni"] = f"{rec['N_I_mean']:.1f} +- {rec['N_I_ci95']:.1f}"
    print(table(rows, [("algorithm", "algorithm", "s"), ("c", "c [%]", ".3g"), ("n", "n", "d"), ("rays", "rays", "d"),
                       ("ni", "N_I (95 %)", "s"), ("theory", "theory N_I", ".1f"), ("hit_rate", "hit rate", ".3f"),
                       ("rays_per_s", "rays/s", ".3g"), ("build_s", "build [s]", ".3f"), ("memory_bytes", "memory [B]", "d")]))
    return 0


def _sweep_cli():
    from raycomplex_addon.core.sweep import cli
    return cli


def cmd_run(argv: list[str]) -> int:
    """Run a sweep spec (see raycomplex_addon/core/sweep/cli.py)."""
    return _sweep_cli().cmd_run(argv, Parser, fail)


def cmd_paper(argv: list[str]) -> int:
    """The paper's tables (see raycomplex_addon/core/sweep/cli.py)."""
    return _sweep_cli().cmd_paper(argv, Parser, fail)


def cmd_complexity(argv: list[str]) -> int:
    """The worst-case report (see raycomplex_addon/core/worstcase/report.py)."""
    p = Parser(prog="sweep.py complexity", description="Section 4: the price of logarithmic time, measured.")
    p.add_argument("--out", type=out_dir, required=True, help="output folder (plots, summary.md, records.json)")
    p.add_argument("--full", action="store_true", help="the fuller mode (n up to 256 in 2D, 32 in 3D; many minutes)")
    p.add_argument("--smoke", action="store_true", help="tiny sizes (seconds; for tests)")
    args = p.parse_args(argv)
    from raycomplex_addon.core.worstcase.report import complexity_report
    try:
        complexity_report(args.out, "full" if args.full else "smoke" if args.smoke else "quick")
    except (ValueError, OSError) as exc:
        fail(str(exc))
    return 0


COMMANDS = {"measure": cmd_measure, "demo": cmd_demo, "run": cmd_run, "paper": cmd_paper, "complexity": cmd_complexity}


def cmd_stability(argv: list[str]) -> int:
    """The stability report (see raycomplex_addon/core/measure/stability.py): 1 when a row fails."""
    from raycomplex_addon.core.measure import stability
    from raycomplex_addon.core.model.hard_cases import FAMILIES

    def names(known):
        def parse(text):
            got = [x.strip() for x in text.split(",") if x.strip()]
            bad = [x for x in got if x not in known]
            if bad or not got:
                raise argparse.ArgumentTypeError(f"expected a comma-separated list of {', '.join(known)}; got {text!r}")
            return got
        return parse

    p = Parser(prog="sweep.py stability", description="Hard cases: every algorithm against an exact reference.")
    p.add_argument("--algorithms", type=names(list(stability.OPTION_SETS)), default=None, help="default: all")
    p.add_argument("--dtype", type=names(list(stability.DTYPES)), default=list(stability.DTYPES))
    p.add_argument("--families", type=names(list(FAMILIES)), default=None, help="default: all")
    p.add_argument("--out", default=None, help="folder for report.md and results.json")
    p.add_argument("--reduced", action="store_true", help="the small catalogue CI runs")
    args = p.parse_args(argv)
    if args.out and os.path.exists(args.out) and not os.path.isdir(args.out):
        fail(f"--out must be a folder, got the file {args.out!r}")
    summaries, rows = stability.run(args.algorithms, args.dtype, args.reduced, args.families,
                                    log=lambda text: print(text + "\n", flush=True))
    print(stability.summary_line(rows))
    if args.out:
        try:
            stability.write(args.out, summaries, rows, "sweep.py -- stability " + " ".join(argv),
                            dict(reduced=args.reduced, dtypes=args.dtype, algorithms=args.algorithms, families=args.families))
        except OSError as exc:
            fail(f"cannot write {args.out}: {exc}")
    return 1 if stability.failed(rows) else 0


COMMANDS["stability"] = cmd_stability


def cmd_accuracy(argv: list[str]) -> int:
    """What accuracy costs in time (see raycomplex_addon/core/measure/accuracy.py)."""
    from raycomplex_addon.core.measure import accuracy

    def algorithms(text):
        got = [x.strip() for x in text.split(",") if x.strip()]
        bad = [x for x in got if x not in ALGORITHMS]
        if bad or not got:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of {', '.join(sorted(ALGORITHMS))}; "
                                             f"got {text!r}")
        return got

    def targets(text):
        got = _floats(text)
        if not got or any(not 0 < x < 1 for x in got):  # NaN fails it too
            raise argparse.ArgumentTypeError(f"expected relative half-widths in (0, 1), got {text!r}")
        return sorted(set(got), reverse=True)

    p = Parser(prog="sweep.py accuracy", description="What accuracy costs in time: half-width of N_I against seconds.")
    p.add_argument("--algorithms", type=algorithms, default=["grid", "octree", "voronoi", "provocative"])
    p.add_argument("--c", "--occupancy", dest="c", type=float, default=5.0, help="occupancy [%%], in (0, 100)")
    p.add_argument("--n", type=COUNT, default=10000, help="number of spheres")
    p.add_argument("--targets", type=targets, default=list(accuracy.TARGETS), help="relative 95 %% half-widths")
    p.add_argument("--max-rays", type=COUNT, default=accuracy.PAPER_RAYS, help="rays at most per algorithm")
    p.add_argument("--max-seconds", type=POSITIVE, default=60.0, help="wall seconds at most per algorithm")
    p.add_argument("--knob-rays", type=COUNT, default=20000, help="rays for the cell-criterion and float32 tables")
    p.add_argument("--no-knobs", action="store_true", help="only the rays against time")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--out", default=None, help="folder for report.md, results.json and accuracy.png")
    args = p.parse_args(argv)
    if args.out and os.path.exists(args.out) and not os.path.isdir(args.out):
        fail(f"--out must be a folder, got the file {args.out!r}")
    try:
        result = accuracy.report(args.algorithms, c=args.c, n=args.n, seed=args.seed, targets=args.targets,
                                 max_rays=args.max_rays, max_seconds=args.max_seconds, knob_rays=args.knob_rays,
                                 knobs=not args.no_knobs)
    except (ValueError, ImportError) as exc:
        fail(str(exc))
    print(accuracy.text_table(result))
    if args.out:
        try:
            accuracy.write(args.out, result, "sweep.py -- accuracy " + " ".join(argv))
        except OSError as exc:
            fail(f"cannot write {args.out}: {exc}")
    return 0


COMMANDS["accuracy"] = cmd_accuracy


def main(argv: list[str] | None = None) -> int:
    args = script_args(argv)
    if not args or args[0] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if args else 2
    if args[0] not in COMMANDS:
        fail(f"unknown command {args[0]!r}; commands: {', '.join(COMMANDS)}")
    return COMMANDS[args[0]](args[1:])


if __name__ == "__main__":
    sys.exit(main())
