"""Lessons: each a table of a few steps, each step a scene, measurements, a ray, visuals, a view and
one paragraph for the panel.  The lessons are data (:data:`LESSONS`); :func:`run_step` reads one
step and calls the actions (no algorithm here: the numbers are the core's).
The keys of a step are listed above :data:`LESSONS`.
"""

from __future__ import annotations

import time

from . import actions, plots, scene_build as sb, view
from ..core.model.spec import SceneSpec

SEED = 1

# A step's keys (all optional except ``title`` and ``text``):
#   ``scene``     ("poisson", n, c %) or ("worst", case, n): the scene of the step (r = 1, seed 1)
#   ``settings``  panel settings set first (e.g. the grid's cell test and mailbox)
#   ``measure``   [(algorithms, rays, origins or None)]: rows of the results table (labelled)
#   ``eye``       where the eye camera stands, as a fraction of the scene's box (the provocative ray source)
#   ``ray``       ("centre", direction) from the scene's centre, ("random", model, seed), or ("camera",)
#   ``shoot``     the algorithms of the shot ("" : every one)
#   ``visuals``   what to draw for the ray: grid_cells, heat_all, test_order, voronoi
#   ``spheres``   "show" or "hide" the scene's spheres (hidden where they would hide the visual)
#   ``view``      the roles the view is framed on
#   ``frame``     "first" or "hit": the animation frame to leave the scene at
#   ``plot``      draw the table's plot (N_I against what varies)
LESSONS = {
    "AVERAGE_VS_WORST": (
        {"title": "The average case", "scene": ("poisson", 1000, 10.0),
         "measure": [("grid,octree", 1000, None)], "ray": ("centre", (0.8, 0.5, 0.33)), "shoot": "grid,octree,naive",
         "visuals": ("grid_cells",), "spheres": "show", "view": ("spheres",),
         "text": ("1000 spheres scattered at random (a Poisson scene, c = 10 %). A ray from the centre: the grid "
                  "visits a few cells (green) and tests only the spheres listed in them. The table's rows give "
                  "N_I, the spheres tested per ray, over 1000 random rays: a handful, and it would stay a handful "
                  "with ten times the spheres (the average case of section 5).")},
        {"title": "The worst case, same n", "scene": ("worst", "packed", 1000),
         "measure": [("grid,octree", 1000, None)], "ray": ("centre", (0.8, 0.5, 0.33)), "shoot": "grid,octree,naive",
         "visuals": ("grid_cells",), "spheres": "show", "view": ("spheres", "ray"),
         "text": ("The same 1000 spheres packed round one point (section 2's worst case). No grid or octree "
                  "resolution separates them: every cell near the point lists all of them, and a ray from there "
                  "tests every sphere, N_I = n, as the brute force does (Table 2: Q(n) = O(n)).")},
        {"title": "N_I against n", "scene": ("poisson", 125, 10.0),
         "measure": [("grid,octree", 1000, None)], "then": ("worst", "packed", 125),
         "then_measure": [("grid,octree", 1000, None)], "ray": ("centre", (0.8, 0.5, 0.33)), "shoot": "grid,octree",
         "visuals": ("grid_cells",), "spheres": "show", "view": ("spheres", "ray"), "plot": True,
         "text": ("An eighth of n, 125 spheres (so the grid has an eighth of the cells, the same spheres per cell): "
                  "on the Poisson rows N_I stays where it was; on the packed rows it falls eightfold with n. "
                  "Worst-case complexity (Theta(n)) says nothing of what a random scene costs: the paper's point.")},
    ),
    "PROVOCATIVE_CAMERA": (
        {"title": "Sorted by distance from the eye", "scene": ("poisson", 2000, 10.0), "eye": (0.15, 0.2, 0.25),
         "ray": ("camera",), "shoot": "provocative,naive", "measure": [("provocative,naive", 2000, "eye")],
         "visuals": ("test_order",), "spheres": "hide", "view": ("test_order", "ray", "eye"), "frame": "hit",
         "text": ("The provocative algorithm sorts the spheres once by distance from the eye (the camera 'RayComplex "
                  "Eye') and tests them in that order (section 5.1). Shown are the spheres it tests for the eye's "
                  "ray, blue from first to last, orange where the ray passes through, magenta the first hit. Play "
                  "the animation from frame 0: frame f shows test f, with N_I so far beside eq. 18's value.")},
        {"title": "The count at the hit", "frame": "hit", "measure": [("provocative", 20000, "eye")],
         "view": ("test_order", "ray", "eye"),
         "text": ("At the last frame the first hit is found and no farther sphere can be nearer: N_I is the rank of "
                  "the hit sphere plus the spheres up to the hit distance plus 2r. Eq. 18 gives its mean in the unbounded "
                  "model, 8/alpha^2 + 8/alpha + 4 with alpha = rho pi r^3 (the theory column), constant in n. The "
                  "measured mean (the new row: 20,000 eye rays) is far below it here: N_I has a long tail, and in a "
                  "finite scene a ray tests at most n spheres, so the tail is cut off.")},
        {"title": "Denser scenes, fewer tests", "scene": ("poisson", 2000, 30.0), "eye": (0.15, 0.2, 0.25),
         "ray": ("camera",), "shoot": "provocative,naive", "measure": [("provocative", 2000, "eye")],
         "visuals": ("test_order",), "spheres": "hide", "view": ("test_order", "ray", "eye"), "frame": "hit",
         "text": ("At c = 30 % the first hit is nearer, so fewer spheres come before it in the order: N_I drops, "
                  "as eq. 18 says (alpha three times larger).")},
    ),
    "SAWTOOTH": (
        {"title": "Just below 8^4 spheres", "scene": ("poisson", 4000, 10.0), "settings": {"heat_all": True},
         "measure": [("grid", 1000, None)], "ray": ("random", "volume", 0), "shoot": "grid",
         "visuals": ("grid_cells",), "spheres": "hide", "view": ("grid_heat_all",),
         "text": ("The paper's grid takes per axis the largest power of two of cells no narrower than rho^(-1/3). "
                  "At n = 4000 that is 8 x 8 x 8 cells, several spheres each (the point cloud: one point per cell, "
                  "its colour the spheres listed there).")},
        {"title": "Just above", "scene": ("poisson", 4200, 10.0), "settings": {"heat_all": True},
         "measure": [("grid", 1000, None)], "ray": ("random", "volume", 0), "shoot": "grid",
         "visuals": ("grid_cells",), "spheres": "hide", "view": ("grid_heat_all",),
         "text": ("Past 8^4 = 4096 spheres the grid jumps to 16^3 cells: eight times as many, each with an eighth "
                  "of the spheres (darker points). N_I drops, though n grew.")},
        {"title": "The sawtooth", "sweep": ("grid", (2000, 3000, 6000, 12000, 24000, 32000, 33000), 10.0, 400),
         "plot": True, "view": ("grid_heat_all",),
         "text": ("N_I against n: it climbs while the cells fill and drops each time n passes a power of 8 "
                  "(4096, 32768), Table 3's sawtooth. The plot (image 'RayComplex Plot') shows it.")},
    ),
    "FINITE_SCENE": (
        {"title": "A small sparse scene", "scene": ("poisson", 1000, 0.5), "measure": [("grid", 2000, None)],
         "ray": ("random", "volume", 3), "shoot": "grid,naive", "visuals": ("grid_cells",), "spheres": "show",
         "view": ("spheres",),
         "text": ("At c = 0.5 % the mean free path (1 / (rho pi r^2), about 270 r) is longer than the cube (about "
                  "94 r for n = 1000): most rays leave the scene without a hit, so N_I is below the unbounded "
                  "model's value (the theory column).")},
        {"title": "Ten times larger", "scene": ("poisson", 10000, 0.5), "measure": [("grid", 2000, None)],
         "ray": ("random", "volume", 3), "shoot": "grid,naive", "visuals": ("grid_cells",), "spheres": "show",
         "view": ("spheres",),
         "text": "With 10,000 spheres the cube is 2.2 times wider: more rays hit, N_I rises towards the model."},
        {"title": "A hundred times larger", "scene": ("poisson", 100000, 0.5), "measure": [("grid", 2000, None)],
         "ray": ("random", "volume", 3), "shoot": "grid", "visuals": ("grid_cells",), "spheres": "hide",
         "view": ("ray", "grid_cells"), "plot": True,
         "text": ("At n = 100,000 the cube is many free paths wide: the hit rate nears 1 and N_I nears the unbounded "
                  "value. The finite scene, not the algorithm, kept N_I low (section 5).")},
    ),
    "WEAK_MAILBOX": (
        {"title": "Exact cell test, mailbox", "scene": ("poisson", 4000, 10.0),
         "settings": {"grid_cell_test": "exact", "grid_mailbox": True}, "measure": [("grid", 2000, None)],
         "ray": ("centre", (0.6, -0.7, 0.4)), "shoot": "grid", "visuals": ("grid_cells",), "spheres": "hide",
         "view": ("ray", "grid_cells"),
         "text": ("A sphere is listed in a cell only if it meets the cell (exact test), and tested at most once per "
                  "ray (mailbox). The heat boxes show the spheres listed in each visited cell.")},
        {"title": "Weak cell test", "settings": {"grid_cell_test": "weak", "grid_mailbox": True},
         "measure": [("grid", 2000, None)], "ray": ("centre", (0.6, -0.7, 0.4)), "shoot": "grid",
         "visuals": ("grid_cells",), "spheres": "hide", "view": ("ray", "grid_cells"),
         "text": ("The paper's weak criterion lists a sphere wherever its bounding box meets the cell: the corners "
                  "add spheres that cannot meet the cell, so the lists grow and N_I with them.")},
        {"title": "Weak cell test, no mailbox", "settings": {"grid_cell_test": "weak", "grid_mailbox": False},
         "measure": [("grid", 2000, None)], "ray": ("centre", (0.6, -0.7, 0.4)), "shoot": "grid",
         "visuals": ("grid_cells",), "spheres": "hide", "view": ("ray", "grid_cells"),
         "text": ("Without the mailbox a sphere listed in several visited cells is tested in each: N_I grows again. "
                  "The theory column gives the model's value for each row (exact with mailbox, bounds without).")},
    ),
    "VORONOI_WALK": (
        {"title": "The cells a ray walks", "scene": ("poisson", 1000, 10.0), "measure": [("voronoi,grid", 1000, None)],
         "ray": ("random", "volume", 7), "shoot": "voronoi,grid,naive", "visuals": ("voronoi",),
         "spheres": "hide", "view": ("ray", "voronoi_cells"),
         "text": ("The Voronoi method walks the cells of the sphere centres along the ray (translucent blue, the "
                  "walk the core reports) and tests the spheres each cell lists, those meeting it.")},
        {"title": "A denser scene", "scene": ("poisson", 1000, 30.0), "measure": [("voronoi,grid", 1000, None)],
         "ray": ("random", "volume", 7), "shoot": "voronoi,grid,naive", "visuals": ("voronoi",),
         "spheres": "hide", "view": ("ray", "voronoi_cells"),
         "text": ("At c = 30 % the first hit is nearer: fewer cells walked, but each cell is met by more spheres; "
                  "N_I against the grid's in the table.")},
    ),
}


def steps(name: str) -> tuple:
    if name not in LESSONS:
        raise actions.UserError(f"unknown lesson {name!r}; known: {', '.join(LESSONS)}")
    return LESSONS[name]


def _place(scene, what) -> None:
    s = scene.raycomplex
    if what[0] == "poisson":
        _, n, c = what
        spec = SceneSpec(kind="poisson", n=n, c=c, seed=SEED)
        s.n, s.seed, s.density, s.c = n, SEED, "OCCUPANCY", c
        s.source, s.radius_mode, s.radius, s.count = "POISSON", "SINGLE", 1.0, "FIXED"
    else:
        _, case, n = what
        spec = SceneSpec(kind="worst", case=case, n=n, seed=SEED)
        s.source, s.worst_case, s.n, s.seed = "WORST", case, n, SEED
    actions.place_spheres(scene, spec.to_dict())


def _measure(context, what) -> None:
    for names, rays, origins in what:
        actions.measure(context, rays, SEED, names=[a for a in names.split(",") if a], origins=origins)


def _eye(scene, fraction):
    """The eye camera ("RayComplex Eye") at a fraction of the scene's box, looking at its centre."""
    import numpy as np

    _, sc = actions.core_scene(scene)
    at = sc.box_lo + np.asarray(fraction, float) * (sc.box_hi - sc.box_lo)
    return actions.camera(scene, at, sc.centre - at, name="RayComplex Eye", role="eye")


def run_step(context, name: str, k: int) -> dict:
    """Step ``k`` of lesson ``name``: the scene, rows, ray, visuals and view it names; the panel's
    title and paragraph.  Step 0 starts the lesson (the results table emptied).  Returns timings."""
    table = steps(name)
    if not 0 <= k < len(table):
        raise actions.UserError(f"lesson {name} has steps 1 to {len(table)}, got step {k + 1}")
    step = table[k]
    scene = context.scene
    s = scene.raycomplex
    t0 = time.perf_counter()
    if k == 0:
        s.rows.clear()
        sb.clear_visuals(scene)
        s.ray_camera = None
        for obj in sb.objects_with_role("eye", scene):  # a former lesson's eye
            sb.remove_object(obj)
        s.algorithms, s.grid_resolution, s.grid_cell_test, s.grid_mailbox, s.heat_all = "", "pow2", "exact", True, False
    for key_, value in step.get("settings", {}).items():
        setattr(s, key_, value)
    if "scene" in step:
        _place(scene, step["scene"])
    if "measure" in step:
        _measure(context, step["measure"])
    if "then" in step:  # a second scene measured in the same step (the pair the step compares)
        _place(scene, step["then"])
        _measure(context, step["then_measure"])
    if "sweep" in step:
        alg, ns, c, rays = step["sweep"]
        for n in ns:
            _place(scene, ("poisson", n, c))
            _measure(context, [(alg, rays, None)])
    if "eye" in step:
        s.ray_camera = _eye(scene, step["eye"])
    ray = step.get("ray")
    if ray is not None:
        if ray[0] == "centre":
            _, sc = actions.core_scene(scene)
            s.ray_source, s.ray_origin, s.ray_direction = "GIVEN", tuple(sc.centre), tuple(ray[1])
        elif ray[0] == "random":
            s.ray_source, s.ray_model, s.ray_seed = "RANDOM", ray[1], ray[2]
        else:
            s.ray_source = "CAMERA"
        s.algorithms = step.get("shoot", "")
        actions.shoot(context)
        for v in step.get("visuals", ()):
            actions.VISUALS[v](context)
    t_scene = time.perf_counter() - t0
    spheres = sb.spheres_of_scene(scene)
    if spheres is not None and "spheres" in step:
        spheres.hide_render = spheres.hide_viewport = step["spheres"] == "hide"
    order = sb.objects_with_role("test_order", scene)
    if "frame" in step and order:
        scene.frame_set(0 if step["frame"] == "first" else max(int(order[0]["hit_rank"]), 0))
    if "view" in step:
        view.frame(scene, step["view"], ray_direction=s.ray_direction)
    if step.get("plot"):
        plots.update_plot(s)
    s.preset, s.lesson_step = name, k
    s.lesson_title = f"{k + 1} of {len(table)}: {step['title']}"
    s.explanation = step["text"]
    return {"rows": len(s.rows), "seconds": time.perf_counter() - t0, "scene_s": t_scene}


def next_step(context) -> dict:
    s = context.scene.raycomplex
    k = s.lesson_step + 1
    if k >= len(steps(s.preset)):
        raise actions.UserError(f"lesson {s.preset} is done: start it again or pick another")
    return run_step(context, s.preset, k)


def apply(context, name: str) -> dict:
    """The whole lesson, every step in order (the former preset: the scripting interface)."""
    out = {}
    for k in range(len(steps(name))):
        out = run_step(context, name, k)
    return out
