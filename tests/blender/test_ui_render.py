"""Rendered check: each visualisation of a small scene rendered (Cycles CPU, background mode) shows
what it should: the colours of the hit sphere, the ray, the cell wireframes, the Voronoi cells and
the test order are present where they belong and absent where they do not."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "tests" / "blender" / "render" / "render_visuals.py"


def srgb(c):
    c = np.clip(np.asarray(c, float), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


@pytest.fixture(scope="module")
def renders(tmp_path_factory, subprocess_env):
    out = tmp_path_factory.mktemp("renders")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--", "--out", str(out), "--samples", "4"],
                          capture_output=True, text=True, env=subprocess_env, stdin=subprocess.DEVNULL, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, json.loads((out / "render.json").read_text())


def pixels(bpy, path):
    img = bpy.data.images.load(str(path))
    try:
        w, h = img.size
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
        return px.reshape(h * w, 4)[:, :3]
    finally:
        bpy.data.images.remove(img)


def near(px, colour, tol=0.12):
    return int(np.sum(np.all(np.abs(px - srgb(colour)) < tol, axis=1)))


def bluish(px):  # the Voronoi cells' translucent blue over the dark background
    return int(np.sum((px[:, 2] > px[:, 0] + 0.25) & (px[:, 2] > px[:, 1] + 0.05) & (px[:, 2] > 0.25)))


def test_every_image_is_written(renders):
    out, info = renders
    names = {"scatter", "shoot", "test_order", "grid_cells", "voronoi"}
    assert names <= set(info["images"])
    for name in info["images"]:
        assert (out / f"{name}.png").stat().st_size > 1000


def test_hit_sphere_and_ray_appear_after_shooting_only(renders, bpy_module):
    out, info = renders
    col = info["colours"]
    before, after = pixels(bpy_module, out / "scatter.png"), pixels(bpy_module, out / "shoot.png")
    assert info["hit"] >= 0
    assert near(after, col["hit_sphere"]) > 30
    assert near(after, col["ray"], 0.2) > 10
    assert near(before, col["hit_sphere"]) == 0
    assert near(before, col["ray"], 0.2) == 0


def test_cell_wireframes_appear_in_the_grid_image_only(renders, bpy_module):
    out, info = renders
    col = info["colours"]
    grid, shoot = pixels(bpy_module, out / "grid_cells.png"), pixels(bpy_module, out / "shoot.png")
    assert near(grid, col["cells"], 0.2) > 30
    assert near(shoot, col["cells"], 0.2) == 0


def test_voronoi_cells_are_translucent_blue(renders, bpy_module):
    out, info = renders
    vor, shoot = pixels(bpy_module, out / "voronoi.png"), pixels(bpy_module, out / "shoot.png")
    assert bluish(vor) > 100
    assert bluish(shoot) < bluish(vor) / 10


def test_test_order_shows_the_misses_and_the_hit(renders, bpy_module):
    out, info = renders
    col = info["colours"]
    order = pixels(bpy_module, out / "test_order.png")
    assert near(order, col["hit_sphere"]) > 30
    blue = np.sum((order[:, 2] > 0.8) & (order[:, 0] < 0.7) & (order[:, 1] > 0.2))
    assert blue > 50 * max(info["tests_provocative"] - 1, 1) / 4


def heatish(px):  # the heat colours: red through yellow (dark blue is too close to the background)
    return int(np.sum((px[:, 0] > 0.6) & (px[:, 2] < 0.35)))


def test_whole_grid_heat_shows_cells_beyond_the_rays(renders, bpy_module):
    out, info = renders
    heat, cells = pixels(bpy_module, out / "grid_heat_all.png"), pixels(bpy_module, out / "grid_cells.png")
    assert heatish(heat) > 200
    assert heatish(heat) > 3 * heatish(cells)


@pytest.mark.parametrize("lesson, colours", [
    ("AVERAGE_VS_WORST", ()),  # the scene is the point: its spheres hide most of the ray
    ("PROVOCATIVE_CAMERA", ("hit_sphere", "ray")),
    ("SAWTOOTH", ()),
    ("FINITE_SCENE", ("cells",)),
    ("WEAK_MAILBOX", ("cells", "ray")),
    ("VORONOI_WALK", ()),  # the ray and hit sphere inside translucent cells: blended colours
])
def test_each_lesson_still_shows_its_point(renders, bpy_module, lesson, colours):
    """Each lesson's first step, rendered from its own framed camera: its colours are in the picture
    (so the camera is not inside the ray or a visual: that picture is one colour)."""
    out, info = renders
    px = pixels(bpy_module, out / f"lesson_{lesson}.png")
    for name in colours:
        assert near(px, info["colours"][name], 0.2) > 20, name
    top = np.max(np.unique(np.round(px, 1), axis=0, return_counts=True)[1]) / len(px)
    assert top < 0.97  # not one flat colour (a camera inside a tube sees only the tube)
    if lesson == "SAWTOOTH":
        assert heatish(px) > 200
    if lesson == "VORONOI_WALK":
        assert bluish(px) > 1000
    if lesson == "AVERAGE_VS_WORST":  # the spheres (lit grey-white) fill a good part of the frame
        assert np.sum(px.min(axis=1) > 0.6) > 0.02 * len(px)
