"""Blender's BVH tree as a benchmark peer (issue 8): run inside the bpy-wheel venv, as a subprocess.

``.venv/blender/bin/python scripts/peers_bvhtree.py -- IN.npz OUT_DIR``
(or ``blender -b -P scripts/peers_bvhtree.py -- IN.npz OUT_DIR``).

``IN.npz`` holds the scene (``centres`` (n, 3), ``radii`` (n,)), the rays (``origins`` (m, 3),
``directions`` (m, 3)), the icosphere ``level`` and ``repeat``.  The spheres are tessellated by
:func:`raycomplex_addon.core.geometry.tessellate.tessellate` (the same mesh Embree gets), handed to
``mathutils.bvhtree.BVHTree.FromPolygons`` as Python lists (as a user's script builds them; the
benchmark keeps to at most 2e7 triangles, about 4 GB of lists), and every ray is cast by
``tree.ray_cast(origin, direction)`` from a Python loop: what a Blender user's script does.  One
thread; the loop's own overhead is part of the figure, as it is for that user.

Writes ``OUT_DIR/triangle.npy`` (int64, -1: miss), ``OUT_DIR/t.npy`` (float64, inf: miss) and
``OUT_DIR/result.json`` (``lists_s``: Python lists from the arrays, ``build_s``: FromPolygons,
``query_s``: the best of ``repeat`` loops over all rays, ``memory_bytes``: resident-set growth
during FromPolygons, ``bpy`` version).  Units: seconds, bytes.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # blender -P does not add it; python does
import _cli  # noqa: F401  (repository on sys.path)
from _cli import fail, script_args

import numpy as np


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def main(argv=None) -> int:
    args = script_args(argv)
    if len(args) != 2:
        fail("usage: peers_bvhtree.py -- IN.npz OUT_DIR")
    src, out = Path(args[0]), Path(args[1])
    if not src.is_file():
        fail(f"input file {str(src)!r} does not exist")
    try:
        import bpy  # noqa: F401  (the bpy wheel provides mathutils once bpy is loaded)
        from mathutils.bvhtree import BVHTree
    except ImportError as exc:
        fail(f"mathutils.bvhtree is not importable here ({exc}); run with the bpy wheel's python (.venv/blender)")
    from raycomplex_addon.core.geometry.tessellate import tessellate

    data = np.load(src)
    level, repeat = int(data["level"]), max(1, int(data["repeat"]))
    verts, faces = tessellate(data["centres"], data["radii"], level, dtype=np.float64)
    start = time.perf_counter()
    vin, fin = verts.tolist(), faces.tolist()
    lists_s = time.perf_counter() - start
    before = rss_bytes()
    start = time.perf_counter()
    tree = BVHTree.FromPolygons(vin, fin, all_triangles=True)
    build_s = time.perf_counter() - start
    memory = rss_bytes() - before
    del vin, fin, verts, faces

    origins, directions = data["origins"].tolist(), data["directions"].tolist()
    m = len(origins)
    best = np.inf
    for _ in range(repeat):
        tri = np.full(m, -1, dtype=np.int64)
        t = np.full(m, np.inf)
        start = time.perf_counter()
        for i, (o, d) in enumerate(zip(origins, directions)):
            _, _, index, dist = tree.ray_cast(o, d)
            if index is not None:
                tri[i] = index
                t[i] = dist
        best = min(best, time.perf_counter() - start)
    out.mkdir(parents=True, exist_ok=True)
    np.save(out / "triangle.npy", tri)
    np.save(out / "t.npy", t)
    result = {"lists_s": lists_s, "build_s": build_s, "query_s": best, "rays": m, "memory_bytes": int(memory),
              "bpy": bpy.app.version_string, "numpy": np.__version__, "level": level,
              "threads": 1}
    (out / "result.json").write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
