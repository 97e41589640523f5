"""Benchmarks: ``python scripts/bench.py -- [CASE ...] [--list] [--quick]``.

Times named cases and prints a table and one JSON record per case (``--json-only`` for just the
records).  Each module of ``scripts/benchcases/`` contributes its cases (a ``CASES`` dict of
functions taking the parsed arguments and returning records).  This is how the issues' "figures to
reach" are measured; it is not part of the test suite.  Run it on a quiet machine, and compare
contestants within one run rather than across runs.

Besides ``CASES``, a module may declare optional hooks: ``ARGS`` (a list of ``(flags, kwargs)`` for
``argparse``: case-specific flags such as ``--n``; modules naming the same flag share it, the first
declaration wins), ``HEADER`` (a function returning a dict merged into the header when one of the
module's cases runs: library versions) and ``COLUMNS`` (``{case: [(key, header, format), ...]}``,
that case's own table).  ``--format json`` prints the JSON lines only (as ``--json-only``),
``--format table`` the header and the tables only.
"""
from __future__ import annotations

import argparse
import importlib
import os
import platform
import pkgutil
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # blender -P does not add it; python does
import _cli  # noqa: F401
from _cli import fail, script_args, table, to_json

import benchcases


def case_modules() -> list:
    return [importlib.import_module(f"benchcases.{info.name}")
            for info in sorted(pkgutil.iter_modules(benchcases.__path__), key=lambda m: m.name)]


def all_cases() -> dict:
    cases = {}
    for mod in case_modules():
        for name, fn in getattr(mod, "CASES", {}).items():
            cases[name] = fn
    return cases


COLUMNS = [("case", "case", "s"), ("algorithm", "algorithm", "s"), ("n", "n", "d"), ("c", "c [%]", ".3g"),
           ("rays", "rays", "d"), ("rays_per_s", "rays/s", ".3g"), ("tests_per_s", "tests/s", ".3g"),
           ("N_I_mean", "N_I", ".4g"), ("build_s", "build [s]", ".3g"), ("memory_bytes", "memory [B]", "d"),
           ("note", "note", "s")]


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def header() -> dict:
    import numpy

    return {"machine": platform.machine(), "cpu": cpu_model(), "system": platform.system(),
            "python": platform.python_version(), "numpy": numpy.__version__, "cores": os.cpu_count(),
            "time": time.strftime("%Y-%m-%dT%H:%M:%S")}


def main(argv=None) -> int:
    modules = case_modules()
    cases = all_cases()
    p = argparse.ArgumentParser(prog="bench.py", description=__doc__.splitlines()[0])
    p.add_argument("cases", nargs="*", help=f"cases to run (default: all). Known: {', '.join(cases)}")
    p.add_argument("--list", action="store_true", help="list the cases and exit")
    p.add_argument("--quick", action="store_true", help="smaller sizes (for a smoke run)")
    p.add_argument("--json-only", action="store_true")
    p.add_argument("--format", choices=("json", "table"), default=None,
                   help="json: the JSON lines only (as --json-only); table: the header and the tables only")
    seen = set()
    for mod in modules:
        for flags, kwargs in getattr(mod, "ARGS", ()):
            if not seen.intersection(flags):
                p.add_argument(*flags, **kwargs)
                seen.update(flags)
    args = p.parse_args(script_args(argv))
    if args.format == "json":
        args.json_only = True
    if args.list:
        for name, fn in cases.items():
            print(f"{name:28s} {(fn.__doc__ or '').strip().splitlines()[0] if fn.__doc__ else ''}")
        return 0
    unknown = [c for c in args.cases if c not in cases]
    if unknown:
        fail(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(cases)}")
    selected = args.cases or list(cases)
    head = header()
    columns = {}
    for mod in modules:
        names = set(getattr(mod, "CASES", {})) & set(selected)
        if names and callable(getattr(mod, "HEADER", None)):
            head.update(mod.HEADER(args))
        columns.update({k: v for k, v in getattr(mod, "COLUMNS", {}).items() if k in names})
    as_table = args.format == "table"
    if as_table:
        print("  ".join(f"{k}: {v}" for k, v in head.items()))
    else:
        print(to_json({"header": head}))
    rows = []
    for name in selected:
        for rec in cases[name](args):
            rec = {"case": name, **rec}
            rows.append(rec)
            if not as_table:
                print(to_json(rec), flush=True)
    if not args.json_only and rows:
        # one table per column set, in the order the cases ran
        groups: dict = {}
        for rec in rows:
            groups.setdefault(rec["case"] if rec["case"] in columns else None, []).append(rec)
        for key, recs in groups.items():
            print()
            print(table(recs, columns.get(key, COLUMNS)))
    return 0


def run_and_leave(argv=None) -> int:
    """:func:`main`, then, when a case imported bpy, leave as the Blender test lane does: flush and
    ``os._exit``.  The bpy wheel can hang at interpreter exit (its global destructor waits for a
    thread), after the records are printed.  Returns the exit status when bpy was not imported."""
    try:
        code = main(argv)
    except SystemExit as exc:  # fail(): its one line is printed already
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:
        if "bpy" not in sys.modules:
            raise
        import traceback

        traceback.print_exc()
        code = 1
    if "bpy" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(run_and_leave())
