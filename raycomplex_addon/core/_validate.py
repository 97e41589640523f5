"""Input checks shared by the core: each error names the argument and the bad value."""
from __future__ import annotations

import math

import numpy as np


def as_finite_array(x, name: str, shape: tuple | None = None, dtype=np.float64) -> np.ndarray:
    """``x`` as a float array, rejecting NaN and inf with the first bad value and its position."""
    try:
        a = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {x!r}") from exc
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {a.shape}: {x!r}")
    bad = ~np.isfinite(a)
    if bad.any():
        pos = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} must be finite, got {float(a[pos])!r} at index {pos if len(pos) != 1 else pos[0]}")
    return a


def check_positive(x, name: str) -> None:
    """A finite scalar > 0."""
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) or not math.isfinite(x) or x <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {name}={x!r}")


def scaled_directions(d: np.ndarray) -> np.ndarray:
    """Directions (one a row) divided by their largest |component|, so that tiny or huge ones then
    normalise without under- or overflow; a zero direction is a ValueError naming it and its index.
    The 3D rays' (:func:`..model.rays.make_rays`) and the flat scenes' first step."""
    big = np.max(np.abs(d), axis=1) if d.size else np.zeros(0)
    if np.any(big == 0):
        i = int(np.argmax(big == 0))
        raise ValueError(f"directions must be non-zero, got {d[i].tolist()!r} at index {i}")
    return d / big[:, None]
