"""The paper's tables and protocol as sweep cells: what :mod:`paper` and :mod:`paper_extras` share.

``paper_tables.toml`` holds Tables 3 to 6 (section 5.3) and their protocols; :data:`PROTOCOL` the
origin model and options of the default protocol; :func:`paper_cell` one row of them as a :class:`~.spec.Cell` on a
:class:`~..model.spec.SceneSpec` (by default the tables' scene: Poisson, fixed n, r = 1);
:func:`run_cells` runs cells as a resumable sweep into a folder (inside :func:`one_runner`: in this
process, on one shared :class:`~.runner.Runner`).  Nothing here imports its users.
"""
from __future__ import annotations

import contextlib
import math
from contextvars import ContextVar
from pathlib import Path

try:
    import tomllib
except ImportError:  # pragma: no cover
    tomllib = None

import numpy as np

from ..accelerator import ALGORITHMS
from ..model.spec import SceneSpec, canonical
from .execute import run_sweep
from .spec import DEFAULT_METRICS, Cell, Spec

TABLES_FILE = Path(__file__).with_name("paper_tables.toml")
PROTOCOL = {"origins": "volume", "grid": {"mailbox": False}}  # the default protocol's; the others: paper_tables.toml
_RUNNER: ContextVar = ContextVar("paper_runner", default=None)


@contextlib.contextmanager
def one_runner(runner):
    """Inside, every sweep of :func:`run_cells` (and :func:`shared_runner`'s callers) runs in this
    process on ``runner``: its scenes and structures are reused across sections, and the compiled
    kernels are loaded once, instead of in a new process pool per sweep.  ``runner`` None: no change."""
    token = _RUNNER.set(runner)
    try:
        yield runner
    finally:
        _RUNNER.reset(token)


def shared_runner():
    """The runner of the enclosing :func:`one_runner` (None outside one)."""
    return _RUNNER.get()


def paper_tables() -> dict[int, dict]:
    """Tables 3 to 6: title, algorithm, options, c, n, theory {c: [lo, hi]}, rows {(c, n): (N_I, M)},
    protocols {name: {description, origins, options, quick}} and effects {name: {effect, origins, options}}
    (see the file's header)."""
    data = tomllib.loads(TABLES_FILE.read_text(encoding="utf-8"))
    out = {}
    for key, t in data.items():
        k = int(key.replace("table", ""))
        out[k] = {"title": t["title"], "algorithm": t["algorithm"], "options": dict(t["options"]),
                  "c": [float(c) for c in t["c"]], "n": [int(n) for n in t["n"]],
                  "theory": {float(c): tuple(v) for c, v in t["theory"].items()},
                  "rows": {(float(c), int(n)): (float(ni), float(m)) for c, n, ni, m in t["rows"]},
                  "protocols": {name: {"description": p["description"], "origins": p.get("origins"),
                                       "options": dict(p.get("options", {})), "quick": bool(p.get("quick", True))}
                                for name, p in t.get("protocols", {"default": {"description": "the project's"}}).items()},
                  "effects": {name: dict(e) for name, e in t.get("effects", {}).items()}}
        if "default" not in out[k]["protocols"]:
            raise ValueError(f"{TABLES_FILE.name}: [{key}] declares protocols but no 'default'")
    return out


def accepts(algorithm: str, origins: str) -> bool:
    """Whether ``algorithm`` answers rays of origin model ``origins`` (its declared ``ORIGINS``)."""
    return origins in ALGORITHMS[algorithm].ORIGINS


def table_origins(algorithm: str) -> str:
    """The origin model of the tables: uniform in the cube (``volume``) where the algorithm answers
    such rays, else its own default (ray coherence: rays from the eye, the protocol closest to Table 4;
    it answers rays leaving sphere surfaces too)."""
    return PROTOCOL["origins"] if accepts(algorithm, PROTOCOL["origins"]) else ALGORITHMS[algorithm].DEFAULT_ORIGINS


def adapt_options(algorithm: str, options: dict) -> tuple[dict, list[str]]:
    """The options of the paper's protocol that ``algorithm`` has; a note for each it lacks."""
    known = ALGORITHMS[algorithm].all_options()
    kept = {k: v for k, v in options.items() if k in known}
    notes = [f"{algorithm} has no option {k!r} (the paper's {k} = {v}); ran with its default (known: {', '.join(known)})"
             for k, v in options.items() if k not in known]
    return kept, notes


def paper_cell(alg, opts, c, n, seed, origins, rays, target_ci=None, meta=None, metrics=DEFAULT_METRICS,
               scene: SceneSpec | None = None, max_seconds: float | None = None) -> Cell:
    """One measurement: ``alg`` with ``opts`` on ``scene`` (default: the tables' Poisson scene of
    occupancy c [%] and n spheres), ``rays`` rays of ``origins`` (or up to ``rays`` with
    ``target_ci``), each cell capped at ``max_seconds`` of wall time (None: no cap)."""
    sc = scene or SceneSpec(kind="poisson", c=float(c), n=int(n), seed=int(seed))
    ry = {"origins": origins, "count": None if target_ci else int(rays), "target_ci": target_ci,
          "max_count": int(rays) if target_ci else None, "batch": 65536 if rays > 65536 else max(1, int(rays) // 4)}
    if max_seconds:
        ry["max_seconds"] = float(max_seconds)
    return Cell(sc, ry, alg, dict(opts), tuple(metrics), dict(meta or {}))


def paper_spec(name: str, cells: list[Cell], skipped: list[str]) -> Spec:
    """The sweep :class:`Spec` of a list of cells (its text: their keys)."""
    text = canonical({"paper": name, "cells": [c.key for c in cells]})
    return Spec({"sweep": {"name": name}}, f"paper:{name}", text, cells, skipped)


def run_cells(out, name, cells, workers, progress, notes=None, spec_cells=None) -> list[dict]:
    """Run ``cells`` as the resumable sweep ``name`` into ``out``; returns their rows.  ``spec_cells``
    (default ``cells``): the sweep's cells so far, ``cells`` among them, whose finished rows the
    results files hold (a sweep run part by part)."""
    if not cells:
        return []
    runner = shared_runner()
    return run_sweep(paper_spec(name, spec_cells or cells, []), out, workers=1 if runner is not None else workers,
                     runner=runner, progress=progress, report=False, cells=cells if spec_cells else None,
                     note=(notes.append if notes is not None else (lambda s: None)))


def log_slope(x, y) -> float | None:
    """Least-squares slope of log y against log x (None with fewer than two positive points)."""
    pts = [(a, b) for a, b in zip(x, y) if a and b and a > 0 and b > 0 and math.isfinite(b)]
    if len(pts) < 2:
        return None
    lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(lx, ly, 1)[0])
