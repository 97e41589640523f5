"""The add-on package imports without Blender: bpy only inside register()/unregister()."""

import subprocess
import sys
import textwrap

BLOCKED = ("bpy", "mathutils", "gpu", "bmesh", "bpy_extras", "addon_utils")

CHECK = textwrap.dedent(
    f"""
    import importlib, pkgutil, sys
    for name in {BLOCKED!r}:
        sys.modules[name] = None  # any import of these now raises ImportError
    import raycomplex_addon
    assert "raycomplex_addon.blender" not in sys.modules, "package import pulled in the UI"
    assert callable(raycomplex_addon.register) and callable(raycomplex_addon.unregister)
    try:
        raycomplex_addon.register()
    except ImportError as exc:
        assert "bpy" in str(exc), exc
    else:
        raise AssertionError("register() ran without bpy")
    import raycomplex_addon.core as core
    found = []
    for info in pkgutil.walk_packages(core.__path__, core.__name__ + "."):
        importlib.import_module(info.name)
        found.append(info.name)
    print("core modules:", len(found))
    """
)


def test_package_and_core_import_with_blender_blocked(subprocess_env):
    proc = subprocess.run(
        [sys.executable, "-c", CHECK],
        capture_output=True,
        text=True,
        env=subprocess_env,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "core modules:" in proc.stdout
