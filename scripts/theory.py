"""The Poisson-model analysis on the command line (issue 6; raycomplex_addon/core/theory).

  python scripts/theory.py -- provocative --c C [--r R] [--radii R1,R2 --proportions P1,P2] [--format json|table]
  python scripts/theory.py -- grid --c C --a A [--r R] [--cell-test exact|weak] [--mailbox/--no-mailbox]
                              [--origin volume|outside] [--format json|table]
  python scripts/theory.py -- voronoi --c C [--r R] [--format json|table]

Also under ``blender -b -P scripts/theory.py -- ...`` (there spell ``--c`` as ``--occupancy``).  c is the occupancy in per cent; lengths in the
scene's unit.  Bad arguments exit with status 2 and a one-line message.
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # blender -P does not add it; python does
import _cli  # noqa: F401  (repo root on sys.path)
from _cli import fail, script_args, table, to_json


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, non-zero exit
        fail(message)


def _floats(text):
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="theory.py", description="Poisson-model predictions of E[N_I] (section 5)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in ("provocative", "grid", "voronoi"):
        s = sub.add_parser(name)
        # --occupancy: the spelling that works under Blender too (Cycles takes --c for its --cycles-* options)
        s.add_argument("--c", "--occupancy", dest="c", type=float, required=True, help="occupancy [%%]")
        s.add_argument("--r", type=float, default=1.0, help="sphere radius")
        s.add_argument("--format", choices=("table", "json"), default="table")
        if name == "provocative":
            s.add_argument("--radii", type=_floats, default=None, help="mixed radii r1,r2,... (section 5.4)")
            s.add_argument("--proportions", type=_floats, default=None, help="their proportions p1,p2,...")
        if name == "grid":
            s.add_argument("--a", type=float, required=True, help="cell width")
            s.add_argument("--cell-test", choices=("exact", "weak"), default="exact")
            s.add_argument("--mailbox", action=argparse.BooleanOptionalAction, default=True)
            s.add_argument("--origin", choices=("volume", "outside"), default="volume")
        if name == "voronoi":
            s.add_argument("--origin", choices=("volume", "outside"), default="volume")
    return p


def run(args) -> list[dict]:
    from raycomplex_addon.core import rho_from_c
    from raycomplex_addon.core import theory

    if not 0.0 < args.c < 100.0:
        raise ValueError(f"c must be in (0, 100) per cent, got c={args.c!r}")
    if not args.r > 0:
        raise ValueError(f"r must be > 0, got r={args.r!r}")
    if args.command == "provocative":
        if args.radii is not None:
            rho = rho_from_c(args.c, args.radii, args.proportions)
            val = theory.mixed_expected_tests(rho, args.radii, args.proportions)
            return [{"c": args.c, "rho": rho, "radii": args.radii, "proportions": args.proportions, "exact": val,
                     "method": "exact integral (numerical), mixed radii"}]
        if args.proportions is not None:
            raise ValueError("--proportions needs --radii")
        from raycomplex_addon.core.theory.provocative import summary

        return [summary(rho_from_c(args.c, args.r), args.r)]
    rho = rho_from_c(args.c, args.r)
    if args.command == "grid":
        rec = theory.grid_expected_tests(rho, args.r, args.a, args.cell_test, args.mailbox, args.origin)
    else:
        rec = theory.voronoi_expected_tests(rho, args.r, args.origin)
    return [{"c": args.c, "rho": rho, "r": args.r, **rec}]


COLUMNS = {
    "provocative": [("c", "c [%]", "g"), ("alpha", "alpha", ".4g"), ("eq18_lower", "eq.18 lower", ".6g"),
                    ("exact", "exact", ".6g"), ("eq18_upper", "eq.18 upper", ".6g"),
                    ("exact_minus_eq18_lower", "exact-lower", ".4g"), ("eq17_printed", "eq.17 printed", ".6g")],
    "grid": [("c", "c [%]", "g"), ("a", "a", ".4g"), ("cell_test", "cells", "s"), ("mailbox", "mailbox", "") ,
             ("N_I", "E[N_I]", ".4g"), ("lower", "lower", ".4g"), ("upper", "upper", ".4g"), ("cells", "cells visited", ".4g"),
             ("exact", "exact", "")],
    "voronoi": [("c", "c [%]", "g"), ("N_I", "E[N_I] (approx.)", ".4g"), ("cells", "cells visited", ".4g"),
                ("list", "spheres/cell", ".4g")],
}


def main(argv=None) -> None:
    args = parser().parse_args(script_args(argv))
    try:
        rows = run(args)
    except ValueError as exc:
        fail(str(exc))
    if args.format == "json":
        for row in rows:
            print(to_json(row))
        return
    cols = COLUMNS[args.command]
    if args.command == "provocative" and "radii" in rows[0]:
        cols = [("c", "c [%]", "g"), ("exact", "exact (mixed radii)", ".6g")]
    print(table([{k: (str(v) if isinstance(v, bool) else v) for k, v in row.items()} for row in rows],
                [(k, h, "s" if f == "" else f) for k, h, f in cols]))


if __name__ == "__main__":
    main()
