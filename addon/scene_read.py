"""Read Blender scene data into numpy arrays (bpy -> numpy).

Every bulk array is filled with `foreach_get` into a preallocated, C-contiguous
buffer of the contract's dtype (float32 / int32 / uint32); no Python loop runs
over vertices, corners, triangles or keys. Loops only run over things that
come in tens (bones, shape keys, materials, frames, files).

Space: Blender's (Z up, metres). Matrices are 4x4 with rows first, as
`numpy.array(mathutils.Matrix)` gives them (foreach_get hands matrices over
column-major; they are transposed here).

The module may be imported as part of the add-on package or on its own by
path (tests do that); it has no relative imports except the optional
`bpy_compat` sibling, which it can also load by path.
"""

import math
import os
import re

import bpy
import numpy as np

try:
    from . import bpy_compat
except ImportError:  # loaded by path, outside the add-on package
    import importlib.util as _importlib_util
    import sys as _sys

    _compat_name = "limber_addon_bpy_compat"
    bpy_compat = _sys.modules.get(_compat_name)
    if bpy_compat is None:
        _spec = _importlib_util.spec_from_file_location(
            _compat_name, os.path.join(os.path.dirname(os.path.abspath(__file__)), "bpy_compat.py")
        )
        bpy_compat = _importlib_util.module_from_spec(_spec)
        _spec.loader.exec_module(bpy_compat)
        _sys.modules[_compat_name] = bpy_compat


class SceneDataError(ValueError):
    """Scene data that cannot be read as asked; the message says how to fix it."""


def _get(collection, attribute, count, width, dtype):
    """`collection.foreach_get(attribute)` into a new (count, width) buffer."""
    shape = (count,) if width == 1 else (count, width)
    buffer = np.empty(count * width, dtype=dtype)
    if count:
        collection.foreach_get(attribute, buffer)
    return buffer.reshape(shape)


def _attribute_values(mesh, name, field, count, width, dtype):
    """A built-in attribute's values through its raw array, or None if absent.

    Blender stores int attributes as int32; the buffer is read as int32 and
    viewed as `dtype` (uint32 indices are never negative).
    """
    attribute = mesh.attributes.get(name)
    if attribute is None or len(attribute.data) != count:
        return None
    storage = np.int32 if np.dtype(dtype).kind in "iu" else dtype
    values = _get(attribute.data, field, count, width, storage)
    return values.view(dtype) if storage is not dtype else values


def _matrix(matrix):
    return np.ascontiguousarray(np.array(matrix, dtype=np.float32).reshape(4, 4))


def _require(obj, kinds, what):
    if obj is None:
        raise SceneDataError(f"{what}: no object given; pass a bpy.types.Object")
    if obj.type not in kinds:
        raise SceneDataError(
            f"{what}: object '{obj.name}' is a {obj.type}, expected one of {sorted(kinds)}"
        )


def _positions(mesh):
    return _get(mesh.vertices, "co", len(mesh.vertices), 3, np.float32)


# ---------------------------------------------------------------- materials


def _principled(material):
    if material is None or not bpy_compat.material_uses_nodes(material):
        return None
    for node in material.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED":
            return node
    return None


def _base_color_image(principled):
    """The image of an Image Texture node feeding Base Color, or None."""
    if principled is None:
        return None
    socket = principled.inputs.get("Base Color")
    if socket is None or not socket.is_linked:
        return None
    # Walk upstream through colour-mixing nodes until an image texture.
    pending = [link.from_node for link in socket.links]
    seen = set()
    while pending:
        node = pending.pop()
        if node.as_pointer() in seen:
            continue
        seen.add(node.as_pointer())
        if node.type == "TEX_IMAGE" and node.image is not None:
            return node.image
        for inp in node.inputs:
            pending.extend(link.from_node for link in inp.links)
    return None


def _image_path(image):
    """Absolute file path of an image, or None when it is packed or generated."""
    if image is None or image.packed_file is not None or image.source not in {"FILE", "SEQUENCE"}:
        return None
    if not image.filepath:
        return None
    return os.path.normpath(bpy.path.abspath(image.filepath, library=image.library))


def _material_colors_and_images(obj):
    slots = obj.material_slots
    colors = np.zeros((len(slots), 4), dtype=np.float32)
    images = {}
    for index, slot in enumerate(slots):
        material = slot.material
        if material is None:
            colors[index] = (0.8, 0.8, 0.8, 1.0)  # Blender's default surface
            images[index] = None
            continue
        principled = _principled(material)
        socket = principled.inputs.get("Base Color") if principled is not None else None
        colors[index] = socket.default_value if socket is not None else material.diffuse_color
        images[index] = _image_path(_base_color_image(principled))
    return colors, images


# --------------------------------------------------------------------- mesh


def read_mesh(obj, depsgraph):
    """Read the evaluated mesh of `obj` (modifiers, shape keys and armature applied).

    Returns a dict:
      "positions" f32[V,3] vertex positions in object space,
      "triangles" u32[T,3] vertex indices of the loop triangles,
      "tri_loops" u32[T,3] corner (loop) indices of those triangles,
      "corner_verts" u32[L] vertex of each corner,
      "normals" f32[V,3] vertex normals,
      "uvs" f32[L,2] the active UV map (key absent without one),
      "colors" {name: (domain, f32[N,4])} linear colour attributes,
      "material_colors" f32[M,4] Base Color per material slot,
      "tri_material" i32[T] material slot per triangle,
      "images" {slot index: absolute path of the Base Color image or None
      (no image, or an image packed into the .blend)},
      "world_from_object" f32[4,4].
    Works for any object the depsgraph can turn into a mesh (mesh, curve, text...).
    """
    if obj is None:
        raise SceneDataError("read_mesh: no object given; pass a bpy.types.Object")
    if depsgraph is None:
        raise SceneDataError("read_mesh: no depsgraph; pass context.evaluated_depsgraph_get()")
    evaluated = obj.evaluated_get(depsgraph)
    try:
        mesh = evaluated.to_mesh()
    except RuntimeError:
        mesh = None
    if mesh is None:
        raise SceneDataError(f"read_mesh: object '{obj.name}' ({obj.type}) has no mesh geometry")
    try:
        vertex_count = len(mesh.vertices)
        corner_count = len(mesh.loops)
        tris = mesh.loop_triangles
        if len(tris) == 0 and len(mesh.polygons) > 0:
            mesh.calc_loop_triangles()
        tri_count = len(tris)
        # Generic per-item foreach_get costs ~0.1 us an item; attribute arrays
        # are copied as raw memory, so read through them where they exist and
        # derive the rest with numpy (triangles = corner_verts[tri_loops]).
        corner_verts = _attribute_values(mesh, ".corner_vert", "value", corner_count, 1, np.uint32)
        if corner_verts is None:
            corner_verts = _get(mesh.loops, "vertex_index", corner_count, 1, np.uint32)
        tri_loops = _get(tris, "loops", tri_count, 3, np.uint32)
        tri_polygons = _get(mesh.loop_triangle_polygons, "value", tri_count, 1, np.int32)
        face_material = _attribute_values(
            mesh, "material_index", "value", len(mesh.polygons), 1, np.int32
        )
        positions = _attribute_values(mesh, "position", "vector", vertex_count, 3, np.float32)
        out = {
            "positions": positions if positions is not None else _positions(mesh),
            "triangles": np.ascontiguousarray(corner_verts[tri_loops]),
            "tri_loops": tri_loops,
            "corner_verts": corner_verts,
            "normals": _get(mesh.vertex_normals, "vector", vertex_count, 3, np.float32),
            "tri_material": (
                np.ascontiguousarray(face_material[tri_polygons])
                if face_material is not None
                else np.zeros(tri_count, dtype=np.int32)
            ),
        }
        uv_layer = mesh.uv_layers.active
        if uv_layer is not None:
            out["uvs"] = _get(uv_layer.uv, "vector", corner_count, 2, np.float32)
        colors = {}
        for attribute in mesh.color_attributes:
            count = len(attribute.data)
            colors[attribute.name] = (
                attribute.domain,
                _get(attribute.data, "color", count, 4, np.float32),
            )
        out["colors"] = colors
        out["material_colors"], out["images"] = _material_colors_and_images(obj)
        out["world_from_object"] = _matrix(obj.matrix_world)
        return out
    finally:
        evaluated.to_mesh_clear()


def read_shape_keys(obj):
    """Read the shape keys of a mesh object (its original data, not evaluated).

    Returns {"names" list[str], "positions" f32[S,V,3] absolute key positions
    in object space, "relative_to" i32[S] index of each key's reference key,
    "values" f32[S]}. A mesh without shape keys gives S = 0.
    """
    _require(obj, {"MESH"}, "read_shape_keys")
    mesh = obj.data
    vertex_count = len(mesh.vertices)
    key = mesh.shape_keys
    blocks = list(key.key_blocks) if key is not None else []
    index_of = {block.name: i for i, block in enumerate(blocks)}
    positions = np.empty((len(blocks), vertex_count, 3), dtype=np.float32)
    for i, block in enumerate(blocks):
        points = bpy_compat.shape_key_points(block)
        points.foreach_get("co", positions[i].reshape(-1))
    relative_to = np.array(
        [index_of.get(block.relative_key.name, 0) for block in blocks], dtype=np.int32
    )
    values = np.array([block.value for block in blocks], dtype=np.float32)
    return {
        "names": [block.name for block in blocks],
        "positions": positions,
        "relative_to": relative_to,
        "values": values,
    }


# ------------------------------------------------------------ vertex groups


def _vertex_group_reader_tree(group_names, prefix):
    """A geometry-node tree that copies each vertex group into a float attribute.

    Blender has no bulk getter for vertex weights; geometry nodes read a
    vertex group as a point attribute (0 where a vertex is not a member), and
    a stored float attribute can then be read with one foreach_get.
    """
    tree = bpy.data.node_groups.new(prefix + "reader", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    group_in = tree.nodes.new("NodeGroupInput")
    group_out = tree.nodes.new("NodeGroupOutput")
    geometry = group_in.outputs[0]
    for index, name in enumerate(group_names):
        read = tree.nodes.new("GeometryNodeInputNamedAttribute")
        read.data_type = "FLOAT"
        read.inputs["Name"].default_value = name
        store = tree.nodes.new("GeometryNodeStoreNamedAttribute")
        store.data_type = "FLOAT"
        store.domain = "POINT"
        store.inputs["Name"].default_value = f"{prefix}{index}"
        tree.links.new(geometry, store.inputs["Geometry"])
        tree.links.new(read.outputs["Attribute"], store.inputs["Value"])
        geometry = store.outputs["Geometry"]
    tree.links.new(geometry, group_out.inputs[0])
    return tree


def read_vertex_groups(obj, context=None):
    """Read the vertex groups of a mesh object as a dense weight matrix.

    Returns {"names" list[str] in the object's group order, "weights" f32[V,G]
    dense, 0 where a vertex is not in a group}. Dense rather than top-K
    because the reader does not know K; callers sparsify.

    Reads the object's original mesh (not the evaluated one) through a
    temporary object sharing that mesh with a geometry-nodes modifier; the
    temporary object, its modifier and node tree are removed before return
    (also on error), so the scene is unchanged.
    """
    _require(obj, {"MESH"}, "read_vertex_groups")
    context = context or bpy.context
    names = [group.name for group in obj.vertex_groups]
    mesh = obj.data
    vertex_count = len(mesh.vertices)
    weights = np.zeros((vertex_count, len(names)), dtype=np.float32)
    if not names or vertex_count == 0:
        return {"names": names, "weights": weights}
    prefix = "__limber_vg_"
    tree = _vertex_group_reader_tree(names, prefix)
    probe = None
    try:
        probe = bpy.data.objects.new(prefix + "probe", mesh)
        # Vertex-group names live on the mesh (Blender 3.0+), so the probe
        # sees the same groups without copying anything.
        if [group.name for group in probe.vertex_groups] != names:
            raise SceneDataError(
                f"read_vertex_groups: '{obj.name}' group names do not match its mesh's"
            )
        modifier = probe.modifiers.new(prefix + "mod", "NODES")
        modifier.node_group = tree
        context.scene.collection.objects.link(probe)
        depsgraph = context.evaluated_depsgraph_get()
        evaluated = probe.evaluated_get(depsgraph)
        evaluated_mesh = evaluated.data
        if len(evaluated_mesh.vertices) != vertex_count:
            raise SceneDataError("read_vertex_groups: evaluation changed the vertex count")
        column = np.empty(vertex_count, dtype=np.float32)
        for index in range(len(names)):
            attribute = evaluated_mesh.attributes.get(f"{prefix}{index}")
            if attribute is None:
                raise SceneDataError(
                    f"read_vertex_groups: Blender did not evaluate group '{names[index]}'"
                )
            attribute.data.foreach_get("value", column)
            weights[:, index] = column
    finally:
        if probe is not None:
            bpy.data.objects.remove(probe, do_unlink=True)
        bpy.data.node_groups.remove(tree)
    return {"names": names, "weights": weights}


# ----------------------------------------------------------------- armature


def _parents_first_order(parents):
    """Indices ordered so every parent comes before its children (stable)."""
    children = [[] for _ in parents]
    roots = []
    for index, parent in enumerate(parents):
        (roots if parent < 0 else children[parent]).append(index)
    order = []
    stack = list(reversed(roots))
    while stack:
        index = stack.pop()
        order.append(index)
        stack.extend(reversed(children[index]))
    return order


def _rest_basis_rows(directions):
    """Blender's `vec_roll_to_mat3_normalized` with roll 0, rows-first 3x3s.

    Mirrors armature.cc, thresholds included, as the core's
    `skel::blender::zero_roll_frame` does, so rolls read here match the ones
    Blender stores and the core computes (tests/test_scene_read.py checks
    all three, bones within a degree of -Y included).
    """
    safe_threshold = 6.1e-3
    critical_threshold_sq = 2.5e-4 * 2.5e-4
    x, y, z = directions[:, 0], directions[:, 1], directions[:, 2]
    theta = 1.0 + y
    theta_alt = x * x + z * z
    regular = (theta > safe_threshold) | (theta_alt > critical_threshold_sq)
    near = regular & (theta <= safe_threshold)
    theta = np.where(near, theta_alt * 0.5 + theta_alt * theta_alt * 0.125, theta)
    theta = np.where(regular, theta, 1.0)
    basis = np.zeros((len(directions), 3, 3), dtype=np.float64)
    # Columns of Blender's column-major bMatrix become rows-first [row, col].
    basis[:, 0, 0] = 1.0 - x * x / theta
    basis[:, 1, 0] = -x
    basis[:, 2, 0] = -x * z / theta
    basis[:, 0, 1] = x
    basis[:, 1, 1] = y
    basis[:, 2, 1] = z
    basis[:, 0, 2] = -x * z / theta
    basis[:, 1, 2] = -z
    basis[:, 2, 2] = 1.0 - z * z / theta
    flipped = np.diag([-1.0, -1.0, 1.0])
    basis[~regular] = flipped
    return basis


def rolls_from_rest(armature_from_bone_rest):
    """Bone rolls (radians) from rest matrices, as Blender's `mat3_to_vec_roll`."""
    rotation = np.asarray(armature_from_bone_rest, dtype=np.float64)[:, :3, :3]
    directions = rotation[:, :, 1]
    norms = np.linalg.norm(directions, axis=1, keepdims=True)
    directions = directions / np.where(norms > 0.0, norms, 1.0)
    basis = _rest_basis_rows(directions)
    roll_matrix = np.einsum("bji,bjk->bik", basis, rotation)  # basis^T @ rotation
    return np.arctan2(roll_matrix[:, 0, 2], roll_matrix[:, 2, 2]).astype(np.float32)


def read_armature(arm_obj):
    """Read an armature object's rest skeleton.

    Returns {"bone_names" list[str] parents first, "parents" i32[B] (-1 for
    roots), "armature_from_bone_rest" f32[B,4,4] (Bone.matrix_local),
    "heads" f32[B,3], "tails" f32[B,3] in armature space, "rolls" f32[B]
    radians (recovered from matrix_local the way Blender does), "deform"
    bool[B], "world_from_armature" f32[4,4]}.
    """
    _require(arm_obj, {"ARMATURE"}, "read_armature")
    bones = arm_obj.data.bones
    count = len(bones)
    names = [bone.name for bone in bones]
    index_of = {name: i for i, name in enumerate(names)}
    file_parents = [index_of[b.parent.name] if b.parent is not None else -1 for b in bones]
    order = np.array(_parents_first_order(file_parents), dtype=np.int64)
    rank = np.empty(count, dtype=np.int64)
    rank[order] = np.arange(count)
    matrices = _get(bones, "matrix_local", count, 16, np.float32).reshape(count, 4, 4)
    matrices = np.ascontiguousarray(matrices.transpose(0, 2, 1)[order])
    heads = np.ascontiguousarray(_get(bones, "head_local", count, 3, np.float32)[order])
    tails = np.ascontiguousarray(_get(bones, "tail_local", count, 3, np.float32)[order])
    deform = _get(bones, "use_deform", count, 1, bool)[order]
    parents = np.array(
        [rank[file_parents[i]] if file_parents[i] >= 0 else -1 for i in order], dtype=np.int32
    )
    return {
        "bone_names": [names[i] for i in order],
        "parents": parents,
        "armature_from_bone_rest": matrices,
        "heads": heads,
        "tails": tails,
        "rolls": rolls_from_rest(matrices) if count else np.zeros(0, np.float32),
        "deform": np.ascontiguousarray(deform),
        "world_from_armature": _matrix(arm_obj.matrix_world),
    }


def read_action_fcurves(action, slot=None):
    """Keyframes of an action's F-curves for one slot (default: the first).

    Returns {(data_path, array_index): f32[N,2] (frame, value)}; walks
    layers -> keyframe strips -> the slot's channelbag. Used to check
    write-backs; sampled poses come from `sample_mesh_animation`.
    """
    if action is None:
        raise SceneDataError("read_action_fcurves: no action given")
    if slot is None:
        if len(action.slots) == 0:
            return {}
        slot = action.slots[0]
    curves = {}
    for layer in action.layers:
        for strip in layer.strips:
            if strip.type != "KEYFRAME":
                continue
            channelbag = strip.channelbag(slot)
            if channelbag is None:
                continue
            for fcurve in channelbag.fcurves:
                points = fcurve.keyframe_points
                curves[(fcurve.data_path, fcurve.array_index)] = _get(
                    points, "co", len(points), 2, np.float32
                )
    return curves


# ---------------------------------------------------------------- animation


def sample_mesh_animation(obj, depsgraph, frame_start, frame_end, context=None):
    """Evaluated vertex positions of `obj` at each frame of [frame_start, frame_end].

    Returns f32[F,V,3] in object space, F = frame_end - frame_start + 1. Any
    deformer works (shape keys, armature, mesh cache / Alembic, geometry
    nodes) since it reads the depsgraph's result. The scene's current frame
    is restored afterwards. `depsgraph` is accepted for the shared contract;
    each frame is evaluated through `context.evaluated_depsgraph_get()` after
    `scene.frame_set`, which is the depsgraph that frame change updates.
    Raises SceneDataError if the vertex count changes
    between frames (topology-changing animation cannot be sampled this way).
    """
    if obj is None:
        raise SceneDataError("sample_mesh_animation: no object given")
    frame_start, frame_end = int(frame_start), int(frame_end)
    if frame_end < frame_start:
        raise SceneDataError(
            f"sample_mesh_animation: frame_end ({frame_end}) is before frame_start ({frame_start})"
        )
    context = context or bpy.context
    scene = context.scene
    saved_frame, saved_subframe = scene.frame_current, scene.frame_subframe
    frames = None
    try:
        for offset, frame in enumerate(range(frame_start, frame_end + 1)):
            scene.frame_set(frame)
            depsgraph = context.evaluated_depsgraph_get()
            evaluated = obj.evaluated_get(depsgraph)
            mesh = evaluated.to_mesh()
            try:
                if mesh is None:
                    raise SceneDataError(
                        f"sample_mesh_animation: '{obj.name}' has no mesh at frame {frame}"
                    )
                count = len(mesh.vertices)
                if frames is None:
                    frames = np.empty((frame_end - frame_start + 1, count, 3), dtype=np.float32)
                elif count != frames.shape[1]:
                    raise SceneDataError(
                        f"sample_mesh_animation: '{obj.name}' has {count} vertices at frame "
                        f"{frame} but {frames.shape[1]} at frame {frame_start}; sample only "
                        "animations with constant topology"
                    )
                mesh.vertices.foreach_get("co", frames[offset].reshape(-1))
            finally:
                evaluated.to_mesh_clear()
    finally:
        scene.frame_set(saved_frame, subframe=saved_subframe)
    return frames


def sample_meshes(objects, frame_start, frame_end, context=None):
    """Evaluated vertices and world matrices of several objects at each frame
    of [frame_start, frame_end], one frame change per frame for all of them.

    Returns one dict per object, in `objects`' order: "positions" f32[F,V,3]
    in the object's space (what `sample_mesh_animation` gives), and
    "world_from_object" f32[F,4,4], the evaluated world matrix at each frame
    (it moves for a child of an animated bone, object or constraint). Both
    together give the world positions (`to_world`). The scene's current
    frame is restored afterwards. Raises SceneDataError for a non-mesh or
    a vertex count that changes between frames.
    """
    frame_start, frame_end = int(frame_start), int(frame_end)
    if frame_end < frame_start:
        raise SceneDataError(
            f"sample_meshes: frame_end ({frame_end}) is before frame_start ({frame_start})"
        )
    return sample_meshes_at(objects, range(frame_start, frame_end + 1), context)


def sample_meshes_at(objects, frames, context=None):
    """`sample_meshes` at the given frames (numbers, in order; a fractional
    frame is set as the whole frame plus a subframe), one frame change per
    frame for all objects. Same return value, F = len(frames); the scene's
    current frame (and subframe) is restored afterwards."""
    objects = list(objects)
    if not objects or any(obj is None for obj in objects):
        raise SceneDataError("sample_meshes: give the objects to sample")
    frames = [float(frame) for frame in frames]
    if not frames:
        raise SceneDataError("sample_meshes: give at least one frame")
    context = context or bpy.context
    scene = context.scene
    count = len(frames)
    saved_frame, saved_subframe = scene.frame_current, scene.frame_subframe
    out = [None] * len(objects)
    try:
        for offset, frame in enumerate(frames):
            whole = math.floor(frame)
            scene.frame_set(int(whole), subframe=frame - whole)
            depsgraph = context.evaluated_depsgraph_get()
            for index, obj in enumerate(objects):
                evaluated = obj.evaluated_get(depsgraph)
                mesh = evaluated.to_mesh()
                try:
                    if mesh is None:
                        raise SceneDataError(
                            f"sample_meshes: '{obj.name}' has no mesh at frame {frame:g}"
                        )
                    vertices = len(mesh.vertices)
                    if out[index] is None:
                        out[index] = {
                            "positions": np.empty((count, vertices, 3), dtype=np.float32),
                            "world_from_object": np.empty((count, 4, 4), dtype=np.float32),
                        }
                    elif vertices != out[index]["positions"].shape[1]:
                        raise SceneDataError(
                            f"sample_meshes: '{obj.name}' has {vertices} vertices at frame "
                            f"{frame:g} but {out[index]['positions'].shape[1]} at frame "
                            f"{frames[0]:g}; sample only animations with constant topology"
                        )
                    mesh.vertices.foreach_get("co", out[index]["positions"][offset].reshape(-1))
                    out[index]["world_from_object"][offset] = _matrix(evaluated.matrix_world)
                finally:
                    evaluated.to_mesh_clear()
    finally:
        scene.frame_set(saved_frame, subframe=saved_subframe)
    return out


def to_world(positions, world_from_object):
    """Object-space `positions` f32[..., V, 3] moved into world space by
    `world_from_object` f32[4,4] (one matrix) or f32[F,4,4] (one per frame of
    f32[F,V,3] positions), computed in float64, returned as float32."""
    matrix = np.asarray(world_from_object, dtype=np.float64)
    points = np.asarray(positions, dtype=np.float64)
    if matrix.ndim == 2:
        moved = points @ matrix[:3, :3].T + matrix[:3, 3]
    else:
        moved = np.einsum("fvj,fij->fvi", points, matrix[:, :3, :3]) + matrix[:, None, :3, 3]
    return np.ascontiguousarray(moved, dtype=np.float32)


# ----------------------------------------------------------- image sequences

_IMAGE_EXTENSIONS = {".png", ".jpg", ".jpeg", ".exr"}
_DIGITS = re.compile(r"(\d+)")


def _natural_key(name):
    return [int(part) if part.isdigit() else part.lower() for part in _DIGITS.split(name)]


def _list_images(folder):
    names = [
        n
        for n in os.listdir(folder)
        if os.path.splitext(n)[1].lower() in _IMAGE_EXTENSIONS
        and os.path.isfile(os.path.join(folder, n))
    ]
    return [os.path.join(folder, n) for n in sorted(names, key=_natural_key)]


def _srgb_to_linear(values):
    return np.where(values <= 0.04045, values / 12.92, ((values + 0.055) / 1.055) ** 2.4)


def _check_file_complete(path):
    """Reject truncated PNG / JPEG files, which Blender may load half-grey."""
    with open(path, "rb") as handle:
        data = handle.read()
    extension = os.path.splitext(path)[1].lower()
    if extension == ".png":
        if not data.startswith(b"\x89PNG\r\n\x1a\n") or b"IEND" not in data[-12:]:
            raise SceneDataError(
                f"read_image_sequence: '{path}' is not a complete PNG (truncated or "
                "corrupt); re-export the frame"
            )
    elif extension in {".jpg", ".jpeg"}:
        if not data.startswith(b"\xff\xd8") or not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
            raise SceneDataError(
                f"read_image_sequence: '{path}' is not a complete JPEG (truncated or "
                "corrupt); re-export the frame"
            )
    elif extension == ".exr":
        if not data.startswith(b"\x76\x2f\x31\x01"):
            raise SceneDataError(f"read_image_sequence: '{path}' is not an OpenEXR file")


def _load_pixels(path, as_data):
    """Pixels of one file as f32[H,W,4], row 0 at the top, linear unless `as_data`."""
    _check_file_complete(path)
    try:
        image = bpy.data.images.load(path, check_existing=False)
    except RuntimeError as error:
        raise SceneDataError(f"read_image_sequence: cannot read '{path}': {error}") from error
    try:
        # EXR holds scene-linear values: read them raw, whatever colour space
        # Blender guesses for the file. Masks are data, never colour.
        if as_data or path.lower().endswith(".exr"):
            image.colorspace_settings.is_data = True
        width, height = image.size
        if width == 0 or height == 0 or not image.has_data and len(image.pixels) == 0:
            raise SceneDataError(
                f"read_image_sequence: '{path}' decoded to an empty image (truncated or corrupt)"
            )
        pixels = np.empty(width * height * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        if not image.is_float and not as_data and image.colorspace_settings.name == "sRGB":
            pixels = pixels.reshape(-1, 4)
            pixels[:, :3] = _srgb_to_linear(pixels[:, :3])
        # Blender stores the bottom row first; the project's convention is row 0 at the top.
        return np.ascontiguousarray(pixels.reshape(height, width, 4)[::-1])
    finally:
        bpy.data.images.remove(image)


def _sequence_files(image):
    """Files of an image-datablock sequence: same stem, any frame number."""
    first = bpy.path.abspath(image.filepath, library=image.library)
    folder, name = os.path.split(first)
    stem, extension = os.path.splitext(name)
    match = re.match(r"^(.*?)(\d+)$", stem)
    if match is None:
        raise SceneDataError(
            f"read_image_sequence: image '{image.name}' path '{name}' has no frame number"
        )
    prefix = match.group(1)
    pattern = re.compile(re.escape(prefix) + r"(\d+)" + re.escape(extension) + r"$")
    found = [n for n in os.listdir(folder) if pattern.match(n)]
    return [os.path.join(folder, n) for n in sorted(found, key=_natural_key)]


def read_image_sequence(source, masks=None):
    """Read a sequence of frames (linear RGB[A]) and their masks.

    `source` is a folder of PNG / JPEG / EXR files (natural sort order,
    `frame_2` before `frame_10`) or an Image datablock whose source is
    'SEQUENCE' (its files on disk are listed by frame number). Masks come, in
    this order, from `masks` (a folder of grey images, one per frame), from a
    `masks/` subfolder of the source folder, or from the frames' alpha. When
    no frame has alpha below 1 and no mask files exist, frames have 3
    channels and masks are all ones.

    Returns {"frames" f32[F,H,W,3|4] linear (8-bit sRGB files are decoded;
    EXR values are taken as stored, linear, with EXR's premultiplied alpha), row 0 at
    the top, "masks" f32[F,H,W] in [0,1], "paths" list[str]}. Raises
    SceneDataError for an empty folder, frames of different sizes, a mask
    count or size that does not match, or an unreadable / truncated file.
    """
    if isinstance(source, bpy.types.Image):
        if source.source != "SEQUENCE":
            raise SceneDataError(
                f"read_image_sequence: image '{source.name}' is a {source.source}, not an "
                "image sequence; pass a folder or a SEQUENCE image"
            )
        paths = _sequence_files(source)
        folder = os.path.dirname(paths[0]) if paths else None
    else:
        folder = os.fspath(source)
        if not os.path.isdir(folder):
            raise SceneDataError(f"read_image_sequence: '{folder}' is not a folder")
        paths = _list_images(folder)
    if not paths:
        raise SceneDataError(
            f"read_image_sequence: no PNG, JPEG or EXR files in '{folder}'"
        )
    first = _load_pixels(paths[0], as_data=False)
    height, width = first.shape[:2]
    frames = np.empty((len(paths), height, width, 4), dtype=np.float32)
    frames[0] = first
    for index, path in enumerate(paths[1:], start=1):
        pixels = _load_pixels(path, as_data=False)
        if pixels.shape != first.shape:
            raise SceneDataError(
                f"read_image_sequence: '{path}' is {pixels.shape[1]}x{pixels.shape[0]} but "
                f"'{paths[0]}' is {width}x{height}; all frames must share one size"
            )
        frames[index] = pixels
    mask_folder = masks
    if mask_folder is None and folder is not None and os.path.isdir(os.path.join(folder, "masks")):
        mask_folder = os.path.join(folder, "masks")
    has_alpha = bool(np.any(frames[..., 3] < 1.0))
    if mask_folder is not None:
        mask_paths = _list_images(mask_folder)
        if len(mask_paths) != len(paths):
            raise SceneDataError(
                f"read_image_sequence: {len(mask_paths)} mask files in '{mask_folder}' for "
                f"{len(paths)} frames; give one mask per frame"
            )
        mask_array = np.empty((len(paths), height, width), dtype=np.float32)
        for index, path in enumerate(mask_paths):
            pixels = _load_pixels(path, as_data=True)
            if pixels.shape[:2] != (height, width):
                raise SceneDataError(
                    f"read_image_sequence: mask '{path}' is {pixels.shape[1]}x{pixels.shape[0]}, "
                    f"frames are {width}x{height}"
                )
            mask_array[index] = pixels[..., 0]
    else:
        mask_array = np.ascontiguousarray(frames[..., 3])
    out_frames = frames if has_alpha else np.ascontiguousarray(frames[..., :3])
    return {"frames": out_frames, "masks": mask_array, "paths": paths}
