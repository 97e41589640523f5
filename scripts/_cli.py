"""Shared plumbing of the headless scripts: repo on sys.path, arguments after ``--``, errors.

Scripts run as ``python scripts/X.py -- args`` and as ``blender -b -P scripts/X.py -- args``; in
both, the script's own arguments are what follows the first ``--``.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # the scripts are not part of the extension: they may do this
    sys.path.insert(0, str(ROOT))


def script_args(argv: list[str] | None = None) -> list[str]:
    """The arguments after the first ``--`` (all arguments after the script name if there is none)."""
    argv = sys.argv if argv is None else argv
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    return argv[1:]


def fail(message: str) -> "NoReturn":  # noqa: F821
    """One line on stderr and a non-zero exit (under blender too: SystemExit is not an exception
    the --python-exit-code flag needs)."""
    print(f"error: {message}", file=sys.stderr)
    sys.stdout.flush()
    raise SystemExit(2)


def arg_type(parse, name: str = "value"):
    """An argparse ``type`` from a parser of the option vocabulary (``core.accelerator``: Integer,
    Number, Boolean, ...) or an Option: a bad value is one line naming the argument and the value."""
    import argparse

    from raycomplex_addon.core.accelerator import OptionError

    def convert(text: str):
        try:
            return parse(text)
        except OptionError as exc:  # already names the option and the value
            raise argparse.ArgumentTypeError(str(exc)) from None
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"must be {exc}, got {text!r}") from None
    convert.__name__ = name
    return convert


def out_dir(text: str) -> str:
    """An output folder argument: a non-empty path (an empty one would write into the current folder)."""
    import argparse

    if not text.strip():
        raise argparse.ArgumentTypeError(f"must be a folder path, got {text!r}")
    return text


def to_json(obj) -> str:
    """JSON with NaN and inf written as null (strict JSON)."""
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if hasattr(x, "item") and not isinstance(x, (str, bytes)):
            return clean(x.item())
        return x
    return json.dumps(clean(obj), sort_keys=False)


def table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """A plain-text table: columns are (key, header, format)."""
    cells = [[h for _, h, _ in columns]]
    for row in rows:
        line = []
        for key, _, fmt in columns:
            v = row.get(key)
            line.append("-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt))
        cells.append(line)
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    out = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)
