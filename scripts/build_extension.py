"""Build the RayComplex extension zip(s) with Blender's own tooling.

    .venv/blender/bin/python scripts/build_extension.py [--output-dir DIR] [--no-numba | --no-wheels]
        [--platforms linux-x64,...] [--wheel-cache DIR]

Default: one zip per platform (``--split-platforms``), each carrying the wheels of that platform for
both Pythons supported Blender versions use, CPython 3.11 (Blender 4.2 to 4.5) and 3.13 (5.x; also
Debian's 4.3 build): scipy (SCIPY, for the Voronoi method and the 'outside' origin model) and numba
with its llvmlite (NUMBA, LLVMLITE: the compiled kernels, backend=numba). Platforms: windows-x64,
windows-arm64, linux-x64, linux-arm64, macos-x64, macos-arm64 (scipy's macOS wheels need macOS 14).
numba publishes no wheel for the pairs in NO_NUMBA: those zips (or Pythons) run on the NumPy backend.
Wheels are fetched once with ``pip download --only-binary=:all: --no-deps --platform TAG
--python-version X.Y NAME==VERSION`` into the wheel cache (default ~/.cache/raycomplex/wheels, or
$RAYCOMPLEX_WHEEL_CACHE; outside the repository) and copied to ``wheels/`` of the staging folder,
whose manifest copy lists them (``wheels``, ``platforms``). numpy is never bundled (Blender's own).
``--no-numba`` builds the lean platform zips (scipy only: the NumPy backend, about 60 MB less each);
``--no-wheels`` the single platform-independent zip (no scipy, no numba; fast, for tests).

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
import os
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

SCIPY = "1.17.1"
NUMBA = "0.68.1"  # the versions requirements/*.txt pin (core/jit is tested with these)
LLVMLITE = "0.50.0"
PYTHONS = ("3.11", "3.13")  # Blender 4.2-4.5 and 5.x
# Blender platform -> pip platform tags, best first (pip's --platform list; a wheel of the platform
# is chosen by the first tag its name carries)
PLATFORMS = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux2014_x86_64"),
    "linux-arm64": ("manylinux_2_28_aarch64", "manylinux_2_27_aarch64", "manylinux2014_aarch64"),
    "windows-x64": ("win_amd64",),
    "windows-arm64": ("win_arm64",),
    "macos-x64": ("macosx_14_0_x86_64", "macosx_10_14_x86_64"),
    "macos-arm64": ("macosx_14_0_arm64", "macosx_12_0_arm64"),
}
# (platform, Python) without numba 0.68.1 / llvmlite 0.50.0 wheels on PyPI (checked with pip
# download: macOS x86_64 wheels stopped at numba 0.63.0b1 / llvmlite 0.46.0b1; Windows arm64 has
# cp313 only). There the extension runs on the NumPy backend (backend=auto falls back).
NO_NUMBA = {("macos-x64", "3.11"), ("macos-x64", "3.13"), ("windows-arm64", "3.11")}


def distributions(numba: bool = True) -> dict[str, str]:
    """The bundled distributions and their versions (never numpy: Blender ships it)."""
    return {"scipy": SCIPY, **({"numba": NUMBA, "llvmlite": LLVMLITE} if numba else {})}


def wheel_cache() -> Path:
    return Path(os.environ.get("RAYCOMPLEX_WHEEL_CACHE") or Path.home() / ".cache" / "raycomplex" / "wheels")


def _rank(name: str, plat: str) -> int | None:
    """Position in PLATFORMS[plat] of the first tag the wheel file ``name`` carries (None: none)."""
    tags = name[: -len(".whl")].split("-")[-1].split(".")
    for i, ptag in enumerate(PLATFORMS[plat]):
        if ptag in tags:
            return i
    return None


def _cached(cache: Path, dist: str, version: str, py: str, plat: str) -> Path | None:
    tag = "cp" + py.replace(".", "")
    found = [(r, w) for w in cache.glob(f"{dist}-{version}-{tag}-{tag}-*.whl")
             if (r := _rank(w.name, plat)) is not None]
    return min(found)[1] if found else None


def fetch_wheels(platforms, cache: Path | None = None, numba: bool = True) -> list[Path]:
    """The wheels of :func:`distributions` for ``platforms`` and :data:`PYTHONS` (numba's skipping
    :data:`NO_NUMBA`), from the cache or ``pip download``."""
    cache = Path(cache or wheel_cache())
    cache.mkdir(parents=True, exist_ok=True)
    out = []
    for plat in platforms:
        if plat not in PLATFORMS:
            raise BuildError(f"unknown platform {plat!r}; known: {', '.join(PLATFORMS)}")
        for py in PYTHONS:
            for dist, version in distributions(numba).items():
                if dist in ("numba", "llvmlite") and (plat, py) in NO_NUMBA:
                    continue
                found = _cached(cache, dist, version, py, plat)
                if found is None:
                    cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
                           "--python-version", py, "--dest", str(cache), f"{dist}=={version}"]
                    for ptag in PLATFORMS[plat]:
                        cmd += ["--platform", ptag]
                    proc = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
                    found = _cached(cache, dist, version, py, plat)
                    if proc.returncode != 0 or found is None:
                        raise BuildError(f"pip download of {dist}=={version} for {plat}, Python {py} failed:\n"
                                         + (proc.stdout + proc.stderr).strip())
                out.append(found)
    return out


def add_wheels(staged: Path, wheels: list[Path], platforms) -> None:
    """Copy ``wheels`` into ``staged/wheels`` and list them (and ``platforms``) in the staged
    manifest: top-level keys, inserted before its first table."""
    (staged / "wheels").mkdir()
    for w in wheels:
        shutil.copy2(w, staged / "wheels" / w.name)
    manifest_path = staged / "blender_manifest.toml"
    text = manifest_path.read_text(encoding="utf-8")
    lines = "wheels = [\n" + "".join(f'    "./wheels/{w.name}",\n' for w in wheels) + "]\n"
    lines += "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]\n\n"
    first_table = text.index("\n[") + 1
    manifest_path.write_text(text[:first_table] + lines + text[first_table:], encoding="utf-8")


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
    """Stage, validate, build the platform-independent zip without wheels; return its path."""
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


def build_with_wheels(output_dir: Path, platforms=tuple(PLATFORMS), cache: Path | None = None,
                      numba: bool = True) -> list[Path]:
    """Stage with the wheels of ``platforms`` (scipy, and numba with llvmlite unless ``numba`` is
    False), validate, build one zip per platform (``--split-platforms``), validate each; return
    their paths."""
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    platforms = list(platforms)
    wheels = fetch_wheels(platforms, cache, numba)
    meta = manifest()
    with tempfile.TemporaryDirectory(prefix="raycomplex-stage-") as tmp:
        staged = stage(Path(tmp) / meta["id"])
        add_wheels(staged, wheels, platforms)
        validate(staged)
        proc = _run_blender_ext(["build", "--source-dir", str(staged), "--output-dir", str(output_dir),
                                 "--split-platforms"])
    zips = [output_dir / f"{meta['id']}-{meta['version']}-{p.replace('-', '_')}.zip" for p in platforms]
    if proc.returncode != 0 or not all(z.is_file() for z in zips):
        out = (proc.stdout + proc.stderr).strip()
        raise BuildError(f"blender_ext.py build --split-platforms failed:\n{out}")
    for z in zips:
        validate(z)
    return zips


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--output-dir", type=Path, default=ROOT / "dist", help="where the zip goes (default: dist/)"
    )
    if argv is None:
        # Accept `python build_extension.py [--] ARGS` and `blender -b -P build_extension.py -- ARGS`.
        argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--no-numba", action="store_true",
                      help="lean platform zips: scipy's wheels but not numba's and llvmlite's (NumPy backend)")
    what.add_argument("--no-wheels", action="store_true",
                      help="one platform-independent zip without wheels (no scipy, no numba; fast; for tests)")
    parser.add_argument("--platforms", default=",".join(PLATFORMS),
                        help=f"comma-separated Blender platforms (default: all: {','.join(PLATFORMS)})")
    parser.add_argument("--wheel-cache", type=Path, default=None,
                        help="where downloaded wheels are kept (default: $RAYCOMPLEX_WHEEL_CACHE or "
                             "~/.cache/raycomplex/wheels)")
    args = parser.parse_args(argv)
    try:
        if args.no_wheels:
            zips = [build(args.output_dir)]
        else:
            plats = [p.strip() for p in args.platforms.split(",") if p.strip()]
            zips = build_with_wheels(args.output_dir, plats, args.wheel_cache, numba=not args.no_numba)
    except BuildError as exc:
        print(f"build_extension: {exc}", file=sys.stderr)
        return 1
    for z in zips:
        print(z)
    return 0


if __name__ == "__main__":
    sys.exit(main())
