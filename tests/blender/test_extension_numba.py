"""The real linux-x64 zip, with its numba and llvmlite wheels, installed into the bpy wheel; the compiled
kernels inside Blender (cache in the extension's user directory, compile message, answers equal to the
core's NumPy reference); the lean zip on the NumPy backend; two threads answering rays at once.

The zip is built once per session from the wheel cache outside the repository
($RAYCOMPLEX_WHEEL_CACHE or ~/.cache/raycomplex/wheels of the real home: the first run downloads
about 200 MB with pip). Each install runs tests/realblender/extension_numba.py in a fresh interpreter
that hides the venv's own numba, so the zip's wheels must supply it, with an empty kernel cache.
"""

import importlib.util
import json
import os
import pwd
import subprocess
import sys
import threading
import types
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT

from raycomplex_addon.core import ALGORITHMS, build
from raycomplex_addon.core.model.spec import SceneSpec, make_scene

SCRIPT = ROOT / "tests" / "realblender" / "extension_numba.py"  # also the host-side comparisons
_spec = importlib.util.spec_from_file_location("raycomplex_extension_numba", SCRIPT)
inside = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(inside)
NUMBA_ALGORITHMS = sorted(a for a, cls in ALGORITHMS.items() if "numba" in cls.BACKENDS)


def real_wheel_cache() -> Path:
    """The wheel cache of the real home (conftest points HOME at a temporary folder)."""
    return Path(os.environ.get("RAYCOMPLEX_WHEEL_CACHE")
                or Path(pwd.getpwuid(os.getuid()).pw_dir) / ".cache" / "raycomplex" / "wheels")


@pytest.fixture(scope="session")
def numba_zip(build_ext, tmp_path_factory):
    """The linux-x64 platform zip (scipy, numba, llvmlite wheels for cp311 and cp313), built once."""
    (z,) = build_ext.build_with_wheels(tmp_path_factory.mktemp("dist-numba"), ["linux-x64"], real_wheel_cache())
    return z


def install_and_measure(zip_path: Path, tmp: Path) -> dict:
    """Run SCRIPT in a fresh bpy interpreter with its own user resources and no kernel cache."""
    home = tmp / "home"
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "RAYCOMPLEX_CACHE_DIR", "PYTHONPATH")}
    env.update(HOME=str(home), BLENDER_USER_RESOURCES=str(home / "blender"), XDG_CACHE_HOME=str(home / ".cache"),
               XDG_CONFIG_HOME=str(home / ".config"), PYTHONDONTWRITEBYTECODE="1")
    out = tmp / "out.json"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--", str(zip_path), str(out)], capture_output=True,
                          text=True, env=env, cwd=tmp, stdin=subprocess.DEVNULL, timeout=900)
    info = json.loads(out.read_text()) if out.is_file() else {}
    assert proc.returncode == 0 and "error" not in info, (info.get("error") or "") + proc.stdout[-3000:] + proc.stderr[-3000:]
    return info


@pytest.fixture(scope="module")
def installed(numba_zip, tmp_path_factory):
    return install_and_measure(numba_zip, tmp_path_factory.mktemp("install-numba"))


@pytest.fixture(scope="module")
def installed_lean(built_zip, tmp_path_factory):
    """The zip without wheels (what --no-numba leaves out, numba is missing): the NumPy backend."""
    return install_and_measure(built_zip, tmp_path_factory.mktemp("install-lean"))


def test_platform_zip_carries_numba_and_llvmlite_for_both_pythons(numba_zip, build_ext):
    with zipfile.ZipFile(numba_zip) as zf:
        wheels = sorted(n.split("/", 1)[1] for n in zf.namelist() if n.startswith("wheels/"))
    want = sorted(f"{d}-{v}-cp{py}-cp{py}" for d, v in build_ext.distributions().items() for py in ("311", "313"))
    assert sorted(w.split("-manylinux")[0] for w in wheels) == want
    assert all("x86_64" in w for w in wheels) and not any(w.startswith("numpy") for w in wheels)
    print(f"\n{numba_zip.name}: {numba_zip.stat().st_size / 1e6:.1f} MB")


def test_installed_zip_runs_numba_from_its_own_wheels(installed):
    assert installed["install"] == ["FINISHED"] and installed["enabled"]
    assert installed["hidden"], "the venv's own numba was not found, so the test proves nothing"
    assert installed["numba_version"] == "0.68.1", installed["numba_error"]
    assert Path(installed["numba_file"]).is_relative_to(installed["local_site"])
    assert installed["algorithms"] == NUMBA_ALGORITHMS and "naive" in NUMBA_ALGORITHMS
    print(f"\ninstall {installed['install_s']:.2f} s, first measure (numba import + compile) "
          f"{installed['first_measure_s']:.2f} s, second {installed['second_measure_s']:.3f} s")


def test_numba_measurement_in_blender_equals_the_core(installed):
    assert installed["measure"] == ["FINISHED"]
    inside.check_rows(installed, "numba")  # the panel's rows show the backend too
    inside.check_batch(installed, "numba")


def test_kernels_are_cached_in_the_extensions_user_directory(installed):
    cache = Path(installed["cache_dir"])
    assert cache.is_relative_to(installed["user_dir"])
    assert installed["env_cache"] == {"NUMBA_CACHE_DIR": None, "RAYCOMPLEX_CACHE_DIR": None}
    stems = {Path(f).name.split(".")[0] for f in installed["cache_files"]}
    assert set(NUMBA_ALGORITHMS) <= stems
    assert installed["beside_file"] == []  # nothing compiled lands in the installed package
    # the first compile of each algorithm's kernels was announced (the status bar's text)
    for name in NUMBA_ALGORITHMS:
        assert sum(m.startswith(f"compiling {name} kernels") for m in installed["messages"]) == 1, installed["messages"]


def test_lean_zip_runs_on_the_numpy_backend(installed_lean):
    info = installed_lean
    assert info["install"] == ["FINISHED"] and info["hidden"]
    assert info["numba_file"] is None and "numba" in (info["numba_error"] or "")
    assert info["messages"] == [] and info["cache_files"] == []
    inside.check_rows(info, "numpy")
    inside.check_batch(info, "numpy")


# --------------------------------------------------------------------------- threads
def test_sweep_thread_and_ui_thread_answer_rays_at_once(enabled_addon, bpy_module):
    """The Blender UI's two callers of compiled kernels at the same time: a sweep's worker thread
    (SweepJob) and the UI thread shooting through the Blender layer's engine, plus one more thread;
    numba's parallel layer (workqueue) would abort the process here; the kernels' thread pool may not."""
    pkg = sys.modules[enabled_addon.__name__]
    engine = sys.modules[pkg.__name__ + ".blender.engine"]
    sweep_job = sys.modules[pkg.__name__ + ".blender.sweep_job"]
    core = sys.modules[pkg.__name__ + ".core"]
    spec = engine.poisson_spec(types.SimpleNamespace(density="OCCUPANCY", c=10.0, radius_mode="SINGLE", radius=1.0,
                                                     n=3000, count="FIXED", seed=4, origin=(0.0, 0.0, 0.0)))
    settings = types.SimpleNamespace(algorithms="naive", grid_resolution="pow2", grid_cell_test="exact",
                                     grid_mailbox=True)
    scene = engine.scene_from_spec(spec)
    rays = core.random_rays(scene, 4000, "volume", seed=9)
    want = build("naive", make_scene(SceneSpec.from_dict(spec)), backend="numpy").intersect(rays)
    acc = engine.structure(spec, "naive", {"backend": "numba"})
    assert acc.backend == "numba"

    sweep = sweep_job.SweepJob(sweep_job.load_spec(
        '[sweep]\nname = "threads"\nseed = 1\nmetrics = ["N_I", "hit_rate"]\n'
        '[scene]\nkind = "poisson"\nc = [5.0, 10.0, 15.0, 20.0]\nn = 3000\n'
        '[rays]\norigins = "volume"\ncount = 20000\n'
        '[[algorithm]]\nname = "naive"\noptions = { backend = "numba" }\n'), step_s=None)
    errors, answers = [], []

    def other():
        try:
            for _ in range(6):
                answers.append(acc.intersect(rays))
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    worker = threading.Thread(target=other)
    sweep.start()
    worker.start()
    shots = []
    while sweep._thread.is_alive() or worker.is_alive():  # the UI thread shoots meanwhile
        answers.append(acc.intersect(rays))
        shots.append(engine.shoot(spec, settings, rays.origins[len(shots) % 4000], rays.directions[len(shots) % 4000]))
        sweep.poll()
    sweep.join()
    worker.join()
    sweep.poll()
    assert not errors and sweep.error is None, (errors, sweep.error)
    assert len(sweep.rows) == 4 and len(answers) >= 7 and shots
    for h in answers:
        assert np.array_equal(h.index, want.index) and np.array_equal(h.tests, want.tests)
        assert h.t.tobytes() == want.t.tobytes()
    for k, shot in enumerate(shots):
        assert shot[0]["backend"] == "numba" and shot[0]["hit"] == int(want.index[k % 4000])
    assert sorted(round(row["c"], 9) for row in sweep.rows) == [5.0, 10.0, 15.0, 20.0]
    assert all(row["N_I_mean"] == 3000 for row in sweep.rows)  # naive tests every sphere of every ray


def test_a_compile_message_from_a_worker_thread_waits_for_the_ui_timer(enabled_addon, addon_switch):
    """runtime's reporter may be called from a sweep worker: there it only queues the text (no bpy
    call off the UI thread); the UI-thread timer shows it. On the UI thread it shows at once."""
    name = enabled_addon.__name__
    kernels = sys.modules[name + ".blender.kernels"]
    runtime = sys.modules[name + ".core.jit.runtime"]
    assert runtime._STATE["reporter"] is kernels.report
    kernels.tick()
    kernels._SHOWN["until"] = 0.0
    worker = threading.Thread(target=kernels.report, args=("compiling grid kernels (test) ...",))
    worker.start()
    worker.join()
    assert kernels.messages[-1] == "compiling grid kernels (test) ..."
    assert kernels.current() is None  # not shown from the worker
    kernels.tick()  # the timer, on the UI thread
    assert kernels.current() == "compiling grid kernels (test) ..."
    kernels.report("compiling octree kernels (test) ...")
    assert kernels.current() == "compiling octree kernels (test) ..."
    addon_switch.disable(name)
    assert runtime._STATE["reporter"] is None and not bpy_timers().is_registered(kernels.tick)


def bpy_timers():
    import bpy

    return bpy.app.timers
