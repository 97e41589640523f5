"""Fixtures for the Blender lane: tests on the bpy wheel (.venv/blender).

bpy writes under $HOME/.cache and the user resource folders when imported, so HOME,
BLENDER_USER_RESOURCES and the XDG folders point at a temporary folder before anything imports
bpy (here, at collection time). ``import bpy`` costs about 1.5 s: it happens once, in the
session fixture ``bpy_module``; tests that need a fresh Blender use subprocesses.
"""

import importlib.util
import os
import sys
import shutil
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXTENSION_ID = "raycomplex"

HAVE_BPY = importlib.util.find_spec("bpy") is not None
if not HAVE_BPY:
    # Outside the Blender venv nothing here is collected; in the Blender lane that makes pytest
    # exit with code 5, which tools/bootstrap.sh counts as a failure.
    collect_ignore_glob = ["test_*.py"]

_ISOLATED = Path(tempfile.mkdtemp(prefix="raycomplex-bpy-home-"))
ISOLATED_ENV = {
    "HOME": str(_ISOLATED),
    "BLENDER_USER_RESOURCES": str(_ISOLATED / "blender"),
    "XDG_CACHE_HOME": str(_ISOLATED / ".cache"),
    "XDG_CONFIG_HOME": str(_ISOLATED / ".config"),
    "XDG_DATA_HOME": str(_ISOLATED / ".local" / "share"),
}
os.environ.update(ISOLATED_ENV)


def pytest_report_header(config):
    state = "bpy found" if HAVE_BPY else "bpy NOT installed: tests/blender collects nothing"
    return f"raycomplex blender lane: {state}; HOME={_ISOLATED}"


_EXIT = {"status": 0}


def pytest_sessionfinish(session, exitstatus):
    _EXIT["status"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    shutil.rmtree(_ISOLATED, ignore_errors=True)
    if "bpy" in sys.modules:
        # The bpy wheel can hang at interpreter exit (GlobalState's destructor waiting for its
        # delayed-close thread; seen twice under gdb): the reports are written by now, so leave
        # without running bpy's exit handlers.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT["status"])


def _load_build_extension():
    path = ROOT / "scripts" / "build_extension.py"
    spec = importlib.util.spec_from_file_location("raycomplex_build_extension", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def build_ext():
    """scripts/build_extension.py as a module (stage, validate, build)."""
    return _load_build_extension()


@pytest.fixture(scope="session")
def subprocess_env():
    """Environment for subprocesses: isolated HOME, repository root importable."""
    env = dict(os.environ)
    env.update(ISOLATED_ENV)
    env["PYTHONPATH"] = str(ROOT)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


@pytest.fixture(scope="session")
def bpy_module():
    """bpy, imported once per test session, in background mode (the wheel's only mode)."""
    import bpy

    assert bpy.app.background
    return bpy


@pytest.fixture(scope="session")
def built_zip(build_ext, tmp_path_factory):
    """The extension zip, built once by scripts/build_extension.py's build()."""
    return build_ext.build(tmp_path_factory.mktemp("dist"))


@pytest.fixture(scope="module")
def dev_repo(bpy_module, build_ext, tmp_path_factory):
    """A local extension repository 'dev' pointing at a staged copy of the extension.

    Yields the add-on's module name, ``bl_ext.dev.raycomplex``. The repository is removed (and
    the add-on disabled) afterwards.
    """
    import addon_utils

    folder = tmp_path_factory.mktemp("dev_repo")
    build_ext.stage(folder / EXTENSION_ID)
    prefs = bpy_module.context.preferences
    repo = prefs.extensions.repos.new(
        name="dev", module="dev", custom_directory=str(folder), source="USER"
    )
    module_name = f"bl_ext.dev.{EXTENSION_ID}"
    try:
        yield module_name
    finally:
        if module_name in prefs.addons:
            addon_utils.disable(module_name, default_set=True)
        prefs.extensions.repos.remove(repo)


class AddonSwitch:
    """addon_utils.enable/disable that fail the test on any error.

    addon_utils only prints the exceptions of an add-on's register()/unregister(); here they are
    collected through ``handle_error`` and turned into assertion failures.
    """

    @staticmethod
    def enable(module_name):
        import addon_utils

        errors = []
        module = addon_utils.enable(module_name, default_set=True, handle_error=errors.append)
        assert not errors, f"enable({module_name}) raised: {errors!r}"
        assert module is not None, f"enable({module_name}) returned None"
        return module

    @staticmethod
    def disable(module_name):
        import addon_utils

        errors = []
        addon_utils.disable(module_name, default_set=True, handle_error=errors.append)
        assert not errors, f"disable({module_name}) raised: {errors!r}"

    @staticmethod
    def is_enabled(module_name):
        import bpy

        return module_name in bpy.context.preferences.addons


@pytest.fixture(scope="session")
def addon_switch(bpy_module):
    return AddonSwitch()


@pytest.fixture
def enabled_addon(dev_repo, addon_switch):
    """The add-on enabled from the dev repository; disabled again after the test."""
    module = addon_switch.enable(dev_repo)
    try:
        yield module
    finally:
        if addon_switch.is_enabled(dev_repo):
            addon_switch.disable(dev_repo)
