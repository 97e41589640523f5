"""The extension validates with Blender's own blender_ext.py, builds, and installs from its zip."""

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_blender_ext_comes_from_the_bpy_wheel(build_ext):
    tool = build_ext.blender_ext()
    assert tool.name == "blender_ext.py"
    assert build_ext.bpy_dir() in tool.parents


def test_staged_folder_has_manifest_next_to_init(build_ext, tmp_path):
    staged = build_ext.stage(tmp_path / "raycomplex")
    assert (staged / "blender_manifest.toml").is_file()
    assert (staged / "__init__.py").is_file()
    assert (staged / "blender" / "__init__.py").is_file()
    assert not list(staged.rglob("__pycache__"))
    assert not list(staged.rglob("*.pyc"))


def test_staged_folder_validates(build_ext, tmp_path):
    staged = build_ext.stage(tmp_path / "raycomplex")
    proc = subprocess.run(
        [sys.executable, str(build_ext.blender_ext()), "validate", str(staged)],
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Success" in proc.stdout


@pytest.mark.parametrize(
    "old, new, complaint",
    [
        ('win on average"', 'win on average."', "tagline"),
        ('id = "raycomplex"', 'id = "ray-complex"', "id"),
        ('blender_version_min = "4.2.0"', 'blender_version_min = "four"', "blender_version_min"),
    ],
)
def test_validation_rejects_a_broken_manifest(build_ext, tmp_path, old, new, complaint):
    staged = build_ext.stage(tmp_path / "raycomplex")
    manifest = staged / "blender_manifest.toml"
    text = manifest.read_text()
    assert old in text
    manifest.write_text(text.replace(old, new))
    with pytest.raises(build_ext.BuildError, match=complaint):
        build_ext.validate(staged)


def test_build_script_prints_the_zip_path(tmp_path, subprocess_env):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "build_extension.py"), "--output-dir", str(out), "--no-wheels"],
        capture_output=True,
        text=True,
        env=subprocess_env,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    zip_path = Path(proc.stdout.strip().splitlines()[-1])
    assert zip_path == out / "raycomplex-0.1.0.zip"
    assert zipfile.is_zipfile(zip_path)


def test_build_script_fails_without_bpy(tmp_path, subprocess_env):
    # The base interpreter of the venv has no bpy: the script must say so and exit non-zero.
    proc = subprocess.run(
        [sys.executable, "-I", "-S", str(ROOT / "scripts" / "build_extension.py"),
         "--output-dir", str(tmp_path), "--no-wheels"],
        capture_output=True,
        text=True,
        env=subprocess_env,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 1
    assert "bpy is not installed" in proc.stderr
    assert not list(tmp_path.iterdir())


def test_zip_layout(built_zip):
    with zipfile.ZipFile(built_zip) as zf:
        names = zf.namelist()
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    assert "__init__.py" in names
    assert "blender/__init__.py" in names
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    with open(ROOT / "blender_manifest.toml", "rb") as f:
        assert manifest == tomllib.load(f)
    assert manifest["id"] == "raycomplex"
    assert manifest["version"] == "0.1.0"


def test_zip_installs_enables_and_uninstalls(built_zip, bpy_module, addon_switch):
    bpy = bpy_module
    prefs = bpy.context.preferences
    module_name = "bl_ext.user_default.raycomplex"
    repo_index = next(i for i, r in enumerate(prefs.extensions.repos) if r.module == "user_default")
    target = Path(prefs.extensions.repos[repo_index].directory) / "raycomplex"
    assert not addon_switch.is_enabled(module_name)

    result = bpy.ops.extensions.package_install_files(
        filepath=str(built_zip), repo="user_default", enable_on_install=True
    )
    try:
        assert result == {"FINISHED"}
        assert (target / "blender_manifest.toml").is_file()
        assert addon_switch.is_enabled(module_name)
        assert bpy.context.scene.raycomplex.n == 1000
        assert bpy.types.RAYCOMPLEX_PT_main.is_registered
    finally:
        result = bpy.ops.extensions.package_uninstall(repo_index=repo_index, pkg_id="raycomplex")
    assert result == {"FINISHED"}
    assert not target.exists()
    assert not addon_switch.is_enabled(module_name)
    assert not hasattr(bpy.context.scene, "raycomplex")
