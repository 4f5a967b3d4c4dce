"""Shape keys: relative keys over a Basis, optionally animated through an
action on the Key's own slot."""

import bpy
import numpy as np

from . import fcurves
from .checks import PayloadError, as_array, check_name, check_unique
from .compat import bpy_compat


def check_shape_keys(spec, mesh):
    names = [check_name(n, "shape_keys.names[]") for n in spec.get("names", [])]
    check_unique(names, "shape_keys.names")
    vertex_count = len(mesh.vertices)
    deltas = as_array(spec["deltas"], np.float32, (len(names), vertex_count, 3), "shape_keys.deltas")
    existing = mesh.shape_keys.key_blocks if mesh.shape_keys is not None else {}
    for name in names:
        if name in existing or (mesh.shape_keys is None and name == "Basis"):
            raise PayloadError(f"shape_keys: the mesh already has a shape key '{name}'")
    animation = None
    if spec.get("animation") is not None:
        anim = spec["animation"]
        fps = float(anim.get("fps", 0.0))
        if not np.isfinite(fps) or fps <= 0.0:
            raise PayloadError("shape_keys.animation.fps: must be positive")
        values = as_array(anim["values"], np.float32, (None, len(names)), "shape_keys.animation.values")
        if values.shape[0] == 0:
            raise PayloadError("shape_keys.animation.values: needs at least one frame")
        animation = {
            "name": check_name(anim.get("name", mesh.name + "_shapes"), "shape_keys.animation.name"),
            "fps": fps,
            "frame_start": float(anim.get("frame_start", 1.0)),
            "values": values,
        }
    return {"names": names, "deltas": deltas, "animation": animation}


def write_shape_keys(context, target_obj, spec, rollback):
    mesh = target_obj.data
    created_key = mesh.shape_keys is None
    created_blocks = []

    def remove_keys():
        key = mesh.shape_keys
        if key is None:
            return
        if created_key:
            # Removes every block and the Key datablock itself.
            target_obj.shape_key_clear()
            return
        for name in reversed(created_blocks):
            block = key.key_blocks.get(name)
            if block is not None:
                target_obj.shape_key_remove(block)

    rollback.add("remove shape keys", remove_keys)
    if created_key:
        basis = target_obj.shape_key_add(name="Basis", from_mix=False)
        basis.value = 0.0
    key = mesh.shape_keys
    reference = key.reference_key
    vertex_count = len(mesh.vertices)
    base = np.empty(vertex_count * 3, dtype=np.float32)
    bpy_compat.shape_key_points(reference).foreach_get("co", base)
    for index, name in enumerate(spec["names"]):
        block = target_obj.shape_key_add(name=name, from_mix=False)
        created_blocks.append(block.name)
        block.value = 0.0  # 5.0 starts new keys at 1.0
        block.relative_key = reference
        bpy_compat.shape_key_points(block).foreach_set(
            "co", (base + spec["deltas"][index].reshape(-1)).astype(np.float32)
        )
    mesh.update()
    action_name = None
    animation = spec["animation"]
    if animation is not None:
        had_animation = key.animation_data is not None
        previous = key.animation_data.action if had_animation else None
        previous_slot = key.animation_data.action_slot if had_animation else None

        def restore_key_animation():
            current_key = mesh.shape_keys
            if current_key is None or current_key.animation_data is None:
                return
            if had_animation:
                current_key.animation_data.action = previous
                if previous is not None:
                    current_key.animation_data.action_slot = previous_slot
            else:
                current_key.animation_data_clear()

        rollback.add("restore shape-key animation", restore_key_animation)
        action = fcurves.new_action(animation["name"], rollback)
        slot = action.slots.new(id_type="KEY", name=key.name)
        frames = fcurves.frames_axis(
            context.scene, animation["fps"], animation["frame_start"], animation["values"].shape[0]
        )
        curves = [
            (f'key_blocks["{bpy.utils.escape_identifier(name)}"].value', 0, "Shape Keys",
             animation["values"][:, index])
            for index, name in enumerate(created_blocks)
        ]
        fcurves.fill_fcurves(action, slot, curves, frames, bpy_compat.interpolation_code("LINEAR"))
        action["limber_fps"] = animation["fps"]
        key_animation = key.animation_data_create()
        key_animation.action = action
        key_animation.action_slot = slot
        action_name = action.name
    return created_blocks, action_name
