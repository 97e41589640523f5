"""The extension registers and unregisters cleanly in background mode (bpy wheel).

It is loaded the way Blender loads an extension: from a local repository pointing at a staged
copy (manifest next to the package's __init__.py), enabled with addon_utils.
"""

import pytest

SETTINGS = "RAYCOMPLEX_PG_settings"
PANEL = "RAYCOMPLEX_PT_main"


def handler_counts(bpy):
    """How many callbacks each bpy.app.handlers list holds."""
    handlers = bpy.app.handlers
    return {
        name: len(getattr(handlers, name))
        for name in dir(handlers)
        if not name.startswith("_") and isinstance(getattr(handlers, name), list)
    }


def test_enable_loads_the_staged_package(enabled_addon, dev_repo, addon_switch):
    assert enabled_addon.__name__ == dev_repo == "bl_ext.dev.raycomplex"
    assert enabled_addon.__package__ == dev_repo
    assert addon_switch.is_enabled(dev_repo)
    # The UI sub-package comes from the same staged copy, through a relative import.
    assert enabled_addon.blender.__name__ == dev_repo + ".blender"


@pytest.fixture
def new_scene(bpy_module):
    """A scene of its own (settings written to it do not leak into other tests)."""
    scene = bpy_module.data.scenes.new("raycomplex-test")
    try:
        yield scene
    finally:
        bpy_module.data.scenes.remove(scene)


def test_register_adds_scene_settings_with_defaults(enabled_addon, bpy_module, new_scene):
    assert "raycomplex" in bpy_module.types.Scene.bl_rna.properties
    settings = new_scene.raycomplex
    assert type(settings).__name__ == SETTINGS
    assert settings.c == pytest.approx(10.0)
    assert settings.n == 1000
    assert settings.radius == pytest.approx(1.0)
    assert settings.seed == 0
    # Each scene has its own settings.
    settings.seed = 7
    assert new_scene.raycomplex.seed == 7
    assert bpy_module.context.scene.raycomplex.seed != 7


def test_settings_stay_in_their_valid_ranges(enabled_addon, new_scene):
    settings = new_scene.raycomplex
    settings.c = 150.0
    assert 0.0 < settings.c < 100.0
    settings.c = -5.0
    assert 0.0 < settings.c < 100.0
    settings.n = -3
    assert settings.n >= 1
    settings.radius = 0.0
    assert settings.radius > 0.0
    settings.seed = -1
    assert settings.seed >= 0


def test_register_adds_the_sidebar_panel(enabled_addon, bpy_module):
    panel = getattr(bpy_module.types, PANEL)
    assert panel.is_registered
    assert panel.bl_space_type == "VIEW_3D"
    assert panel.bl_region_type == "UI"
    assert panel.bl_category == "RayComplex"
    assert all(cls.is_registered for cls in enabled_addon.blender.classes)


def test_unregister_removes_everything(dev_repo, addon_switch, bpy_module):
    bpy = bpy_module
    before = handler_counts(bpy)
    module = addon_switch.enable(dev_repo)
    classes = module.blender.classes
    assert hasattr(bpy.types, PANEL)

    addon_switch.disable(dev_repo)

    assert not addon_switch.is_enabled(dev_repo)
    assert "raycomplex" not in bpy.types.Scene.bl_rna.properties
    assert not hasattr(bpy.context.scene, "raycomplex")
    assert not hasattr(bpy.types, PANEL)
    assert not hasattr(bpy.types, SETTINGS)
    assert not any(cls.is_registered for cls in classes)
    assert handler_counts(bpy) == before


def test_register_again_after_unregister(dev_repo, addon_switch, bpy_module, new_scene):
    for seed in (3, 4):
        addon_switch.enable(dev_repo)
        assert bpy_module.types.RAYCOMPLEX_PT_main.is_registered
        new_scene.raycomplex.seed = seed
        addon_switch.disable(dev_repo)
        assert not hasattr(bpy_module.types, PANEL)
        assert not hasattr(new_scene, "raycomplex")
    # Values stored in a scene outlive a disable/enable cycle, as Blender keeps ID properties.
    addon_switch.enable(dev_repo)
    try:
        assert new_scene.raycomplex.seed == 4
    finally:
        addon_switch.disable(dev_repo)
