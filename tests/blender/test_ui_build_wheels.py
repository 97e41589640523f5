"""scripts/build_extension.py with wheels: one zip per platform, each carrying only its wheels.

The wheels here are stand-ins (tiny zips named like scipy's wheels) in a private wheel cache, so the
test needs no network; the real build fetches scipy with pip into the cache the first time.
"""

import tomllib
import zipfile

import pytest


def fake_wheels(build_ext, cache, platforms):
    names = []
    for plat in platforms:
        for py in build_ext.PYTHONS:
            tag = "cp" + py.replace(".", "")
            mark = build_ext._WHEEL_MARK[plat]
            middle = {"x86_64.whl": "manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl",
                      "aarch64.whl": "manylinux_2_27_aarch64.manylinux_2_28_aarch64.whl"}.get(mark, mark)
            path = cache / f"scipy-{build_ext.SCIPY}-{tag}-{tag}-{middle}"
            with zipfile.ZipFile(path, "w") as zf:
                zf.writestr("scipy/__init__.py", "")
            names.append(path.name)
    return names


def test_split_platform_zips_carry_their_own_wheels(build_ext, tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    platforms = ["linux-x64", "windows-x64", "macos-arm64"]
    names = fake_wheels(build_ext, cache, platforms)
    zips = build_ext.build_with_wheels(tmp_path / "out", platforms, cache)
    assert [z.name for z in zips] == [f"raycomplex-0.1.0-{p.replace('-', '_')}.zip" for p in platforms]
    for plat, z in zip(platforms, zips):
        with zipfile.ZipFile(z) as zf:
            inside = sorted(n.split("/", 1)[1] for n in zf.namelist() if n.startswith("wheels/"))
            manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
        mine = sorted(n for n in names if n.endswith(build_ext._WHEEL_MARK[plat]))
        assert inside == mine and len(mine) == len(build_ext.PYTHONS)  # cp311 and cp313, nothing else
        assert manifest["build"]["generated"]["platforms"] == [plat]
        assert sorted(w.split("/")[-1] for w in manifest["build"]["generated"]["wheels"]) == mine
        assert not any("numpy" in n for n in inside)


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
