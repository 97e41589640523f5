"""Install a platform zip of the extension and measure with its compiled kernels; write what happened.

    python extension_numba.py -- ZIP OUT.json            (the bpy wheel: tests/blender/test_extension_numba.py)
    blender -b --factory-startup --python-exit-code 1 --python extension_numba.py -- ZIP OUT.json
                                                         (real Blender: tests/realblender/test_extension_numba.py)

numba and llvmlite must come from the zip's wheels, so a numba the interpreter already has (the bpy
venv installs one) is hidden before anything imports it. Run with an isolated user resource folder
(BLENDER_USER_RESOURCES) and without NUMBA_CACHE_DIR / RAYCOMPLEX_CACHE_DIR, so the first measurement
compiles into the extension's user directory. OUT.json gets the timings, where numba and the cache
are, the compile messages, the panel's rows and the answers to a seeded batch of rays (t as hex)
for the host to compare with its own core: :func:`check_rows` and :func:`check_batch` (host side,
imported by both tests).
"""
import importlib
import importlib.machinery
import json
import os
import sys
import time
from pathlib import Path


class HideHostNumba:
    """Finds numba and llvmlite anywhere on sys.path except ``hidden`` (top-level imports only:
    their submodules follow the package's own __path__)."""

    NAMES = ("numba", "llvmlite")

    def __init__(self, hidden):
        self.hidden = set(hidden)

    def find_spec(self, name, path=None, target=None):
        if path is not None or name not in self.NAMES:
            return None
        where = [p for p in sys.path if os.path.realpath(p or ".") not in self.hidden]
        spec = importlib.machinery.PathFinder.find_spec(name, where)
        if spec is None:  # not None: the next finder would find the host's
            raise ModuleNotFoundError(f"No module named {name!r} (the interpreter's own is hidden)", name=name)
        return spec


def host_numba_dirs():
    out = set()
    for name in HideHostNumba.NAMES:
        spec = importlib.machinery.PathFinder.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            out.add(os.path.realpath(Path(list(spec.submodule_search_locations)[0]).parent))
    return out


def main():
    hidden = host_numba_dirs()
    sys.meta_path.insert(0, HideHostNumba(hidden))
    assert "numba" not in sys.modules
    import bpy  # after the finder: bpy's start-up must not see the host's numba either

    zip_path, out_path = sys.argv[sys.argv.index("--") + 1:][:2]
    info = {"blender": bpy.app.version_string, "python": sys.version.split()[0], "hidden": sorted(hidden),
            "env_cache": {k: os.environ.get(k) for k in ("NUMBA_CACHE_DIR", "RAYCOMPLEX_CACHE_DIR")}}

    def done(code=0):
        with open(out_path, "w") as f:
            json.dump(info, f, indent=1)
        print(json.dumps({k: v for k, v in info.items() if k not in ("batch", "rows", "rays", "spec")}))
        sys.stdout.flush()
        os._exit(code)  # the bpy wheel can hang at exit (tests/blender/conftest.py); real Blender too under -b

    try:
        t0 = time.perf_counter()
        result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
        info["install_s"] = time.perf_counter() - t0
        info["install"] = sorted(result)
        pkg = "bl_ext.user_default.raycomplex"
        info["enabled"] = pkg in bpy.context.preferences.addons
        engine = importlib.import_module(pkg + ".blender.engine")
        kernels = importlib.import_module(pkg + ".blender.kernels")
        runtime = importlib.import_module(pkg + ".core.jit.runtime")
        core = importlib.import_module(pkg + ".core")
        ext_dir = Path(importlib.import_module(pkg).__file__).parent
        info["user_dir"] = bpy.utils.extension_path_user(pkg)
        info["local_site"] = bpy.utils.user_resource("EXTENSIONS", path=".local")
        s = bpy.context.scene.raycomplex
        s.n, s.c, s.seed = 2000, 10.0, 3
        s.algorithms = ",".join(sorted(a for a, cls in core.ALGORITHMS.items() if "numba" in cls.BACKENDS))
        info["algorithms"] = s.algorithms.split(",")
        info["scatter"] = sorted(bpy.ops.raycomplex.scatter())
        t0 = time.perf_counter()
        info["measure"] = sorted(bpy.ops.raycomplex.measure(rays=500))  # builds, imports numba, compiles
        info["first_measure_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        bpy.ops.raycomplex.measure(rays=500)  # the same again: structures cached, kernels compiled
        info["second_measure_s"] = time.perf_counter() - t0
        info["rows"] = [{"algorithm": r.algorithm, "backend": r.backend, **json.loads(r.extra)} for r in s.rows]
        numba = sys.modules.get("numba")
        info["numba_file"] = getattr(numba, "__file__", None)
        info["numba_version"] = getattr(numba, "__version__", None)
        info["numba_error"] = runtime.import_error()
        info["cache_dir"] = runtime.cache_dir()
        info["cache_files"] = sorted(str(p) for p in Path(info["cache_dir"]).rglob("*.nb[ic]"))
        info["beside_file"] = sorted(str(p) for p in ext_dir.rglob("*.nb[ic]"))
        info["messages"] = list(kernels.messages)
        # The Blender layer's core calls on a seeded batch: the panel's scene, its structures, 300 rays.
        spec = importlib.import_module(pkg + ".blender.actions").current_spec(bpy.context.scene)
        info["spec"] = spec
        scene = engine.scene_from_spec(spec)
        rays = core.random_rays(scene, 300, "volume", seed=5)
        info["rays"] = {"origins": [[float(v).hex() for v in row] for row in rays.origins],
                        "directions": [[float(v).hex() for v in row] for row in rays.directions],
                        "origin_sphere": [int(v) for v in rays.origin_sphere]}
        info["batch"] = {}
        for name in info["algorithms"]:
            if core.ALGORITHMS[name].NEEDS_EYE:
                continue  # answers rays from its eye only: measured above, not on volume rays
            acc = engine.structure(spec, name, engine.algorithm_options(s, name))
            hits = acc.intersect(rays)
            info["batch"][name] = {"backend": acc.backend, "index": hits.index.tolist(), "tests": hits.tests.tolist(),
                                   "steps": hits.steps.tolist(), "t": [float(v).hex() for v in hits.t]}
    except Exception:
        import traceback
        info["error"] = traceback.format_exc()
        done(1)
    done(0)


# --------------------------------------------------------------------------- on the host
def core_records(info: dict) -> dict:
    """The host core's records for the rows Blender measured (same options), on the NumPy backend."""
    from raycomplex_addon.core.measure import loop
    from raycomplex_addon.core.model.spec import SceneSpec, make_scene

    scene = make_scene(SceneSpec.from_dict(info["spec"]))
    out = {}
    for row in info["rows"]:
        opts = {k: v for k, v in row["options"].items() if k != "backend"}
        eye = opts.pop("eye", None)
        out[row["algorithm"]] = loop.measure(row["algorithm"], scene, rays=row["rays"], origins=row["origins"],
                                             seed=row["seed"], eye=eye, backend="numpy", **opts)
    return out


def check_rows(info: dict, backend: str) -> None:
    """Blender's measurement rows: on ``backend``, every number the host core's NumPy record has."""
    want = core_records(info)
    assert sorted(want) == sorted(info["algorithms"])
    for row in info["rows"]:
        assert row["backend"] == backend, row["algorithm"]
        ref = want[row["algorithm"]]
        assert ref["backend"] == "numpy"
        for key in ("rays", "N_I_mean", "N_I_ci95", "steps_mean", "hit_rate", "memory_bytes"):
            assert row[key] == ref[key], (row["algorithm"], key, row[key], ref[key])


def check_batch(info: dict, backend: str) -> None:
    """The Blender layer's answers to the seeded batch equal the host core's NumPy answers, bit for bit."""
    import numpy as np

    from raycomplex_addon.core import build
    from raycomplex_addon.core.model.rays import Rays
    from raycomplex_addon.core.model.spec import SceneSpec, make_scene

    scene = make_scene(SceneSpec.from_dict(info["spec"]))
    r = info["rays"]
    rays = Rays(np.array([[float.fromhex(v) for v in row] for row in r["origins"]]),  # the very bits, not
                np.array([[float.fromhex(v) for v in row] for row in r["directions"]]),  # renormalised
                np.array(r["origin_sphere"], dtype=np.int64), "volume")
    assert info["batch"], "no algorithm answered the batch"
    for name, got in info["batch"].items():
        assert got["backend"] == backend, name
        want = build(name, scene, backend="numpy").intersect(rays)
        assert got["index"] == want.index.tolist(), name
        assert got["tests"] == want.tests.tolist(), name
        assert got["steps"] == want.steps.tolist(), name
        assert got["t"] == [float(v).hex() for v in want.t], name


if __name__ == "__main__":
    main()
