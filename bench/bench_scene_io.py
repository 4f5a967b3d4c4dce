"""Benchmark (not a test): scene data into and out of Blender.

Moves a 100k-vertex mesh in (scene_read.read_mesh) and, back out through
scene_write.write_character, 100k vertices x 4 skin weights, a 200-frame x
60-bone action and 60 shape keys; each against the same data moved with
plain per-element Python loops, in the same run. Prints a Markdown table.

    .venv/bin/python bench/bench_scene_io.py [--quick]

The fast paths are timed best of 3; the loops once (they take seconds).
"""

import argparse
import os
import platform
import sys
import time

import bpy
import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "blend_fixtures"))
import make_fixtures as mf  # noqa: E402

scene_read = mf.load_addon_module("scene_read")
scene_write = mf.load_addon_module("scene_write")


def fresh(rings, segments):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return mf.tube_mesh("Bench", rings=rings, segments=segments)


def best_of(repeats, setup, run):
    times = []
    for _ in range(repeats):
        state = setup()
        start = time.perf_counter()
        run(state)
        times.append(time.perf_counter() - start)
    return min(times)


def once(setup, run):
    return best_of(1, setup, run)


# ------------------------------------------------------------------- loops


def loop_read_mesh(obj):
    """What read_mesh returns, gathered one element at a time."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        positions = [v.co[:] for v in mesh.vertices]
        triangles = [t.vertices[:] for t in mesh.loop_triangles]
        tri_loops = [t.loops[:] for t in mesh.loop_triangles]
        corner_verts = [c.vertex_index for c in mesh.loops]
        normals = [n.vector[:] for n in mesh.vertex_normals]
        uvs = [u.vector[:] for u in mesh.uv_layers.active.uv]
        tri_material = [t.material_index for t in mesh.loop_triangles]
        return (np.array(positions, np.float32), np.array(triangles, np.uint32),
                np.array(tri_loops, np.uint32), np.array(corner_verts, np.uint32),
                np.array(normals, np.float32), np.array(uvs, np.float32),
                np.array(tri_material, np.int32))
    finally:
        evaluated.to_mesh_clear()


def loop_weights(obj, names, skin):
    groups = [obj.vertex_groups.new(name=n) for n in names]
    indices, weights = skin["indices"].tolist(), skin["weights"].tolist()
    for vertex, (row, wrow) in enumerate(zip(indices, weights)):
        for bone, weight in zip(row, wrow):
            groups[bone].add([vertex], weight, "REPLACE")


def loop_action(arm_obj, names, spec):
    action = bpy.data.actions.new(spec["name"] + "_loop")
    slot = action.slots.new(id_type="OBJECT", name=arm_obj.name)
    channelbag = action.layers.new("Layer").strips.new(type="KEYFRAME").channelbag(slot, ensure=True)
    for b, name in enumerate(names):
        for channel in ("rotation_quaternion", "location", "scale"):
            values = spec[channel]
            for component in range(values.shape[2]):
                fcurve = channelbag.fcurves.new(f'pose.bones["{name}"].{channel}', index=component)
                for frame in range(values.shape[0]):
                    fcurve.keyframe_points.insert(frame + 1, float(values[frame, b, component]))
    arm_obj.animation_data_create().action = action


def loop_shape_keys(obj, spec):
    basis = obj.shape_key_add(name="Basis", from_mix=False)
    base = [p.co.copy() for p in basis.data]
    for name, deltas in zip(spec["names"], spec["deltas"]):
        block = obj.shape_key_add(name=name, from_mix=False)
        block.value = 0.0
        for point, co, delta in zip(block.data, base, deltas.tolist()):
            point.co = (co[0] + delta[0], co[1] + delta[1], co[2] + delta[2])


# -------------------------------------------------------------------- main


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="10x smaller, for a smoke run")
    args = parser.parse_args()
    rings, segments = (200, 500) if not args.quick else (20, 500)
    bones, frames, shapes = (60, 200, 60) if not args.quick else (60, 20, 6)

    def character():
        obj = fresh(rings, segments)
        payload = mf.character_payload(obj, bones=bones, frames=frames, shape_keys=shapes,
                                       clips=1, seed=0, with_attributes=False,
                                       with_points=False, shape_animation=False)
        return obj, payload

    obj, payload = character()
    vertex_count = len(obj.data.vertices)
    rows = []

    # In: read_mesh (evaluated mesh, loop triangles) vs per-element.
    def setup_read():
        return character()[0]

    fast_read = best_of(3, setup_read, lambda o: scene_read.read_mesh(o, bpy.context.evaluated_depsgraph_get()))
    slow_read = once(setup_read, loop_read_mesh)
    check = setup_read()
    fast = scene_read.read_mesh(check, bpy.context.evaluated_depsgraph_get())
    slow = loop_read_mesh(check)
    for a, b in zip([fast[k] for k in ("positions", "triangles", "tri_loops", "corner_verts",
                                       "normals", "uvs", "tri_material")], slow):
        assert np.array_equal(a, b), "the loop and read_mesh disagree"
    rows.append((f"read_mesh, {vertex_count} vertices", fast_read, slow_read))

    # Out: skin weights (armature creation included in the fast time only).
    def setup_skin():
        o, p = character()
        return o, p

    def fast_skin(state):
        o, p = state
        scene_write.write_character(bpy.context, o, {"armature": p["armature"], "skin": p["skin"]})

    def fast_skin_add(state):
        o, p = state
        scene_write.write_character(bpy.context, o, {"armature": p["armature"], "skin": p["skin"]},
                                    _weights_path="add")

    def slow_skin(state):
        o, p = state
        loop_weights(o, p["armature"]["bone_names"], p["skin"])

    t_skin = best_of(3, setup_skin, fast_skin)
    t_skin_add = best_of(3, setup_skin, fast_skin_add)
    t_skin_loop = once(setup_skin, slow_skin)
    rows.append((f"skin {vertex_count} x 4 weights (node path)", t_skin, t_skin_loop))
    rows.append((f"skin {vertex_count} x 4 weights (one add() per distinct weight)", t_skin_add, t_skin_loop))

    # Out: the action.
    def setup_action():
        o, p = character()
        created = scene_write.write_character(bpy.context, o, {"armature": p["armature"]})
        return o, p, bpy.data.objects[created["armature_object"]]

    def fast_action(state):
        o, p, _arm = state
        # A second armature + its action: time the action by subtracting below.
        spec = dict(p["actions"][0], name="bench_action")
        scene_write.write_character(bpy.context, o, {"armature": dict(p["armature"], name="rig2"),
                                                     "actions": [spec]})

    def fast_armature_only(state):
        o, p, _arm = state
        scene_write.write_character(bpy.context, o, {"armature": dict(p["armature"], name="rig2")})

    def slow_action(state):
        _o, p, arm = state
        loop_action(arm, p["armature"]["bone_names"], p["actions"][0])

    t_action = best_of(3, setup_action, fast_action) - best_of(3, setup_action, fast_armature_only)
    t_action_loop = once(setup_action, slow_action)
    rows.append((f"action {frames} frames x {bones} bones x 10 channels", max(t_action, 1e-6), t_action_loop))

    # Out: shape keys.
    def fast_shapes(state):
        o, p = state
        scene_write.write_character(bpy.context, o, {"shape_keys": p["shape_keys"]})

    def slow_shapes(state):
        o, p = state
        loop_shape_keys(o, p["shape_keys"])

    t_shapes = best_of(3, setup_skin, fast_shapes)
    t_shapes_loop = once(setup_skin, slow_shapes)
    rows.append((f"{shapes} shape keys x {vertex_count} vertices", t_shapes, t_shapes_loop))

    # Everything in one write-back, plus the read: the figure the goal is about.
    def everything(state):
        o, p = state
        scene_read.read_mesh(o, bpy.context.evaluated_depsgraph_get())
        scene_write.write_character(bpy.context, o, {k: p[k] for k in ("armature", "skin", "actions", "shape_keys")})

    t_total = best_of(3, setup_skin, everything)
    t_total_loop = slow_read + t_skin_loop + t_action_loop + t_shapes_loop
    rows.append(("total: read_mesh + one write_character with all of it", t_total, t_total_loop))

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            cpu = next(line.split(":", 1)[1].strip() for line in handle if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"Machine: {cpu}, {os.cpu_count()} cores; Blender (bpy) {bpy.app.version_string}, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    print()
    print("| data moved | Limber (s) | per-element Python loops (s) | speed-up |")
    print("|---|---:|---:|---:|")
    for label, fast_t, slow_t in rows:
        print(f"| {label} | {fast_t:.3f} | {slow_t:.3f} | {slow_t / fast_t:.1f}x |")


if __name__ == "__main__":
    main()
