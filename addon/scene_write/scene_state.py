"""Mode, active object and selection (saved and put back around a write),
and the collection new objects go into."""

import bpy


class UiState:
    """Mode, active object and selection, saved so they can be put back."""

    def __init__(self, context):
        view_layer = context.view_layer
        self.view_layer = view_layer
        self.active = view_layer.objects.active
        self.mode = self.active.mode if self.active is not None else "OBJECT"
        self.selected = [o for o in view_layer.objects if o.select_get(view_layer=view_layer)]

    def restore(self):
        view_layer = self.view_layer
        if bpy.context.mode != "OBJECT" and view_layer.objects.active is not None:
            bpy.ops.object.mode_set(mode="OBJECT")
        alive = {o.as_pointer() for o in bpy.data.objects}
        for obj in view_layer.objects:
            obj.select_set(False, view_layer=view_layer)
        for obj in self.selected:
            if obj.as_pointer() in alive and view_layer.objects.get(obj.name) is not None:
                obj.select_set(True, view_layer=view_layer)
        active = self.active
        if active is not None and active.as_pointer() in alive and view_layer.objects.get(active.name) is not None:
            view_layer.objects.active = active
            if self.mode != "OBJECT":
                bpy.ops.object.mode_set(mode=self.mode)
        else:
            view_layer.objects.active = None


def make_active(context, obj):
    view_layer = context.view_layer
    for other in view_layer.objects:
        if other.select_get(view_layer=view_layer):
            other.select_set(False, view_layer=view_layer)
    obj.select_set(True, view_layer=view_layer)
    view_layer.objects.active = obj


def collection_for(context, target_obj):
    """The target's first collection in this scene (new objects go beside it)."""
    scene_collection = context.scene.collection
    in_scene = set(c.as_pointer() for c in scene_collection.children_recursive)
    for collection in target_obj.users_collection:
        if collection == scene_collection or collection.as_pointer() in in_scene:
            return collection
    return scene_collection


def new_modifier(target_obj, name, kind, rollback, label):
    """A new modifier on `target_obj`, removed again (by its name, which
    Blender may have made unique) if the write rolls back."""
    modifier = target_obj.modifiers.new(name, kind)
    modifier_name = modifier.name

    def remove_modifier():
        found = target_obj.modifiers.get(modifier_name)
        if found is not None:
            target_obj.modifiers.remove(found)

    rollback.add(label, remove_modifier)
    return modifier
