"""Differences between the Blender versions Limber supports (4.5 LTS and 5.x).

Each helper detects the feature from the RNA description instead of comparing
version numbers, so a point release that back-ports an API keeps working.
This module imports nothing from the rest of the add-on, so `scene_read` and
`scene_write` (its `compat` module) can load it either as a package sibling or
by path.
"""

import bpy


def _rna_function_parameters(rna_struct, function_name):
    """Names of the parameters of an RNA function, or an empty tuple."""
    function = rna_struct.bl_rna.functions.get(function_name)
    if function is None:
        return ()
    return tuple(p.identifier for p in function.parameters)


def fcurves_new_takes_group_name():
    """True where `ActionChannelbagFCurves.new` accepts `group_name` (5.0+).

    In 4.4 / 4.5 it takes only `(data_path, index)`, and the group has to be
    made with `channelbag.groups.new` and assigned to `fcurve.group`.
    """
    return "group_name" in _rna_function_parameters(bpy.types.ActionChannelbagFCurves, "new")


def new_fcurve(channelbag, data_path, index, group_name, groups_by_name):
    """Create one F-curve in `channelbag`, grouped under `group_name`.

    `groups_by_name` caches the channel groups made on 4.5 so each group is
    created once. Raises RuntimeError from Blender if the curve already exists.
    """
    if fcurves_new_takes_group_name():
        return channelbag.fcurves.new(data_path, index=index, group_name=group_name)
    fcurve = channelbag.fcurves.new(data_path, index=index)
    group = groups_by_name.get(group_name)
    if group is None:
        group = channelbag.groups.new(group_name)
        groups_by_name[group_name] = group
    fcurve.group = group
    return fcurve


def shape_key_points(key_block):
    """The per-vertex point collection of a mesh shape key.

    `ShapeKey.points` exists on some builds; `ShapeKey.data` exists on all
    supported ones and holds the same `ShapeKeyPoint` items for meshes.
    """
    points = getattr(key_block, "points", None)
    return points if points is not None else key_block.data


def interpolation_code(name):
    """Integer value of a keyframe interpolation enum item, for foreach_set."""
    items = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items
    return items[name].value


def convert_targets():
    """Targets `bpy.ops.object.convert` accepts in this Blender."""
    prop = bpy.ops.object.convert.get_rna_type().properties["target"]
    return set(prop.enum_items.keys())


def move_modifier_first(obj, modifier):
    """Move `modifier` to the top of `obj`'s stack (deform before generate).

    Uses `ObjectModifiers.move` where present, else the object-mode operator.
    """
    index = list(obj.modifiers).index(modifier)
    if index == 0:
        return
    mover = getattr(obj.modifiers, "move", None)
    if mover is not None:
        mover(index, 0)
        return
    with bpy.context.temp_override(object=obj, active_object=obj):
        bpy.ops.object.modifier_move_to_index(modifier=modifier.name, index=0)


def material_uses_nodes(material):
    """Whether a material renders through its node tree.

    From 5.0 every material does (`use_nodes` is deprecated and always true);
    in 4.5 a material with `use_nodes` off renders its `diffuse_color`.
    """
    if material.node_tree is None:
        return False
    if bpy.app.version >= (5, 0, 0):
        return True
    return bool(material.use_nodes)
