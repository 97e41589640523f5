"""Benchmarks: ``python scripts/bench.py -- [CASE ...] [--list] [--quick]``.

Times named cases and prints a table and one JSON record per case (``--json-only`` for just the
records).  Each module of ``scripts/benchcases/`` contributes its cases (a ``CASES`` dict of
functions taking the parsed arguments and returning records).  This is how the issues' "figures to
reach" are measured; it is not part of the test suite.  Run it on a quiet machine, and compare
contestants within one run rather than across runs.
"""
from __future__ import annotations

import argparse
import importlib
import os
import platform
import pkgutil
import sys
import time

import _cli  # noqa: F401
from _cli import fail, script_args, table, to_json

import benchcases


def all_cases() -> dict:
    cases = {}
    for info in sorted(pkgutil.iter_modules(benchcases.__path__), key=lambda m: m.name):
        mod = importlib.import_module(f"benchcases.{info.name}")
        for name, fn in getattr(mod, "CASES", {}).items():
            cases[name] = fn
    return cases


def header() -> dict:
    import numpy

    return {"machine": platform.machine(), "system": platform.system(), "python": platform.python_version(),
            "numpy": numpy.__version__, "cores": os.cpu_count(), "time": time.strftime("%Y-%m-%dT%H:%M:%S")}


def main(argv=None) -> int:
    cases = all_cases()
    p = argparse.ArgumentParser(prog="bench.py", description=__doc__.splitlines()[0])
    p.add_argument("cases", nargs="*", help=f"cases to run (default: all). Known: {', '.join(cases)}")
    p.add_argument("--list", action="store_true", help="list the cases and exit")
    p.add_argument("--quick", action="store_true", help="smaller sizes (for a smoke run)")
    p.add_argument("--json-only", action="store_true")
    args = p.parse_args(script_args(argv))
    if args.list:
        for name, fn in cases.items():
            print(f"{name:28s} {(fn.__doc__ or '').strip().splitlines()[0] if fn.__doc__ else ''}")
        return 0
    unknown = [c for c in args.cases if c not in cases]
    if unknown:
        fail(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(cases)}")
    head = header()
    print(to_json({"header": head}))
    rows = []
    for name in args.cases or list(cases):
        for rec in cases[name](args):
            rec = {"case": name, **rec}
            rows.append(rec)
            print(to_json(rec), flush=True)
    if not args.json_only and rows:
        print()
        print(table(rows, [("case", "case", "s"), ("algorithm", "algorithm", "s"), ("n", "n", "d"), ("c", "c [%]", ".3g"),
                           ("rays", "rays", "d"), ("rays_per_s", "rays/s", ".3g"), ("tests_per_s", "tests/s", ".3g"),
                           ("N_I_mean", "N_I", ".4g"), ("build_s", "build [s]", ".3g"), ("memory_bytes", "memory [B]", "d"),
                           ("note", "note", "s")]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
