"""Teaching presets: one click sets up a scene, a ray and a view that make one point of the paper
visible, fills the results table, and leaves a short explanation in the panel."""

from __future__ import annotations

import numpy as np

from . import actions, engine, plots, scene_build as sb
from ..core import ALGORITHMS
from ..core.model.spec import SceneSpec

EXPLANATIONS = {
    "AVERAGE_VS_WORST": (
        "Rows: each algorithm on a Poisson scene (average case) and on a worst-case scene of "
        "section 2 (half the spheres packed at the centre, rays from there). On the average scene "
        "the grid, octree and Voronoi need a few tests per ray whatever n; in the cluster every cell "
        "holds Theta(n) spheres and N_I grows with n (Table 2's O(n)); the Voronoi lists there would "
        "take O(n^2) memory, so it is measured on the average scene only."),
    "FINITE_SCENE": (
        "At c = 0.5 % the mean free path (1 / (rho pi r^2), about 270 r) is longer than the cube "
        "(about 94 r for n = 1000): most rays leave the finite scene without a hit, so the measured N_I "
        "is below the unbounded model's value. With more spheres the cube grows and the hit rate and "
        "N_I approach the model (section 5)."),
    "SAWTOOTH": (
        "The paper's grid takes per axis the largest power of two of cells no narrower than rho^(-1/3): "
        "the cell count jumps 8-fold each time n passes a power of 8 (here at 4096 and 32768), so spheres "
        "per cell, and N_I, climb then drop (Table 3's sawtooth). The plot shows N_I against n."),
    "PROVOCATIVE_CAMERA": (
        "The provocative algorithm sorts the spheres once by distance from the eye (the camera) and tests "
        "them in that order for every ray (section 5.1). The colours show the order; the magenta sphere "
        "is the first hit; orange spheres are passed through but farther. Play the animation: one test "
        "per frame."),
}


def _poisson(s, n, c, seed=1) -> dict:
    """The spec of a preset's Poisson scene (r = 1, fixed count, at the origin), written into the settings."""
    spec = SceneSpec(kind="poisson", n=n, c=c, seed=seed)
    s.n, s.seed, s.density, s.c = spec.n, spec.seed, "OCCUPANCY", spec.c
    s.source, s.radius_mode, s.radius = "POISSON", "SINGLE", 1.0
    return spec.to_dict()


def _measure(context, names, rays, label, seed=1, origins=None):
    return actions.measure(context, rays, seed, label, names=names, origins=origins)


def _given_ray(s, origin, direction):
    s.ray_source = "GIVEN"
    s.ray_origin, s.ray_direction = tuple(origin), tuple(direction)


def _look(context, camera_view=True):
    screen = getattr(context, "screen", None)
    if screen is None:
        return
    for area in screen.areas:
        if area.type == "VIEW_3D":
            r3d = area.spaces.active.region_3d
            if camera_view and context.scene.camera is not None:
                r3d.view_perspective = "CAMERA"


def apply(context, name: str) -> dict:
    scene = context.scene
    s = scene.raycomplex
    s.rows.clear()
    s.grid_resolution = "pow2"
    s.algorithms = ""
    spatial = [a for a in ("grid", "octree", "voronoi") if a in ALGORITHMS]
    if name == "AVERAGE_VS_WORST":
        actions.place_spheres(scene, _poisson(s, 4000, 10.0))
        _measure(context, spatial, 500, "poisson")
        spec = engine.worst_spec("embedded_cluster", 4000, 1)
        s.source, s.worst_case, s.n = "WORST", "embedded_cluster", 4000
        actions.place_spheres(scene, spec)
        # the Voronoi build is left out here: in the cluster every sphere meets Theta(n) cells, so its
        # lists take O(n^2) entries (3.5 GB at n = 4000)
        _measure(context, [a for a in spatial if a != "voronoi"], 300, "worst: embedded_cluster", origins="eye")
        _, sc = actions.core_scene(scene)
        _given_ray(s, sc.centre, (0.8, 0.5, 0.33))
        s.algorithms = "grid,naive,octree,provocative"
        actions.shoot(context)
        actions.show_grid_cells(context)
    elif name == "FINITE_SCENE":
        for n in (100_000, 10_000, 1000):
            actions.place_spheres(scene, _poisson(s, n, 0.5))
            _measure(context, [a for a in ("grid",) if a in ALGORITHMS], 2000, f"n={n}")
        s.ray_source, s.ray_model, s.ray_seed = "RANDOM", "volume", 3
        actions.shoot(context)
        actions.show_grid_cells(context)
    elif name == "SAWTOOTH":
        for n in (2000, 3000, 4000, 4200, 6000, 12000, 24000, 32000, 33000):
            actions.place_spheres(scene, _poisson(s, n, 10.0))
            _measure(context, ["grid"], 400, f"n={n}")
        actions.place_spheres(scene, _poisson(s, 4200, 10.0))
        s.ray_source, s.ray_model, s.ray_seed = "RANDOM", "volume", 0
        actions.shoot(context)
        actions.show_grid_cells(context)
    elif name == "PROVOCATIVE_CAMERA":
        spec = _poisson(s, 2000, 10.0)
        actions.place_spheres(scene, spec)
        _, sc = actions.core_scene(scene)
        cam = camera(scene, sc.centre, (1.0, 0.35, 0.2))
        scene.camera = cam
        s.ray_source = "CAMERA"
        _measure(context, ["provocative", "naive"], 2000, "eye at the camera", origins="eye")
        actions.shoot(context)
        actions.show_test_order(context)
        _look(context)
    else:
        raise actions.UserError(f"unknown preset {name!r}; known: {', '.join(EXPLANATIONS)}")
    s.preset = name
    s.explanation = EXPLANATIONS[name]
    plots.update_plot(s)
    return {"rows": len(s.rows)}


def camera(scene, location, direction):
    """The preset's camera "RayComplex Camera" at ``location`` looking along ``direction``."""
    import bpy
    from mathutils import Vector

    found = sb.objects_with_role("camera")
    if found:
        cam = found[0]
    else:
        cam = sb.new_object(scene, "RayComplex Camera", bpy.data.cameras.new("RayComplex Camera"), "camera",
                            sb.SPHERES_COLLECTION)
    cam.location = tuple(float(v) for v in location)
    d = Vector(tuple(float(v) for v in np.asarray(direction) / np.linalg.norm(direction)))
    cam.rotation_euler = d.to_track_quat("-Z", "Y").to_euler()
    bpy.context.view_layer.update()  # matrix_world follows location and rotation only after an update
    return cam
