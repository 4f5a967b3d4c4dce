"""Add-on preferences: settings of the pipelines a user keeps across runs
(per-run settings live in the Limber tab, on the scene). Where the native
module cannot be loaded, they say so first, with how to fix it."""

import bpy

from . import native

# The add-on's package name (``bl_ext.<repo>.limber`` when installed as an
# extension): preferences are stored under it.
ADDON_PACKAGE = __package__


class LimberPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    max_influences: bpy.props.IntProperty(
        name="Bones per Vertex",
        description="Skin influences Rig From Motion keeps per vertex "
        "(4 is what glTF and real-time engines use)",
        default=4,
        min=1,
        max=16,
    )
    max_frames: bpy.props.IntProperty(
        name="Max Frames",
        description="Longest animation Rig From Motion reads from the scene, in frames "
        "(a longer frame range is refused before any work)",
        default=500,
        min=2,
        max=100_000,
    )

    def draw(self, context):
        layout = self.layout
        # A missing or broken native module: what is wrong and how to fix it.
        native.draw_problem(layout)
        layout.use_property_split = True
        for name in ("max_influences", "max_frames"):
            layout.prop(self, name)


def preferences(context):
    """This add-on's preferences, or None where it is not registered as an
    add-on (a script that registered the classes by hand)."""
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon is not None else None


def rig_settings(context):
    """(config, max_frames) of Rig From Motion from the preferences: the
    `rig_from_motion::Config` entries they set (`max_influences`) and the
    longest frame range read; the core's defaults without preferences."""
    prefs = preferences(context)
    if prefs is None:
        return {}, 500
    return {"max_influences": prefs.max_influences}, prefs.max_frames


classes = (LimberPreferences,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
