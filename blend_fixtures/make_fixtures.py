"""Regenerate the small .blend fixtures, and build the procedural data they hold.

Run from the repository root:

    .venv/bin/python blend_fixtures/make_fixtures.py

It writes, next to this file:
  skinned_character.blend  a tube mesh with a 6-bone armature, skin weights,
                           two actions (one assigned, one stashed on NLA),
                           point and corner colours, a face label attribute
                           and a decal point cloud;
  shape_key_anim.blend     a tube mesh with 3 shape keys animated on the Key.

Everything is made through `addon/scene_write.write_character` from seeded
numpy arrays, so the same code is what tests and the benchmark exercise. The
helpers (`tube_mesh`, `character_payload`, `load_addon_module`) are imported
by tests and `bench/bench_scene_io.py` by path.
"""

import importlib.util
import os
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ADDON = os.path.join(REPO, "addon")
HERE = os.path.dirname(os.path.abspath(__file__))


def load_addon_module(name):
    """Import `addon/<name>.py`, or the package `addon/<name>/`, by path (works
    without the installed extension)."""
    key = f"limber_addon_{name}"
    module = sys.modules.get(key)
    if module is None:
        package = os.path.join(ADDON, name)
        if os.path.isdir(package):
            spec = importlib.util.spec_from_file_location(
                key, os.path.join(package, "__init__.py"), submodule_search_locations=[package]
            )
        else:
            spec = importlib.util.spec_from_file_location(key, os.path.join(ADDON, name + ".py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return module


def tube_mesh(name, rings, segments, height=2.0, radius=0.25, link=True):
    """A capped-free tube along +Z: rings x segments vertices, quads, one UV map.

    Built with foreach_set, so 100k vertices take milliseconds. Returns the object.
    """
    import bpy

    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    z = np.linspace(0.0, height, rings)
    positions = np.empty((rings, segments, 3), dtype=np.float32)
    wobble = 1.0 + 0.2 * np.sin(np.linspace(0.0, 3.0 * np.pi, rings))[:, None]
    positions[..., 0] = radius * wobble * np.cos(angles)[None, :]
    positions[..., 1] = radius * wobble * np.sin(angles)[None, :]
    positions[..., 2] = z[:, None]
    ring = np.arange(rings - 1)[:, None] * segments
    seg = np.arange(segments)[None, :]
    nxt = (seg + 1) % segments
    quads = np.stack([ring + seg, ring + nxt, ring + segments + nxt, ring + segments + seg], -1)
    quads = quads.reshape(-1, 4).astype(np.int32)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(rings * segments)
    mesh.vertices.foreach_set("co", positions.reshape(-1))
    mesh.loops.add(quads.size)
    mesh.loops.foreach_set("vertex_index", quads.reshape(-1))
    mesh.polygons.add(len(quads))
    mesh.polygons.foreach_set("loop_start", np.arange(0, quads.size, 4, dtype=np.int32))
    mesh.update(calc_edges=True)
    uv = mesh.uv_layers.new(name="UVMap")
    corner_vertex = quads.reshape(-1)
    uvs = np.stack(
        [(corner_vertex % segments) / segments, (corner_vertex // segments) / max(rings - 1, 1)], -1
    ).astype(np.float32)
    uv.uv.foreach_set("vector", uvs.reshape(-1))
    obj = bpy.data.objects.new(name, mesh)
    if link:
        bpy.context.scene.collection.objects.link(obj)
    return obj


def random_unit_quaternions(rng, shape, spread):
    """Quaternions (w, x, y, z) near identity, w > 0, float32."""
    axis_angle = rng.normal(0.0, spread, size=shape + (3,))
    angle = np.linalg.norm(axis_angle, axis=-1, keepdims=True)
    axis = axis_angle / np.maximum(angle, 1e-12)
    quats = np.concatenate([np.cos(angle / 2), axis * np.sin(angle / 2)], -1)
    return quats.astype(np.float32)


def character_payload(
    obj,
    bones=6,
    frames=24,
    shape_keys=3,
    influences=4,
    clips=2,
    seed=0,
    with_attributes=True,
    with_points=True,
    shape_animation=True,
):
    """A full write-back payload for a tube-like mesh `obj`, from a seeded generator.

    Bones form a chain up the mesh's Z extent; skin weights are top-K inverse
    distances to bone midpoints (continuous values, as a solver would give).
    """
    rng = np.random.default_rng(seed)
    mesh = obj.data
    vertex_count = len(mesh.vertices)
    positions = np.empty(vertex_count * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", positions)
    positions = positions.reshape(-1, 3)
    z_low, z_high = float(positions[:, 2].min()), float(positions[:, 2].max())
    edges = np.linspace(z_low, z_high, bones + 1)
    heads = np.zeros((bones, 3), dtype=np.float32)
    tails = np.zeros((bones, 3), dtype=np.float32)
    heads[:, 2], tails[:, 2] = edges[:-1], edges[1:]
    tails[:, 0] += 0.01 * np.arange(bones)  # not exactly vertical: rolls matter
    names = [f"bone_{i:02d}" for i in range(bones)]
    parents = np.arange(-1, bones - 1, dtype=np.int32)
    rolls = rng.uniform(-1.0, 1.0, bones).astype(np.float32)
    payload = {
        "armature": {
            "name": obj.name + "_rig",
            "bone_names": names,
            "parents": parents,
            "heads": heads,
            "tails": tails,
            "rolls": rolls,
            "deform": np.ones(bones, dtype=bool),
        }
    }
    k = min(influences, bones)
    middles = 0.5 * (heads + tails)
    distance = np.linalg.norm(positions[:, None, :] - middles[None, :, :], axis=2)
    nearest = np.argsort(distance, axis=1, kind="stable")[:, :k]
    inverse = 1.0 / (np.take_along_axis(distance, nearest, 1) + 1e-3)
    weights = (inverse / inverse.sum(1, keepdims=True)).astype(np.float32)
    payload["skin"] = {"indices": nearest.astype(np.uint32), "weights": weights}
    actions = []
    for clip in range(clips):
        actions.append(
            {
                "name": f"{obj.name}_clip_{clip}",
                "fps": 24.0,
                "frame_start": 1.0,
                "rotation_quaternion": random_unit_quaternions(rng, (frames, bones), 0.3),
                "location": rng.normal(0.0, 0.02, (frames, bones, 3)).astype(np.float32),
                "scale": (1.0 + rng.normal(0.0, 0.01, (frames, bones, 3))).astype(np.float32),
            }
        )
    payload["actions"] = actions
    if shape_keys:
        deltas = rng.normal(0.0, 0.02, (shape_keys, vertex_count, 3)).astype(np.float32)
        spec = {"names": [f"shape_{i:02d}" for i in range(shape_keys)], "deltas": deltas}
        if shape_animation:
            spec["animation"] = {
                "name": obj.name + "_shapes",
                "fps": 24.0,
                "frame_start": 1.0,
                "values": rng.uniform(0.0, 1.0, (frames, shape_keys)).astype(np.float32),
            }
        payload["shape_keys"] = spec
    if with_attributes:
        payload["colors"] = [
            {"name": "rig_point_color", "domain": "POINT",
             "data": rng.uniform(0, 1, (vertex_count, 4)).astype(np.float32)},
            {"name": "rig_corner_color", "domain": "CORNER",
             "data": rng.uniform(0, 1, (len(mesh.loops), 4)).astype(np.float32)},
        ]
        payload["int_attributes"] = [
            {"name": "palette_label", "domain": "FACE",
             "data": rng.integers(0, 8, len(mesh.polygons)).astype(np.int32)},
            {"name": "vertex_part", "domain": "POINT",
             "data": rng.integers(-3, 1000, vertex_count).astype(np.int32)},
        ]
    if with_points:
        payload["point_clouds"] = [
            {"name": obj.name + "_decals",
             "positions": rng.normal(0.0, 0.3, (50, 3)).astype(np.float32),
             "colors": rng.uniform(0, 1, (50, 4)).astype(np.float32)}
        ]
    return payload


def build_skinned_character(path):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene_write = load_addon_module("scene_write")
    obj = tube_mesh("Character", rings=24, segments=16)
    payload = character_payload(obj, bones=6, frames=24, shape_keys=0, seed=1)
    scene_write.write_character(bpy.context, obj, payload)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 24
    bpy.ops.wm.save_as_mainfile(filepath=path, compress=True)


def build_shape_key_anim(path):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene_write = load_addon_module("scene_write")
    obj = tube_mesh("Blob", rings=12, segments=12)
    full = character_payload(obj, bones=1, frames=30, shape_keys=3, seed=2)
    scene_write.write_character(bpy.context, obj, {"shape_keys": full["shape_keys"]})
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 30
    bpy.ops.wm.save_as_mainfile(filepath=path, compress=True)


FIXTURES = {
    "skinned_character.blend": build_skinned_character,
    "shape_key_anim.blend": build_shape_key_anim,
}


def main(out_dir=HERE):
    os.makedirs(out_dir, exist_ok=True)
    written = []
    for name, build in FIXTURES.items():
        path = os.path.join(out_dir, name)
        build(path)
        written.append(path)
    return written


if __name__ == "__main__":
    for written_path in main(sys.argv[1] if len(sys.argv) > 1 else HERE):
        print("wrote", written_path)
