"""Headless sweeps (issue 5): declarative TOML specs, a caching runner, reports, the paper's tables.

:mod:`spec` parses and validates specs into cells; :mod:`runner` measures cells with a structure
cache and build/shoot counters (also as a generator for the Blender UI); :mod:`execute` runs a spec
into an output folder (serial, process pool or Dask, resumable, atomic writes); :mod:`report`
writes the Markdown report and plots; :mod:`paper` reproduces Tables 1 to 6 of the paper.
Nothing here imports Blender, Dask or matplotlib at import time.
"""
from .runner import Progress, Runner
from .spec import Cell, Spec, SpecError, builtin_spec, parse_file, parse_text

__all__ = ["Cell", "Progress", "Runner", "Spec", "SpecError", "builtin_spec", "parse_file", "parse_text"]
