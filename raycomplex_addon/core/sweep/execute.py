"""Running a sweep into an output folder: in this process, in a local process pool, or on Dask.

* serial (``workers=1``, or a single group of cells): one :class:`runner.Runner` steps every cell,
  the accelerators use all cores through their own thread pool;
* ``workers=K`` > 1: a ``ProcessPoolExecutor`` of K processes, each with its own Runner whose
  accelerators use one thread (``workers=1``), fed with groups of cells sharing a structure (so a
  structure is still built once);
* ``scheduler=ADDRESS``: the same groups submitted to an existing Dask distributed scheduler
  (``distributed.Client(ADDRESS)``); the scheduler and its workers must be able to import
  ``raycomplex_addon`` (an install of the project in their Python, see the README): checked first,
  with a one-line error naming the process that cannot.

Pool workers die with the sweep process, however it ends (see :func:`die_with_parent`), and the
run holds a lock on DIR (:class:`store.DirectoryLock`): a second run into the same DIR waits for
it, then resumes from its cells, so no cell is computed twice.

Every finished cell is written at once (atomically) to ``DIR/cells``; a re-run skips them.  Ctrl-C
(KeyboardInterrupt) stops the run: finished cells stay, the aggregates are rewritten from them, and
the interrupt is raised again for the caller to exit.
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from typing import Callable

from .. import ALGORITHMS
from .runner import Progress, Runner, environment, order_cells
from .spec import Cell, Spec
from .store import Store, close_inherited_locks, code_version

_PROCESS_RUNNER: Runner | None = None


def run_group(cells: list[Cell], context: dict, workers: int | None = 1) -> list[dict]:
    """Measure a group of cells in this process's own Runner (kept between groups: a pool process
    or a Dask worker reuses its structures).  Module-level so pools and Dask can pickle it."""
    global _PROCESS_RUNNER
    if _PROCESS_RUNNER is None or _PROCESS_RUNNER.workers != workers:
        _PROCESS_RUNNER = Runner(workers=workers)
    _PROCESS_RUNNER.context = dict(context)
    return [_PROCESS_RUNNER.measure(c) for c in cells]


def die_with_parent() -> None:
    """Pool worker initializer: end this worker when the sweep process that started it ends.

    A SIGKILLed sweep runs no clean-up, and a worker waiting for its next task reads a pipe whose
    write end its forked siblings still hold, so it would wait for ever.  Two guards:

    * Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, the kernel kills this worker the moment its
      parent dies (at once, even in a NumPy loop that holds the GIL).  It fires when the *thread*
      that started the worker ends: :func:`_run_pool` starts and uses its pool in one thread.
    * everywhere (macOS, Windows, a failing ``prctl``): a daemon thread polling twice a second
      whether the parent is gone (POSIX: this process was re-parented; any platform:
      ``multiprocessing.parent_process()`` reports it dead).
    """
    close_inherited_locks()
    parent = multiprocessing.parent_process()
    if parent is None:
        return
    direct = os.getppid() == parent.pid  # False under "forkserver" (or if the parent just died)
    if direct and sys.platform.startswith("linux"):
        _set_pdeathsig(signal.SIGKILL)
    if direct and os.getppid() != parent.pid:  # died before prctl took effect
        os._exit(1)

    def watch():
        while True:
            time.sleep(0.5)
            if (direct and os.getppid() != parent.pid) or not parent.is_alive():
                os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _set_pdeathsig(sig: int) -> bool:
    import ctypes
    import ctypes.util
    PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False  # the watchdog thread still applies


def groups_of(cells: list[Cell]) -> list[list[Cell]]:
    groups: dict[str, list[Cell]] = {}
    for c in order_cells(cells):
        groups.setdefault(c.structure_key, []).append(c)
    return list(groups.values())


class ProgressBar:
    """A one-line progress bar with the time left, on stderr (a line per finished cell when stderr
    is not a terminal)."""

    def __init__(self, stream=None, enabled: bool = True):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0

    def __call__(self, p: Progress) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if p.row is None and (not self.tty or now - self._last < 0.2):
            return
        self._last = now
        width = 24
        fill = int(round(width * min(max(p.fraction, 0.0), 1.0)))
        eta = "--" if p.eta is None else _hms(p.eta)
        line = f"[{'#' * fill}{'.' * (width - fill)}] {p.done}/{p.total} cells {100 * p.fraction:5.1f}%  left {eta}"
        if p.row is not None and p.row.get("N_I_mean") is not None:
            line += f"  {p.label}: N_I {p.row['N_I_mean']:.4g} +- {p.row['N_I_ci95']:.2g}"
        elif p.label:
            line += f"  {p.label}"
        if self.tty:
            self.stream.write("\r" + line[:160].ljust(160))
            if p.done == p.total and p.row is not None:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


def run_sweep(spec: Spec, out, *, workers: int | None = None, scheduler: str | None = None,
              progress: Callable[[Progress], None] | None = None, runner: Runner | None = None,
              report: bool = True, cells: list[Cell] | None = None, note: Callable[[str], None] | None = None,
              wait: bool = True) -> list[dict]:
    """Run ``spec`` (or only the given ``cells`` of it) into folder ``out``; returns their rows (in
    spec order, or in the order given).  The results files (and report) cover every cell of ``spec``
    finished in ``out``, so a spec run part by part (the paper: table by table) keeps them whole.

    ``workers``: processes (None: all cores; 1: this process); ``scheduler``: a Dask scheduler
    address (overrides ``workers``); ``progress``: called with every :class:`Progress`;
    ``wait``: when another run holds ``out``, wait for it (False: raise
    :class:`store.DirectoryInUse` naming its pid)."""
    note = note or (lambda s: print(s, file=sys.stderr))
    with Store(out).lock(wait=wait, note=note):
        return _run_locked(spec, out, workers, scheduler, progress, runner, report, cells, note)


RESULTS_EVERY_S = 5.0  # results.json/csv rewritten at most this often during a run (and always at its end)
RESULTS_SHARE = 0.05  # ... and, since a write of hundreds of rows takes 0.1-0.5 s, at most this share of the run


def _run_locked(spec, out, workers, scheduler, progress, runner, report, given, note) -> list[dict]:
    given = list(spec.cells if given is None else given)
    known = {c.key for c in spec.cells}
    cells = list(spec.cells) + [c for c in given if c.key not in known]  # what the results files cover
    store = Store(out)
    context = {"spec_path": spec.path, "spec_name": spec.name, "spec_sha256": spec.sha256}
    for line in spec.skipped:
        note(line)
    store.write_manifest({**context, "spec_text": spec.text, "environment": environment(),
                          "algorithms": sorted(ALGORITHMS), "skipped": spec.skipped, "cells": len(cells)})
    finished = store.finished()
    if store.stale:
        note(f"recomputing {store.stale} cells in {out} written by other code (code version {code_version()})")
    keys = [c.key for c in cells]
    # capped and failed (e.g. refused by the memory limit) cells are redone
    rows = {k: finished[k] for k in keys if k in finished and not finished[k].get("time_capped") and not finished[k].get("failed")}
    mine = [c.key for c in given]
    if any(k in rows for k in mine):
        note(f"resuming: {sum(k in rows for k in mine)} of {len(mine)} cells already finished in {out}")
    progress = progress or (lambda p: None)

    last = [time.perf_counter(), 0.0]  # end of the last results write, its seconds

    def take(row):
        store.write_cell(row)  # what a resume reads: at once
        rows[row["cell"]] = row
        # the whole file again: not after every row, nor more than RESULTS_SHARE of the time
        if time.perf_counter() - last[0] >= max(RESULTS_EVERY_S, last[1] / RESULTS_SHARE):
            t0 = time.perf_counter()
            store.write_results([rows[k] for k in keys if k in rows])
            last[:] = [time.perf_counter(), time.perf_counter() - t0]

    todo = [c for c in given if c.key not in rows]
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    try:
        if scheduler is not None:
            _run_dask(todo, context, scheduler, take, progress, len(cells), len(rows))
        elif workers == 1 or len(groups_of(todo)) <= 1:
            runner = runner or Runner()
            runner.context = context
            done0 = len(rows)
            for p in runner.steps(todo, step_s=None, on_row=take):
                progress(Progress(len(rows), len(cells), (done0 + p.fraction * len(todo)) / max(len(cells), 1),
                                  p.eta, p.row, p.label))
        else:
            _run_pool(todo, context, min(workers, len(groups_of(todo))), take, progress, len(cells), len(rows))
    finally:
        ordered = [rows[k] for k in keys if k in rows]
        store.write_results(ordered)
        if report and ordered:
            from .report import write_report
            write_report(out, ordered, spec)
    return [rows[k] for k in mine if k in rows]


def _run_pool(todo, context, workers, take, progress, total, done0):
    from concurrent.futures import ProcessPoolExecutor, as_completed

    groups = groups_of(todo)
    t0, done = time.perf_counter(), done0
    pool = ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent)
    try:
        futures = {pool.submit(run_group, g, context, 1): g for g in groups}
        for fut in as_completed(futures):
            for row in fut.result():
                take(row)
                done += 1
                progress(Progress(done, total, done / total, _eta(t0, done, done0, total), row, futures[fut][0].label()))
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _eta(t0: float, done: int, done0: int, total: int) -> float | None:
    """Seconds left, from the pace of the cells finished since ``t0`` (None before the first)."""
    f = (done - done0) / max(total - done0, 1)
    return (time.perf_counter() - t0) * (1 - f) / f if f > 0 else None


def _run_dask(todo, context, address, take, progress, total, done0):
    try:
        from distributed import Client, as_completed
    except ImportError as exc:
        raise ImportError("--scheduler needs Dask distributed: pip install 'dask[distributed]' "
                          "(pinned in requirements/core.txt)") from exc
    groups = groups_of(todo)
    t0, done = time.perf_counter(), done0
    client = address if hasattr(address, "submit") else Client(address)
    futures = []
    try:
        check_cluster_imports(client)
        futures = [client.submit(run_group, g, context, 1, pure=False) for g in groups]
        for fut in as_completed(futures):
            try:
                result = fut.result()
            except ModuleNotFoundError as exc:  # a worker that joined after the check
                if (exc.name or "").split(".")[0] != PACKAGE:
                    raise
                raise ImportError(_cannot_import("a Dask worker", exc.name)) from None
            for row in result:
                take(row)
                done += 1
                progress(Progress(done, total, done / total, _eta(t0, done, done0, total), row, row.get("algorithm", "")))
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise
    finally:
        if client is not address:
            client.close()


PACKAGE = __name__.split(".")[0]  # raycomplex_addon


def _cannot_import(who: str, module: str | None = None) -> str:
    return (f"{who} cannot import {module or PACKAGE!r} (No module named {module or PACKAGE!r}): start the Dask "
            f"scheduler and workers from a Python where the project is installed, e.g. .venv/core/bin/dask "
            f"(tools/bootstrap.sh installs it there; elsewhere: pip install -e REPO --no-deps); see README.md, "
            f"'Sweeps on a Dask cluster'")


def check_cluster_imports(client) -> None:
    """Raise ImportError (one line) unless the scheduler and every current worker can import this
    package: the scheduler unpickles the submitted tasks, which name :func:`run_group` by module.
    The probe is ``importlib.util.find_spec``, a function every Python can unpickle."""
    import importlib.util
    if client.run_on_scheduler(importlib.util.find_spec, PACKAGE) is None:
        raise ImportError(_cannot_import(f"the Dask scheduler at {client.scheduler.address}"))
    missing = sorted(w for w, spec in client.run(importlib.util.find_spec, PACKAGE).items() if spec is None)
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise ImportError(_cannot_import(f"the Dask worker at {missing[0]}{more}"))
