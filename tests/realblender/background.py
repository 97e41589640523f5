"""Inside real Blender (-b --factory-startup): enable the installed extension, run the operators,
and record what they left (compared on the host with the core)."""
import json
import sys

import addon_utils
import bpy

out = sys.argv[sys.argv.index("--") + 1]
mod = addon_utils.enable("bl_ext.user_default.raycomplex", default_set=True)
s = bpy.context.scene.raycomplex
s.n, s.c, s.seed = 2000, 10.0, 3
res = {"scatter": sorted(bpy.ops.raycomplex.scatter())}
s.ray_source, s.ray_origin, s.ray_direction = "GIVEN", (5.0, 6.0, 7.0), (0.3, 0.5, 0.81)
res["shoot"] = sorted(bpy.ops.raycomplex.shoot_ray())
res["results"] = {r.algorithm: [int(r.n_i), int(r.steps), r.hit] for r in s.results}
for op in ("show_grid_cells", "show_test_order", "show_voronoi_regions"):
    try:
        res[op] = sorted(getattr(bpy.ops.raycomplex, op)())
    except RuntimeError as exc:
        res[op] = str(exc)
res["visuals"] = sorted(o.name for o in bpy.data.collections["RayComplex Visuals"].objects)
res["spheres"] = len([o for o in bpy.data.objects if o.get("raycomplex_role") == "spheres"][0].data.vertices)
res["numpy"] = __import__("numpy").__version__
res["scipy"] = __import__("scipy").__version__
with open(out, "w") as f:
    json.dump(res, f)
print(res)
