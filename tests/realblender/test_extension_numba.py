"""The real linux-x64 zip (numba, llvmlite and scipy wheels) in real Blender: Debian 13's 4.3.2 with
Python 3.13 and numpy 2.2, in the trixie rootfs of rootfs.sh (no numba of its own).

The zip is built on the host by scripts/build_extension.py in the Blender venv (.venv/blender, or
$RAYCOMPLEX_BLENDER_PYTHON; its wheels come from the wheel cache outside the repository). Inside the
rootfs, extension_numba.py installs it into a fresh user resource folder, measures with the compiled
kernels and answers a seeded batch through the Blender layer; here the host core checks every number
against its NumPy reference. Outputs in build/realblender-numba/ (or $RAYCOMPLEX_REALBLENDER_OUT
with a "-numba" suffix). Needs root, unshare and chroot; RAYCOMPLEX_REALBLENDER=0 skips it.
"""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
OUT = Path((os.environ.get("RAYCOMPLEX_REALBLENDER_OUT") or str(ROOT / "build" / "realblender")) + "-numba")
BLENDER_PYTHON = Path(os.environ.get("RAYCOMPLEX_BLENDER_PYTHON") or ROOT / ".venv" / "blender" / "bin" / "python")
INSIDE = "/opt/rc-numba"  # in the rootfs; apart from run.sh's /opt/rc

sys.path.insert(0, str(HERE))
import extension_numba as inside  # noqa: E402  (the host-side checks)

from lane import why_not_here  # noqa: E402

why_not = why_not_here()
if why_not is None and not BLENDER_PYTHON.is_file():
    why_not = f"no Blender venv python at {BLENDER_PYTHON} to build the zip (bash tools/bootstrap.sh test makes it)"
pytestmark = pytest.mark.skipif(why_not is not None, reason=str(why_not))


def rootfs(*args, timeout=900):
    return subprocess.run(["bash", str(HERE / "rootfs.sh"), *args], capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=timeout)


@pytest.fixture(scope="module")
def info(tmp_path_factory):
    dist = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([str(BLENDER_PYTHON), str(ROOT / "scripts" / "build_extension.py"), "--platforms", "linux-x64",
                           "--output-dir", str(dist)], capture_output=True, text=True, stdin=subprocess.DEVNULL,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (zip_path,) = [Path(line) for line in proc.stdout.split() if line.endswith(".zip")]
    proc = rootfs("ensure", timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    work = Path(rootfs("path").stdout.strip() + INSIDE)
    shutil.rmtree(work, ignore_errors=True)
    (work / "home").mkdir(parents=True)
    shutil.copy2(zip_path, work / zip_path.name)
    shutil.copy2(HERE / "extension_numba.py", work / "extension_numba.py")
    proc = rootfs("run", "/usr/bin/env", f"HOME={INSIDE}/home", f"BLENDER_USER_RESOURCES={INSIDE}/user",
                  "blender", "-b", "--factory-startup", "--python-exit-code", "1",
                  "--python", f"{INSIDE}/extension_numba.py", "--", f"{INSIDE}/{zip_path.name}", f"{INSIDE}/out.json")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "blender.log").write_text(proc.stdout + proc.stderr)
    result = json.loads((work / "out.json").read_text()) if (work / "out.json").is_file() else {}
    (OUT / "out.json").write_text(json.dumps(result, indent=1))
    with zipfile.ZipFile(zip_path) as zf:
        result["zip_wheels"] = sorted(n for n in zf.namelist() if n.startswith("wheels/"))
    result["zip_mb"] = zip_path.stat().st_size / 1e6
    shutil.rmtree(work, ignore_errors=True)
    assert proc.returncode == 0 and "error" not in result, (result.get("error") or "") + (proc.stdout + proc.stderr)[-4000:]
    return result


def test_real_blender_installs_the_zip_and_runs_numba_from_its_cp313_wheels(info):
    assert info["blender"].startswith("4.3") and info["python"].startswith("3.13")
    assert any("numba-0.68.1-cp313" in w for w in info["zip_wheels"])
    assert info["install"] == ["FINISHED"] and info["enabled"]
    assert info["numba_version"] == "0.68.1", info["numba_error"]
    assert Path(info["numba_file"]).is_relative_to(info["local_site"])
    print(f"\nzip {info['zip_mb']:.1f} MB; install {info['install_s']:.2f} s, first measure (numba import + compile) "
          f"{info['first_measure_s']:.2f} s, second {info['second_measure_s']:.3f} s")


def test_real_blender_numba_answers_equal_the_host_core(info):
    assert info["measure"] == ["FINISHED"] and "naive" in info["algorithms"]
    inside.check_rows(info, "numba")
    inside.check_batch(info, "numba")


def test_real_blender_caches_kernels_in_the_extensions_user_directory(info):
    assert Path(info["cache_dir"]).is_relative_to(info["user_dir"])
    assert {Path(f).name.split(".")[0] for f in info["cache_files"]} >= set(info["algorithms"])
    assert info["beside_file"] == []
    assert all(any(m.startswith(f"compiling {a} kernels") for m in info["messages"]) for a in info["algorithms"])
