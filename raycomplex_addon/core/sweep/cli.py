"""The ``run`` and ``paper`` commands of ``scripts/sweep.py`` (argument parsing and exit codes).

Exit codes: 0 done, 2 bad arguments or spec (one line on stderr), 130 interrupted (Ctrl-C: the
finished cells are kept in DIR, a re-run resumes).
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path


def _spec_path(text: str) -> Path:
    from .spec import builtin_spec
    p = Path(text)
    if p.suffix == ".toml" or p.exists():
        return p
    return builtin_spec(text)


def _out_dir(text: str) -> str:
    if not text.strip():  # "" would write the results into the current folder
        raise argparse.ArgumentTypeError(f"must be a folder path, got {text!r}")
    return text


def _int_at_least(low: int):
    def convert(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}")
        return v
    convert.__name__ = f"integer >= {low}"
    return convert


def _bytes(text: str) -> int:
    from ..accelerator import parse_bytes
    try:
        return parse_bytes(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be {exc}, got {text!r}") from None


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds >= 0 (0: no cap), got {text!r}")
    return v


def _interrupted(out) -> int:
    from .store import Store
    kept = len(Store(out).finished())
    print(f"\ninterrupted: {kept} finished cells kept in {out}; run the same command again to resume", file=sys.stderr)
    return 130


def cmd_run(argv, Parser, fail) -> int:
    from .execute import ProgressBar, run_sweep
    from .spec import SpecError, parse_file

    p = Parser(prog="sweep.py run", description="Run a sweep spec into an output folder (resumable).")
    p.add_argument("spec", help="a spec file (TOML) or the name of a built-in spec (default)")
    p.add_argument("--out", type=_out_dir, required=True, help="output folder (results.csv/json, report.md, plots/, cells/)")
    p.add_argument("--workers", type=_int_at_least(1), default=None, help="processes (default: all cores; 1: this process)")
    p.add_argument("--scheduler", default=None, help="address of a Dask distributed scheduler to submit cells to")
    p.add_argument("--max-memory", type=_bytes, default=None,
                   help="memory limit of every structure, e.g. 4G (default: half the memory available); "
                        "a cell above it is recorded as failed")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-wait", action="store_true",
                   help="if another run is writing into --out, fail at once (default: wait for it, then resume)")
    args = p.parse_args(argv)
    try:
        spec = parse_file(_spec_path(args.spec))
        if args.max_memory is not None:  # an execution option: the cells' keys do not change
            spec.cells = [c if "max_memory" in c.options else replace(c, options={**c.options, "max_memory": args.max_memory})
                          for c in spec.cells]
        rows = run_sweep(spec, args.out, workers=args.workers, scheduler=args.scheduler,
                         progress=ProgressBar(enabled=not args.quiet), wait=not args.no_wait)
    except KeyboardInterrupt:
        return _interrupted(args.out)
    except (SpecError, ValueError, ImportError, OSError) as exc:
        fail(str(exc))
    print(f"{len(rows)} cells in {args.out}: results.csv, results.json, report.md, plots/")
    return 0


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def cmd_paper(argv, Parser, fail) -> int:
    """``sweep.py paper``: parse ``argv`` and run :func:`paper.run_paper` into ``--out``.

    Options: ``--tables``, ``--c`` [%], ``--n``, ``--rays``, ``--target-ci``, ``--quick``,
    ``--max-row-seconds`` [s], ``--workers``, ``--seed``, ``--extras`` (auto: only for a full run),
    ``--quiet``.  Prints the side-by-side text and returns 0.  Workers, occupancies and counts are
    checked before anything runs; a ValueError, ImportError or OSError goes to ``fail`` (one line,
    exit 2); Ctrl-C returns 130 with the finished cells kept."""
    from .execute import ProgressBar
    from .paper import run_paper

    p = Parser(prog="sweep.py paper", description="Reproduce the paper's Tables 3 to 6 side by side with its values.")
    p.add_argument("--out", type=_out_dir, required=True)
    p.add_argument("--tables", type=_ints, default=[3, 4, 5, 6], help="tables to run, e.g. 3,6")
    p.add_argument("--c", "--occupancy", dest="c", type=_floats, default=None,  # --occupancy: works under Blender too
                   help="occupancies [%%] (default: the paper's)")
    p.add_argument("--n", type=_ints, default=None, help="sphere counts (default: each table's)")
    p.add_argument("--rays", type=_int_at_least(1), default=None, help="rays per row (default 10^6; --quick: 10000)")
    p.add_argument("--target-ci", type=float, default=None,
                   help="stop each row when the relative 95 %% half-width of N_I is below this (max: --rays)")
    p.add_argument("--quick", action="store_true", help="a reduced run of about a minute")
    p.add_argument("--max-row-seconds", type=_seconds, default=None,
                   help="wall-time cap per row (default 180, --quick 10; 0: none); capped rows are marked")
    p.add_argument("--workers", type=_int_at_least(1), default=None, help="processes (default: this one, its kernels on every core; K > 1: a pool of K per sweep)")
    p.add_argument("--seed", type=_int_at_least(0), default=1)
    p.add_argument("--extras", choices=("auto", "yes", "no"), default="auto",
                   help="ablations, Tables 1 and 2, accuracy against time (auto: not with --c/--n/--tables)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    try:
        for t in args.tables:
            if t not in (3, 4, 5, 6):
                raise ValueError(f"--tables: the paper's simulation tables are 3, 4, 5 and 6, got {t}")
        if args.target_ci is not None and not 0 < args.target_ci < 1:  # NaN fails it too
            raise ValueError(f"--target-ci must be in (0, 1), got {args.target_ci}")
        for c in args.c or []:
            if not 0 < c < 100:
                raise ValueError(f"--c: occupancy must be in (0, 100) per cent, got {c}")
        for n in args.n or []:
            if n < 1:
                raise ValueError(f"--n: sphere counts must be >= 1, got {n}")
        subset = args.c is not None or args.n is not None or args.tables != [3, 4, 5, 6]
        extras = args.extras == "yes" or (args.extras == "auto" and not subset)
        text = run_paper(args.out, tables=args.tables, cs=args.c, ns=args.n, rays=args.rays, target_ci=args.target_ci,
                         quick=args.quick, workers=args.workers, seed=args.seed, extras=extras,
                         progress=ProgressBar(enabled=not args.quiet), max_row_seconds=args.max_row_seconds)
    except KeyboardInterrupt:
        return _interrupted(args.out)
    except (ValueError, ImportError, OSError) as exc:
        fail(str(exc))
    print(text)
    return 0
