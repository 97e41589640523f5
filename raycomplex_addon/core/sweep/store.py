"""The output folder of a sweep: one file per finished cell, aggregates, all written atomically.

Layout of DIR: ``cells/<key>.json`` (one row per finished cell, stamped with :func:`code_version`:
re-running skips those the same code wrote),
``manifest.json`` (the spec's text and hash, the environment), ``results.json`` and ``results.csv``
(one row per cell), ``report.md`` and ``plots/*.png`` (:mod:`report`).  Every file is written to a
temporary file in the same folder, flushed to disk and moved over the old one with ``os.replace``
(atomic on POSIX and Windows): a reader, or a run killed mid-write, sees the old file or the new
one, never a truncated one.  Files get the user's umask like any other file (``tempfile.mkstemp``
would make them 0600).

``DIR/sweep.lock`` is locked (``fcntl.flock``) by the run writing into DIR, for the whole run: a
second run into the same DIR waits for it (or fails at once), so no cell is computed twice.  The
kernel drops the lock when the process ends, however it ends, so a run killed with SIGKILL leaves
no stale lock and a re-run resumes.
"""
from __future__ import annotations

import csv
import functools
import hashlib
import io
import json
import math
import os
import secrets
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no advisory locks here; runs into one DIR are not serialised
    fcntl = None

LOCK_NAME = "sweep.lock"
CORE = Path(__file__).resolve().parents[1]


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """12 hex digits of SHA-256 over the core's ``.py`` and ``.toml`` files (relative path and bytes):
    what decides a row's numbers, so rows written by other code are not resumed."""
    h = hashlib.sha256()
    for p in sorted(q for q in CORE.rglob("*") if q.suffix in (".py", ".toml") and "__pycache__" not in q.parts):
        h.update(p.relative_to(CORE).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def clean(x):
    """JSON-ready: NaN and inf as None, tuples as lists, NumPy scalars as Python numbers."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        return clean(x.item())
    return x


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _create_temp(path: Path) -> tuple[int, str]:
    """A new, exclusively created file next to ``path``, with mode 0666 less the umask (the kernel
    applies it, as for any file; ``tempfile.mkstemp`` forces 0600)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = str(path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name next to {path}")


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def to_json(obj, indent: int | None = None) -> str:
    return json.dumps(clean(obj), indent=indent, allow_nan=False)


class Store:
    """The output folder ``out`` of one sweep."""

    def __init__(self, out):
        self.out = Path(out)
        self.cells_dir = self.out / "cells"
        self.stale = 0  # rows :meth:`finished` set aside: written by other code
        # each row this Store read or wrote as a cell file -> its text as an item of results.json,
        # and its results.csv line per column list: a write re-encodes only the rows it has not seen
        # (the whole file re-encoded at each write was quadratic in a run's rows).  Entries hold the
        # row object itself: another dict with the same cell is encoded afresh.
        self._items: dict[str, tuple[dict, str]] = {}
        self._lines: dict[str, tuple[dict, tuple, str]] = {}

    def lock(self, wait: bool = True, note=None) -> "DirectoryLock":
        """Lock DIR for this run (see the module docstring); ``note`` gets the line saying which
        process holds it when this run has to wait."""
        return DirectoryLock(self.out, wait=wait, note=note)

    def finished(self) -> dict[str, dict]:
        """Rows of the cells already finished by this code (cell key -> row); rows of another
        :func:`code_version` are counted in ``self.stale`` and recomputed; unreadable files are
        ignored (and recomputed), which only a foreign file can be, since cells are written atomically."""
        rows, self.stale = {}, 0
        if not self.cells_dir.is_dir():
            return rows
        for p in sorted(self.cells_dir.glob("*.json")):
            try:
                text = p.read_text(encoding="utf-8")
                row = json.loads(text)
            except (OSError, ValueError):
                continue
            if isinstance(row, dict) and row.get("cell") == p.stem:
                if row.get("code") == code_version():
                    rows[p.stem] = row
                    self._keep(row, text)  # this code's cell files are :meth:`write_cell`'s text
                else:
                    self.stale += 1
        return rows

    def write_cell(self, row: dict) -> None:
        """``cells/<key>.json``; the row is not to be changed afterwards while this Store writes
        results (its encoded text is kept for them: the runner hands over finished rows)."""
        row.setdefault("code", code_version())
        text = to_json(row, indent=1)
        atomic_write_text(self.cells_dir / f"{row['cell']}.json", text)
        self._keep(row, text)

    def _keep(self, row: dict, text: str) -> None:
        # the row's document at indent 1, as an item of a list at indent 1: every line one space in
        # (JSON strings hold no raw newline)
        self._items[row["cell"]] = (row, " " + text.replace("\n", "\n "))

    def write_manifest(self, manifest: dict) -> None:
        atomic_write_text(self.out / "manifest.json", to_json(manifest, indent=1))

    def write_results(self, rows: list[dict]) -> None:
        """results.json (the rows) and results.csv (flat columns; nested values as JSON): the same
        bytes as ``to_json(rows, indent=1)`` and :func:`rows_to_csv`, encoding only the rows this
        Store has not encoded before (a row read or written as a cell file is kept encoded)."""
        atomic_write_text(self.out / "results.json", self._results_json(rows))
        atomic_write_text(self.out / "results.csv", rows_to_csv(rows, self._lines, self._kept))

    def _kept(self, row: dict) -> bool:
        """``row`` is the very row this Store wrote or read as a cell file (so it is unchanged)."""
        kept = self._items.get(row.get("cell"))
        return kept is not None and kept[0] is row

    def _results_json(self, rows: list[dict]) -> str:
        if not rows:
            return to_json(rows, indent=1)
        items = []
        for r in rows:
            if isinstance(r, dict) and self._kept(r):
                items.append(self._items[r["cell"]][1])
            else:  # a row this Store did not write or read (or another dict of that cell)
                items.append(" " + to_json(r, indent=1).replace("\n", "\n "))
        return "[\n" + ",\n".join(items) + "\n]"


CSV_FIRST = ("table", "algorithm", "c", "n", "rays", "origins", "N_I_mean", "N_I_ci95", "memory_mb",
             "paper_N_I", "paper_M_MB", "ratio_N_I", "hit_rate", "steps_mean", "build_s", "query_s",
             "rays_per_s", "seed", "cell")
CSV_SKIP = ("provenance", "trajectory")


def rows_to_csv(rows: list[dict], lines: dict | None = None, frozen=None) -> str:
    """One line per row; the columns of :data:`CSV_FIRST` first, then every other key (nested
    values JSON-encoded; provenance and trajectory stay in the JSON files).  ``lines``: a cache
    (cell -> (row, columns, line)) of the lines of rows ``frozen(row)`` says are unchanged since
    encoded, reused for the same row object under the same columns."""
    keys = [k for k in CSV_FIRST if any(k in r for r in rows)]
    seen = set(keys) | set(CSV_SKIP)
    for r in rows:
        for k in r:
            if k not in seen:
                keys.append(k)
                seen.add(k)
    columns = tuple(keys)
    buf, one = io.StringIO(), io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(keys)
    w = csv.writer(one, lineterminator="\n")
    for r in rows:
        cache = lines is not None and r.get("cell") is not None and frozen is not None and frozen(r)
        kept = lines.get(r["cell"]) if cache else None
        if kept is not None and kept[0] is r and kept[1] == columns:
            buf.write(kept[2])
            continue
        line = []
        for k in keys:
            v = clean(r.get(k))
            line.append("" if v is None else (json.dumps(v) if isinstance(v, (dict, list)) else v))
        one.seek(0)
        one.truncate()
        w.writerow(line)
        text = one.getvalue()
        buf.write(text)
        if cache:
            lines[r["cell"]] = (r, columns, text)
    return buf.getvalue()


class DirectoryInUse(OSError):
    """DIR is locked by another run (and the caller asked not to wait)."""


# Lock files held by this process (fd -> path): a forked pool worker closes its copies at start, so
# a worker outliving its parent cannot keep DIR locked.
HELD_LOCKS: dict[int, Path] = {}


class DirectoryLock:
    """``fcntl.flock`` on ``DIR/sweep.lock``, held while the ``with`` block runs; the file says
    which pid holds it.  The file is never deleted (deleting a lock file races with a waiter)."""

    def __init__(self, out, wait: bool = True, note=None):
        self.path = Path(out) / LOCK_NAME
        self.wait, self.note = wait, note
        self.fd: int | None = None

    def holder(self) -> str:
        try:
            return self.path.read_text(encoding="utf-8").strip() or "unknown"
        except OSError:
            return "unknown"

    def __enter__(self) -> "DirectoryLock":
        if fcntl is None:
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = self.holder()
                where = self.path.parent
                if not self.wait:
                    raise DirectoryInUse(f"{where} is in use by another sweep (pid {pid}); "
                                         f"wait for it to finish or choose another --out") from None
                if self.note:
                    self.note(f"waiting: {where} is in use by another sweep (pid {pid}); "
                              f"this run resumes from its cells when it finishes")
                fcntl.flock(fd, fcntl.LOCK_EX)
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except BaseException:
            os.close(fd)
            raise
        self.fd = fd
        HELD_LOCKS[fd] = self.path
        return self

    def __exit__(self, *exc) -> None:
        if self.fd is not None:
            HELD_LOCKS.pop(self.fd, None)
            os.close(self.fd)  # releases the lock (the pid stays in the file; harmless)
            self.fd = None


def close_inherited_locks() -> None:
    """In a forked child: close this process's copies of the parent's lock files (closing a copy
    does not unlock the parent; only the last close of the open file does)."""
    for fd in list(HELD_LOCKS):
        HELD_LOCKS.pop(fd)
        try:
            os.close(fd)
        except OSError:
            pass
