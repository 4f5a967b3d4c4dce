"""scene_write in real bpy: every data kind written from arrays, read back and
compared with the payload; validation; all-or-nothing rollback; undo design.

Undo: `bpy.ops.ed.undo` cannot run in background bpy (its poll needs a
window; `test_undo_is_not_available_headless` pins that fact, so the day it
becomes possible this test fails and a real undo test replaces it). One undo
step per write-back is therefore argued by design, see the module docstring
of addon/scene_write/__init__.py: write_character pushes no undo step itself
and every operator it calls runs nested inside the calling operator, whose
`bl_options = {'REGISTER', 'UNDO'}` makes Blender push exactly one memfile
step after execute(); `test_write_pushes_no_undo_step_of_its_own` checks
the "pushes nothing itself" half through the undo history length.
"""

import os
import sys

import bpy
import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "blend_fixtures"))
import make_fixtures as mf  # noqa: E402

scene_write = mf.load_addon_module("scene_write")
scene_read = mf.load_addon_module("scene_read")


@pytest.fixture
def tube():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return mf.tube_mesh("Body", rings=10, segments=8)


def dense(indices, weights, bones):
    out = np.zeros((len(indices), bones), dtype=np.float32)
    np.put_along_axis(out, indices.astype(np.int64), weights, 1)
    return out


# ----------------------------------------------------------------- fingerprint


def _hash_collection(collection, attribute, width, dtype):
    buffer = np.empty(len(collection) * width, dtype=dtype)
    if len(collection):
        collection.foreach_get(attribute, buffer)
    return buffer.tobytes()


def scene_fingerprint():
    """Everything write_character could touch, as comparable plain data."""
    data = {}
    for kind in ("objects", "meshes", "armatures", "actions", "node_groups", "pointclouds",
                 "shape_keys", "collections", "materials", "images"):
        data[kind] = sorted(id_.name for id_ in getattr(bpy.data, kind))
    view_layer = bpy.context.view_layer
    data["active"] = view_layer.objects.active.name if view_layer.objects.active else None
    data["mode"] = bpy.context.mode
    data["selected"] = sorted(o.name for o in view_layer.objects if o.select_get())
    for obj in bpy.data.objects:
        entry = {
            "type": obj.type,
            "parent": obj.parent.name if obj.parent else None,
            "parent_type": obj.parent_type,
            "matrix_world": tuple(tuple(row) for row in obj.matrix_world),
            "matrix_parent_inverse": tuple(tuple(row) for row in obj.matrix_parent_inverse),
            "modifiers": [(m.name, m.type) for m in obj.modifiers],
            "vertex_groups": [g.name for g in obj.vertex_groups],
            "collections": sorted(c.name for c in obj.users_collection),
            "action": (obj.animation_data.action.name
                       if obj.animation_data and obj.animation_data.action else None),
            "has_animation_data": obj.animation_data is not None,
        }
        if obj.type == "MESH":
            mesh = obj.data
            entry["attributes"] = sorted((a.name, a.domain, a.data_type) for a in mesh.attributes)
            entry["positions"] = _hash_collection(mesh.vertices, "co", 3, np.float32)
            key = mesh.shape_keys
            entry["shape_keys"] = [b.name for b in key.key_blocks] if key else None
            entry["key_animation"] = (key.animation_data is not None) if key else None
            try:
                entry["weights"] = scene_read.read_vertex_groups(obj)["weights"].tobytes()
            except scene_read.SceneDataError:
                entry["weights"] = None
        data[obj.name] = entry
    return data


# ---------------------------------------------------------- full write-back


def test_every_kind_round_trips_through_blender_data(tube):
    payload = mf.character_payload(tube, bones=5, frames=7, shape_keys=3, seed=3)
    created = scene_write.write_character(bpy.context, tube, payload)

    arm_obj = bpy.data.objects[created["armature_object"]]
    arm = scene_read.read_armature(arm_obj)
    spec = payload["armature"]
    assert arm["bone_names"] == spec["bone_names"]
    np.testing.assert_array_equal(arm["parents"], spec["parents"])
    np.testing.assert_array_equal(arm["heads"], spec["heads"])
    np.testing.assert_allclose(arm["tails"], spec["tails"], atol=1e-6)
    np.testing.assert_allclose(arm["rolls"], spec["rolls"], atol=1e-5)
    np.testing.assert_array_equal(arm["deform"], spec["deform"])
    np.testing.assert_array_equal(arm["world_from_armature"], np.array(tube.matrix_world, np.float32))

    assert tube.parent == arm_obj
    assert tube.modifiers[0].type == "ARMATURE" and tube.modifiers[0].object == arm_obj
    groups = scene_read.read_vertex_groups(tube)
    assert groups["names"] == spec["bone_names"]
    np.testing.assert_array_equal(
        groups["weights"], dense(payload["skin"]["indices"], payload["skin"]["weights"], 5)
    )

    first, second = payload["actions"]
    assert arm_obj.animation_data.action.name == first["name"]
    assert arm_obj.animation_data.action_slot == arm_obj.animation_data.action.slots[0]
    curves = scene_read.read_action_fcurves(bpy.data.actions[first["name"]])
    assert len(curves) == 5 * (4 + 3 + 3)
    for bone_index, bone in enumerate(spec["bone_names"]):
        for channel in ("rotation_quaternion", "location", "scale"):
            for component in range(first[channel].shape[2]):
                keys = curves[(f'pose.bones["{bone}"].{channel}', component)]
                np.testing.assert_array_equal(keys[:, 0], np.arange(1, 8, dtype=np.float32))
                np.testing.assert_array_equal(keys[:, 1], first[channel][:, bone_index, component])
    fcurve = bpy.data.actions[first["name"]].layers[0].strips[0].channelbag(
        bpy.data.actions[first["name"]].slots[0]).fcurves[0]
    assert {k.interpolation for k in fcurve.keyframe_points} == {"LINEAR"}
    stash = arm_obj.animation_data.nla_tracks
    assert len(stash) == 1 and stash[0].mute
    assert stash[0].strips[0].action.name == second["name"]
    stashed = scene_read.read_action_fcurves(bpy.data.actions[second["name"]])
    np.testing.assert_array_equal(
        stashed[('pose.bones["bone_02"].location', 1)][:, 1], second["location"][:, 2, 1]
    )

    bpy.context.view_layer.update()  # evaluate the key's animation at frame 1
    keys = scene_read.read_shape_keys(tube)
    assert keys["names"] == ["Basis"] + payload["shape_keys"]["names"]
    # The animation drives the values (frame 1 = first row); without
    # animation they stay 0 (test_existing_shape_keys_...).
    np.testing.assert_array_equal(
        keys["values"], np.concatenate([[0.0], payload["shape_keys"]["animation"]["values"][0]]).astype(np.float32)
    )
    np.testing.assert_array_equal(keys["relative_to"], np.zeros(4, np.int32))
    basis = keys["positions"][0]
    np.testing.assert_array_equal(keys["positions"][1:], basis + payload["shape_keys"]["deltas"])
    key = tube.data.shape_keys
    key_action = key.animation_data.action
    assert key_action.name == created["shape_key_action"]
    slot = key.animation_data.action_slot
    assert getattr(slot, "target_id_type", getattr(slot, "id_root", None)) == "KEY"  # 5.0 / 4.5 name
    key_curves = scene_read.read_action_fcurves(key_action)
    values = payload["shape_keys"]["animation"]["values"]
    for index, name in enumerate(payload["shape_keys"]["names"]):
        np.testing.assert_array_equal(key_curves[(f'key_blocks["{name}"].value', 0)][:, 1],
                                      values[:, index])

    mesh_data = scene_read.read_mesh(tube, bpy.context.evaluated_depsgraph_get())
    for item in payload["colors"]:
        domain, data = mesh_data["colors"][item["name"]]
        assert domain == item["domain"]
        np.testing.assert_array_equal(data, item["data"])
    for item in payload["int_attributes"]:
        attribute = tube.data.attributes[item["name"]]
        assert (attribute.domain, attribute.data_type) == (item["domain"], "INT")
        got = np.empty(len(attribute.data), np.int32)
        attribute.data.foreach_get("value", got)
        np.testing.assert_array_equal(got, item["data"])

    cloud = bpy.data.objects[created["point_clouds"][0]]
    assert cloud.type == "POINTCLOUD" and cloud.parent == tube
    points = payload["point_clouds"][0]
    got = np.empty(len(points["positions"]) * 3, np.float32)
    cloud.data.attributes["position"].data.foreach_get("vector", got)
    np.testing.assert_array_equal(got.reshape(-1, 3), points["positions"])
    colors = np.empty(len(points["positions"]) * 4, np.float32)
    cloud.data.attributes["Color"].data.foreach_get("color", colors)
    np.testing.assert_array_equal(colors.reshape(-1, 4), points["colors"])
    # The loose-vertex mesh used for the conversion is gone.
    assert sorted(m.name for m in bpy.data.meshes) == ["Body"]


def test_armature_deforms_the_mesh_like_linear_blend_skinning(tube):
    payload = mf.character_payload(tube, bones=4, frames=3, shape_keys=0, seed=5,
                                   with_attributes=False, with_points=False)
    created = scene_write.write_character(bpy.context, tube, payload)
    arm_obj = bpy.data.objects[created["armature_object"]]
    bpy.context.scene.frame_set(3)
    deformed = scene_read.sample_mesh_animation(tube, None, 3, 3)[0]
    rest = np.empty(len(tube.data.vertices) * 3, np.float32)
    tube.data.vertices.foreach_get("co", rest)
    rest = rest.reshape(-1, 3)
    # Blender's pose matrices (armature space) give the skinning matrices.
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = arm_obj.evaluated_get(depsgraph)
    names = payload["armature"]["bone_names"]
    skin_from_rest = np.stack([
        np.array(evaluated.pose.bones[n].matrix) @ np.linalg.inv(np.array(arm_obj.data.bones[n].matrix_local))
        for n in names])
    weights = dense(payload["skin"]["indices"], payload["skin"]["weights"], 4).astype(np.float64)
    homogeneous = np.concatenate([rest, np.ones((len(rest), 1))], 1)
    blended = np.einsum("vb,bij,vj->vi", weights, skin_from_rest, homogeneous)[:, :3]
    np.testing.assert_allclose(deformed, blended, atol=2e-5)
    assert np.abs(deformed - rest).max() > 1e-2  # the pose really moved it


def test_fast_and_reference_weight_paths_agree(tube):
    payload = mf.character_payload(tube, bones=6, frames=2, shape_keys=0, seed=7,
                                   with_attributes=False, with_points=False)
    part = {"armature": payload["armature"], "skin": payload["skin"]}
    results = {}
    for path in ("add", "nodes"):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        obj = mf.tube_mesh("Body", rings=10, segments=8)
        attributes_before = sorted(a.name for a in obj.data.attributes)
        scene_write.write_character(bpy.context, obj, part, _weights_path=path)
        assert sorted(a.name for a in obj.data.attributes) == attributes_before
        assert [m.type for m in obj.modifiers] == ["ARMATURE"]
        assert len(bpy.data.node_groups) == 0
        results[path] = scene_read.read_vertex_groups(obj)
    assert results["add"]["names"] == results["nodes"]["names"]
    np.testing.assert_array_equal(results["add"]["weights"], results["nodes"]["weights"])
    np.testing.assert_array_equal(
        results["add"]["weights"], dense(payload["skin"]["indices"], payload["skin"]["weights"], 6)
    )


def test_zero_weights_add_no_membership(tube):
    payload = mf.character_payload(tube, bones=3, frames=2, shape_keys=0, seed=1,
                                   with_attributes=False, with_points=False)
    payload["skin"]["weights"][:, 1:] = 0.0
    payload["skin"]["weights"][:, 0] = 1.0
    for path in ("add", "nodes"):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        obj = mf.tube_mesh("Body", rings=10, segments=8)
        scene_write.write_character(bpy.context, obj,
                                    {"armature": payload["armature"], "skin": payload["skin"]},
                                    _weights_path=path)
        assert all(len(v.groups) == 1 for v in obj.data.vertices), path


def test_existing_shape_keys_parent_and_edit_mode_are_respected(tube):
    basis = tube.shape_key_add(name="Basis", from_mix=False)
    old = tube.shape_key_add(name="Old", from_mix=False)
    old.value = 0.25
    holder = bpy.data.objects.new("Holder", None)
    bpy.context.scene.collection.objects.link(holder)
    holder.location = (1.0, 2.0, 3.0)
    tube.parent = holder
    bpy.context.view_layer.update()
    world_before = np.array(tube.matrix_world)
    bpy.context.view_layer.objects.active = tube
    tube.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    payload = mf.character_payload(tube, bones=3, frames=2, shape_keys=2, seed=2,
                                   with_attributes=False, with_points=False, shape_animation=False)
    scene_write.write_character(bpy.context, tube, payload)
    assert bpy.context.mode == "EDIT_MESH" and bpy.context.view_layer.objects.active == tube
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.update()
    np.testing.assert_allclose(np.array(tube.matrix_world), world_before, atol=1e-6)
    keys = scene_read.read_shape_keys(tube)
    assert keys["names"] == ["Basis", "Old", "shape_00", "shape_01"]
    np.testing.assert_array_equal(keys["values"], np.array([basis.value, 0.25, 0, 0], np.float32))
    np.testing.assert_array_equal(keys["positions"][2:], keys["positions"][0] + payload["shape_keys"]["deltas"])
    # With shape keys on the mesh the fast weight path is not possible; the
    # reference path must have been taken and be exact.
    np.testing.assert_array_equal(
        scene_read.read_vertex_groups(tube)["weights"],
        dense(payload["skin"]["indices"], payload["skin"]["weights"], 3),
    )


# ------------------------------------------------------------------ validation


def _bad_payloads(obj):
    good = mf.character_payload(obj, bones=3, frames=4, shape_keys=2, seed=4)

    def with_change(change):
        import copy
        payload = copy.deepcopy(good)
        change(payload)
        return payload

    def nan_head(p):
        p["armature"]["heads"][1, 2] = np.nan

    def inf_delta(p):
        p["shape_keys"]["deltas"][0, 0, 0] = np.inf

    def bad_index(p):
        p["skin"]["indices"][5, 0] = 9

    def negative_index(p):
        p["skin"]["indices"] = p["skin"]["indices"].astype(np.int64)
        p["skin"]["indices"][5, 0] = -1

    def short_weights(p):
        p["skin"]["weights"] = p["skin"]["weights"][:-1]

    def unsorted_parents(p):
        p["armature"]["parents"] = np.array([-1, 2, 0], np.int32)

    def duplicate_bone(p):
        p["armature"]["bone_names"][2] = p["armature"]["bone_names"][0]

    def zero_bone(p):
        p["armature"]["tails"][1] = p["armature"]["heads"][1]

    def wrong_color_count(p):
        p["colors"][1]["data"] = p["colors"][1]["data"][:10]

    def float_labels(p):
        p["int_attributes"][0]["data"] = p["int_attributes"][0]["data"].astype(np.float32)

    def wrong_quat_width(p):
        p["actions"][0]["rotation_quaternion"] = p["actions"][0]["rotation_quaternion"][..., :3]

    def zero_fps(p):
        p["actions"][1]["fps"] = 0

    def unknown_key(p):
        p["bones"] = []

    def skin_without_armature(p):
        del p["armature"]

    def long_name(p):
        p["colors"][0]["name"] = "x" * 80

    def taken_action_name(p):
        p["actions"][0]["name"] = "UserAction"

    def same_action_names(p):
        p["shape_keys"]["animation"]["name"] = p["actions"][1]["name"]

    cases = [taken_action_name, same_action_names, nan_head, inf_delta, bad_index, negative_index, short_weights, unsorted_parents,
             duplicate_bone, zero_bone, wrong_color_count, float_labels, wrong_quat_width,
             zero_fps, unknown_key, skin_without_armature, long_name]
    return [(case.__name__, with_change(case)) for case in cases]


def test_invalid_payloads_raise_before_creating_anything(tube):
    bpy.data.actions.new("UserAction")
    cases = _bad_payloads(tube)
    before = scene_fingerprint()
    for name, payload in cases:
        with pytest.raises(scene_write.PayloadError) as caught:
            scene_write.write_character(bpy.context, tube, payload)
        assert str(caught.value), name
        assert scene_fingerprint() == before, name


def test_existing_names_are_refused(tube):
    tube.vertex_groups.new(name="bone_01")
    payload = mf.character_payload(tube, bones=3, frames=2, shape_keys=0, seed=4)
    before = scene_fingerprint()
    with pytest.raises(scene_write.PayloadError, match="already has a vertex group 'bone_01'"):
        scene_write.write_character(bpy.context, tube, payload)
    assert scene_fingerprint() == before


# -------------------------------------------------------------- all or nothing


# "module.function" of scene_write: write_character and the writers call
# each other through their modules, so replacing the attribute takes effect.
@pytest.mark.parametrize("failing", ["attributes.write_attributes", "point_clouds.write_point_cloud",
                                     "fcurves.fill_fcurves", "armature.add_armature_modifier"])
def test_failure_midway_leaves_the_scene_exactly_as_before(tube, monkeypatch, failing):
    # A pre-existing scene to protect: a second mesh, an action, a selection.
    other = mf.tube_mesh("Other", rings=3, segments=4)
    other.select_set(True)
    bpy.context.view_layer.objects.active = other
    bpy.data.actions.new("UserAction")
    payload = mf.character_payload(tube, bones=4, frames=5, shape_keys=2, seed=9)
    before = scene_fingerprint()
    module_name, failing = failing.split(".")
    module = getattr(scene_write, module_name)
    original = getattr(module, failing)
    calls = {"n": 0}

    def fail_after_some_work(*args, **kwargs):
        calls["n"] += 1
        result = original(*args, **kwargs)
        # Let the first call finish (so data exists to clean up), then fail.
        if calls["n"] >= 2 or failing in ("write_point_cloud", "add_armature_modifier"):
            raise RuntimeError("injected failure")
        return result

    monkeypatch.setattr(module, failing, fail_after_some_work)
    with pytest.raises(RuntimeError, match="injected failure"):
        scene_write.write_character(bpy.context, tube, payload)
    assert calls["n"] >= 1
    assert scene_fingerprint() == before
    # And the same payload then writes cleanly, with the names it asked for.
    monkeypatch.setattr(module, failing, original)
    created = scene_write.write_character(bpy.context, tube, payload)
    assert created["armature_object"] == "Body_rig"
    assert created["actions"] == ["Body_clip_0", "Body_clip_1"]


def test_failure_in_the_fast_weight_path_is_rolled_back(tube, monkeypatch):
    payload = mf.character_payload(tube, bones=4, frames=2, shape_keys=0, seed=9)
    before = scene_fingerprint()

    def broken_apply(**kwargs):
        raise RuntimeError("injected apply failure")

    real_object_ops = bpy.ops.object

    class FakeOps:
        def __getattr__(self, name):
            return getattr(real_object_ops, name)

        modifier_apply = staticmethod(broken_apply)

    monkeypatch.setattr(scene_write.bpy.ops, "object", FakeOps(), raising=False)
    with pytest.raises(RuntimeError, match="injected apply failure"):
        scene_write.write_character(bpy.context, tube, payload, _weights_path="nodes")
    monkeypatch.undo()
    assert scene_fingerprint() == before


# ------------------------------------------------------------------------ undo


def test_undo_is_not_available_headless():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert not bpy.ops.ed.undo.poll()


def test_write_pushes_no_undo_step_of_its_own(tube):
    # Headless bpy records no undo history we can read, so check the
    # contract from the other side: the function never calls undo_push unless
    # asked, and undo_push=True calls it exactly once.
    calls = []
    real_push = bpy.ops.ed.undo_push

    class Ed:
        @staticmethod
        def undo_push(**kwargs):
            calls.append(kwargs)
            return real_push(**kwargs)

    payload = mf.character_payload(tube, bones=3, frames=2, shape_keys=1, seed=0)
    original_ed = bpy.ops.ed
    try:
        bpy.ops.ed = Ed()
        scene_write.write_character(bpy.context, tube, payload)
        assert calls == []
        bpy.ops.wm.read_factory_settings(use_empty=True)
        obj = mf.tube_mesh("Body", rings=10, segments=8)
        scene_write.write_character(bpy.context, obj, payload, undo_push=True)
        assert len(calls) == 1
    finally:
        bpy.ops.ed = original_ed


# ----------------------------------------------------- called from an operator

_OPERATOR_PAYLOAD = {}


class LIMBER_OT_test_write_character(bpy.types.Operator):
    """How the add-on's operators call write_character: inside execute()."""

    bl_idname = "limber_test.write_character"
    bl_label = "Limber test write"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            _OPERATOR_PAYLOAD["created"] = scene_write.write_character(
                context, context.view_layer.objects.active, _OPERATOR_PAYLOAD["payload"])
        except (scene_write.PayloadError, RuntimeError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        return {"FINISHED"}


@pytest.fixture
def test_operator():
    bpy.utils.register_class(LIMBER_OT_test_write_character)
    yield bpy.ops.limber_test.write_character
    bpy.utils.unregister_class(LIMBER_OT_test_write_character)


def test_write_inside_an_undo_operator(tube, test_operator, monkeypatch):
    # The nested operators (mode_set, modifier_apply, convert) must work from
    # inside another operator's execute(), which is where the add-on runs them.
    bpy.context.view_layer.objects.active = tube
    payload = mf.character_payload(tube, bones=4, frames=3, shape_keys=2, seed=8)
    _OPERATOR_PAYLOAD["payload"] = payload
    monkeypatch.setattr(scene_write.skin, "FAST_WEIGHTS_MIN_CALLS", 1)  # exercise modifier_apply too
    assert test_operator() == {"FINISHED"}
    created = _OPERATOR_PAYLOAD["created"]
    assert bpy.data.objects[created["armature_object"]].type == "ARMATURE"
    assert bpy.data.objects[created["point_clouds"][0]].type == "POINTCLOUD"
    np.testing.assert_array_equal(
        scene_read.read_vertex_groups(tube)["weights"],
        dense(payload["skin"]["indices"], payload["skin"]["weights"], 4),
    )
    # A failing write inside the operator cancels it and leaves nothing behind.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = mf.tube_mesh("Body", rings=10, segments=8)
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = obj
    before = scene_fingerprint()

    def broken(*args, **kwargs):
        raise RuntimeError("injected failure")

    monkeypatch.setattr(scene_write.point_clouds, "write_point_cloud", broken)
    # Headless, an operator's ERROR report surfaces as a RuntimeError.
    with pytest.raises(RuntimeError, match="injected failure"):
        test_operator()
    assert scene_fingerprint() == before
