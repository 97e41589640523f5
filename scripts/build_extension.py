"""Build the RayComplex extension zip with Blender's own tooling.

    .venv/blender/bin/python scripts/build_extension.py [--output-dir DIR]   (default: dist/)

The repository keeps blender_manifest.toml at its root and the code in raycomplex_addon/, but an
extension needs its manifest next to its ``__init__.py``. So this script stages the two together in a
temporary folder (raycomplex_addon/* and blender_manifest.toml side by side, without __pycache__),
runs ``blender_ext.py validate`` and ``blender_ext.py build`` on it, and prints the zip's path.

blender_ext.py comes with the bpy wheel (<bpy>/<version>/scripts/addons_core/bl_pkg/cli/), so this
script must run in the Blender venv (.venv/blender). bpy itself is not imported.
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE_DIR = ROOT / "raycomplex_addon"
MANIFEST = ROOT / "blender_manifest.toml"

_IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.pyo", ".*")


class BuildError(RuntimeError):
    pass


def manifest() -> dict:
    with MANIFEST.open("rb") as f:
        return tomllib.load(f)


def stage(dest: Path) -> Path:
    """Copy the package's contents and the manifest into ``dest`` (created; must not exist)."""
    dest = Path(dest)
    shutil.copytree(PACKAGE_DIR, dest, ignore=_IGNORE)
    shutil.copy2(MANIFEST, dest / "blender_manifest.toml")
    return dest


def bpy_dir() -> Path:
    """The bpy wheel's folder, found without importing bpy (an import costs about 1.5 s)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError(
            f"bpy is not installed for {sys.executable}; run this script with the Blender venv's "
            "python (.venv/blender/bin/python, made by `bash tools/bootstrap.sh test`)"
        )
    return Path(list(spec.submodule_search_locations)[0])


def _one(pattern: str) -> Path | None:
    hits = sorted(bpy_dir().glob(pattern))
    return hits[-1] if hits else None


def blender_ext() -> Path:
    """Path of Blender's extension command line tool in the bpy wheel."""
    path = _one("*/scripts/addons_core/bl_pkg/cli/blender_ext.py")
    if path is None:
        raise BuildError(f"blender_ext.py not found under {bpy_dir()}")
    return path


def valid_tags() -> Path | None:
    """Blender's list of valid tags, when the wheel has it."""
    return _one("*/scripts/modules/_bpy_internal/extensions/tags.py")


def _run_blender_ext(args: list[str]) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(blender_ext()), *args]
    tags = valid_tags()
    if tags is not None:
        cmd.append(f"--valid-tags={tags}")
    return subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)


def validate(source: Path) -> str:
    """Run ``blender_ext.py validate`` on a staged folder or a zip; return its output."""
    proc = _run_blender_ext(["validate", str(source)])
    out = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise BuildError(f"blender_ext.py validate failed on {source}:\n{out}")
    return out


def build(output_dir: Path) -> Path:
    """Stage, validate, build; return the path of the zip."""
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    meta = manifest()
    zip_path = output_dir / f"{meta['id']}-{meta['version']}.zip"
    with tempfile.TemporaryDirectory(prefix="raycomplex-stage-") as tmp:
        staged = stage(Path(tmp) / meta["id"])
        validate(staged)
        proc = _run_blender_ext(
            ["build", "--source-dir", str(staged), "--output-filepath", str(zip_path)]
        )
        if proc.returncode != 0 or not zip_path.is_file():
            out = (proc.stdout + proc.stderr).strip()
            raise BuildError(f"blender_ext.py build failed:\n{out}")
    validate(zip_path)
    return zip_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--output-dir", type=Path, default=ROOT / "dist", help="where the zip goes (default: dist/)"
    )
    if argv is None:
        # Accept `python build_extension.py [--] ARGS` and `blender -b -P build_extension.py -- ARGS`.
        argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    args = parser.parse_args(argv)
    try:
        zip_path = build(args.output_dir)
    except BuildError as exc:
        print(f"build_extension: {exc}", file=sys.stderr)
        return 1
    print(zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
