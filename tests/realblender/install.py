"""Inside real Blender (-b): install the built zip into user_default and enable it; report."""
import json
import sys

import addon_utils
import bpy

zip_path, out = sys.argv[sys.argv.index("--") + 1:][:2]
result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
bpy.ops.wm.save_userpref()
info = {"result": sorted(result), "enabled": "bl_ext.user_default.raycomplex" in bpy.context.preferences.addons,
        "scene_settings": hasattr(bpy.context.scene, "raycomplex"), "version": bpy.app.version_string}
with open(out, "w") as f:
    json.dump(info, f)
print(info)
if not (info["enabled"] and info["scene_settings"]):
    sys.exit(1)
