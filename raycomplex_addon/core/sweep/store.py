"""The output folder of a sweep: one file per finished cell, aggregates, all written atomically.

Layout of DIR: ``cells/<key>.json`` (one row per finished cell: re-running skips these),
``manifest.json`` (the spec's text and hash, the environment), ``results.json`` and ``results.csv``
(one row per cell), ``report.md`` and ``plots/*.png`` (:mod:`report`).  Every file is written to a
temporary file in the same folder, flushed to disk and moved over the old one with ``os.replace``
(atomic on POSIX and Windows): a reader, or a run killed mid-write, sees the old file or the new
one, never a truncated one.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from pathlib import Path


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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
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


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def to_json(obj, indent: int | None = None) -> str:
    return json.dumps(clean(obj), indent=indent, allow_nan=False)


class Store:
    """The output folder ``out`` of one sweep."""

    def __init__(self, out):
        self.out = Path(out)
        self.cells_dir = self.out / "cells"

    def finished(self) -> dict[str, dict]:
        """Rows of the cells already finished (cell key -> row); unreadable files are ignored (and
        recomputed), which only a foreign file can be, since cells are written atomically."""
        rows = {}
        if not self.cells_dir.is_dir():
            return rows
        for p in sorted(self.cells_dir.glob("*.json")):
            try:
                row = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            if isinstance(row, dict) and row.get("cell") == p.stem:
                rows[p.stem] = row
        return rows

    def write_cell(self, row: dict) -> None:
        atomic_write_text(self.cells_dir / f"{row['cell']}.json", to_json(row, indent=1))

    def write_manifest(self, manifest: dict) -> None:
        atomic_write_text(self.out / "manifest.json", to_json(manifest, indent=1))

    def write_results(self, rows: list[dict]) -> None:
        """results.json (the rows) and results.csv (flat columns; nested values as JSON)."""
        atomic_write_text(self.out / "results.json", to_json(rows, indent=1))
        atomic_write_text(self.out / "results.csv", rows_to_csv(rows))


CSV_FIRST = ("table", "algorithm", "c", "n", "rays", "origins", "N_I_mean", "N_I_ci95", "memory_mb",
             "paper_N_I", "paper_M_MB", "ratio_N_I", "hit_rate", "steps_mean", "build_s", "query_s",
             "rays_per_s", "seed", "cell")
CSV_SKIP = ("provenance", "trajectory")


def rows_to_csv(rows: list[dict]) -> str:
    """One line per row; the columns of :data:`CSV_FIRST` first, then every other key (nested
    values JSON-encoded; provenance and trajectory stay in the JSON files)."""
    keys = [k for k in CSV_FIRST if any(k in r for r in rows)]
    for r in rows:
        keys += [k for k in r if k not in keys and k not in CSV_SKIP]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(keys)
    for r in rows:
        line = []
        for k in keys:
            v = clean(r.get(k))
            line.append("" if v is None else (json.dumps(v) if isinstance(v, (dict, list)) else v))
        w.writerow(line)
    return buf.getvalue()
