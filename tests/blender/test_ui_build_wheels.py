"""scripts/build_extension.py with wheels: one zip per platform, each carrying only its wheels.

The wheels here are stand-ins (tiny zips named like scipy's, numba's and llvmlite's wheels) in a
private wheel cache, so the test needs no network; the real build fetches them with pip into the
cache the first time (tests/blender/test_extension_numba.py builds and installs the real one).
"""

import tomllib
import zipfile

import pytest

# a platform tag of each platform as PyPI's wheels spell it (linux: the compound manylinux tag)
TAG = {"linux-x64": "manylinux_2_27_x86_64.manylinux_2_28_x86_64",
       "linux-arm64": "manylinux_2_27_aarch64.manylinux_2_28_aarch64",
       "windows-x64": "win_amd64", "windows-arm64": "win_arm64",
       "macos-x64": "macosx_14_0_x86_64", "macos-arm64": "macosx_14_0_arm64"}


def fake_wheels(build_ext, cache, platforms, numba=True):
    """Stand-in wheels in ``cache`` (every distribution, every Python); returns {platform: the
    names a zip of it must carry}."""
    names = {}
    for plat in platforms:
        names[plat] = []
        for py in build_ext.PYTHONS:
            tag = "cp" + py.replace(".", "")
            for dist, version in build_ext.distributions().items():
                path = cache / f"{dist}-{version}-{tag}-{tag}-{TAG[plat]}.whl"
                with zipfile.ZipFile(path, "w") as zf:
                    zf.writestr(f"{dist}/__init__.py", "")
                wanted = dist == "scipy" or (numba and (plat, py) not in build_ext.NO_NUMBA)
                if wanted:
                    names[plat].append(path.name)
        names[plat].sort()
    return names


def zip_wheels(z):
    with zipfile.ZipFile(z) as zf:
        inside = sorted(n.split("/", 1)[1] for n in zf.namelist() if n.startswith("wheels/"))
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    return inside, manifest


@pytest.mark.parametrize("numba", [True, False], ids=["numba", "no-numba"])
def test_split_platform_zips_carry_their_own_wheels(build_ext, tmp_path, numba):
    cache = tmp_path / "cache"
    cache.mkdir()
    platforms = ["linux-x64", "windows-x64", "macos-arm64", "macos-x64", "windows-arm64"]
    names = fake_wheels(build_ext, cache, platforms, numba)
    zips = build_ext.build_with_wheels(tmp_path / "out", platforms, cache, numba=numba)
    assert [z.name for z in zips] == [f"raycomplex-0.1.0-{p.replace('-', '_')}.zip" for p in platforms]
    for plat, z in zip(platforms, zips):
        inside, manifest = zip_wheels(z)
        assert inside == names[plat]
        assert manifest["build"]["generated"]["platforms"] == [plat]
        assert sorted(w.split("/")[-1] for w in manifest["build"]["generated"]["wheels"]) == inside
        assert not any("numpy" in n for n in inside)
        for py in build_ext.PYTHONS:  # cp311 and cp313, nothing else
            dists = sorted(n.split("-")[0] for n in inside if f"-cp{py.replace('.', '')}-" in n)
            with_numba = numba and (plat, py) not in build_ext.NO_NUMBA
            assert dists == (["llvmlite", "numba", "scipy"] if with_numba else ["scipy"]), (plat, py)


def test_the_best_platform_tag_wins(build_ext, tmp_path):
    # scipy publishes two macOS x64 wheels (macOS 10.14 and 14): the cache may hold both
    for tag in ("macosx_10_14_x86_64", "macosx_14_0_x86_64", "win_amd64"):
        (tmp_path / f"scipy-{build_ext.SCIPY}-cp311-cp311-{tag}.whl").write_bytes(b"x")
    got = build_ext._cached(tmp_path, "scipy", build_ext.SCIPY, "3.11", "macos-x64")
    assert got.name.endswith("-macosx_14_0_x86_64.whl")
    assert build_ext._cached(tmp_path, "scipy", build_ext.SCIPY, "3.11", "linux-x64") is None


def test_unknown_platform_is_rejected(build_ext, tmp_path):
    with pytest.raises(build_ext.BuildError, match="unknown platform 'amiga'"):
        build_ext.fetch_wheels(["amiga"], tmp_path)


def test_wheel_lists_go_before_the_first_table(build_ext, tmp_path):
    staged = build_ext.stage(tmp_path / "raycomplex")
    w = tmp_path / "scipy-1.17.1-cp311-cp311-win_amd64.whl"
    w.write_bytes(b"x")
    build_ext.add_wheels(staged, [w], ["windows-x64"])
    data = tomllib.loads((staged / "blender_manifest.toml").read_text())
    assert data["wheels"] == ["./wheels/scipy-1.17.1-cp311-cp311-win_amd64.whl"]
    assert data["platforms"] == ["windows-x64"]
    assert data["permissions"]["files"]
    assert (staged / "wheels" / w.name).is_file()
