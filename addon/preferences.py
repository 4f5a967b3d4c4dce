"""Add-on preferences: the core's settings a user may change."""

import bpy

# The add-on's package name (``bl_ext.<repo>.limber`` when installed as an
# extension): preferences are stored under it.
ADDON_PACKAGE = __package__


class LimberPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    surface_points: bpy.props.IntProperty(
        name="Surface Points",
        description="Points in the surface point cloud the round trip writes (0: none)",
        default=2048,
        min=0,
        max=1_000_000,
    )
    max_influences: bpy.props.IntProperty(
        name="Bones per Vertex",
        description="Skin influences kept per vertex (4 is what glTF and real-time engines use)",
        default=4,
        min=1,
        max=16,
    )
    seed: bpy.props.IntProperty(
        name="Seed",
        description="Seed of every random draw of the core (same seed, same result)",
        default=0,
        min=0,
    )
    max_frames: bpy.props.IntProperty(
        name="Max Frames",
        description="Longest animation read from the scene and baked, in frames",
        default=500,
        min=1,
        max=100_000,
    )

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        for name in ("surface_points", "max_influences", "seed", "max_frames"):
            layout.prop(self, name)


def preferences(context):
    """This add-on's preferences, or None where it is not registered as an
    add-on (a script that registered the classes by hand)."""
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon is not None else None


def core_config(context):
    """The round trip's config dict from the preferences (the core's own
    defaults where there are none)."""
    prefs = preferences(context)
    if prefs is None:
        return {}
    return {
        "surface_points": prefs.surface_points,
        "max_influences": prefs.max_influences,
        "seed": prefs.seed,
        "max_baked_frames": prefs.max_frames,
    }


classes = (LimberPreferences,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
