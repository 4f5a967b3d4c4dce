"""Rig from motion through the binding and the operator: a bent tube made in
numpy goes through ``limber_core.rig_from_motion`` (payload shapes, weights
summing to one, input errors), then through ``bpy.ops.limber.rig_from_motion``
in background Blender, which writes an armature, vertex groups, an Armature
modifier and an action onto a copy of the mesh."""

import json

import bpy
import numpy as np
import pytest

import limber_core

FRAMES = 12
FAST = {
    "voxel_resolution": 64,
    "smoothing_sigma": 1.5,
    "warmup_steps_per_motion": 100,
    "refine_steps": 100,
    "skin_solve_rounds": 2,
    "skin_round_steps": 100,
    "batch_vertices": 256,
}


def tube(rings=25, segments=20, radius=0.2, height=2.0):
    """A closed cylinder along z: f32[V,3] (V = rings*segments + 2), u32[T,3]."""
    z = np.linspace(0.0, height, rings)
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    side = np.concatenate(
        [np.column_stack([ring, np.full(segments, zi)]) for zi in z]
    )
    positions = np.vstack([side, [[0, 0, 0], [0, 0, height]]]).astype(np.float32)
    bottom, top = len(side), len(side) + 1
    tris = []
    for r in range(rings - 1):
        for s in range(segments):
            i0 = r * segments + s
            i1 = r * segments + (s + 1) % segments
            j0, j1 = i0 + segments, i1 + segments
            tris += [(i0, i1, j1), (i0, j1, j0)]
    last = (rings - 1) * segments
    for s in range(segments):
        tris.append((bottom, (s + 1) % segments, s))
        tris.append((top, last + s, last + (s + 1) % segments))
    return positions, np.array(tris, dtype=np.uint32)


def bend(positions, angle, pivot_z=1.0):
    """Rotates the upper half of the tube about the x axis through z = pivot_z."""
    out = positions.copy()
    upper = positions[:, 2] > pivot_z
    c, s = np.cos(angle), np.sin(angle)
    y, z = positions[upper, 1], positions[upper, 2] - pivot_z
    out[upper, 1] = c * y - s * z
    out[upper, 2] = s * y + c * z + pivot_z
    return out


def animation(positions, frames=FRAMES, max_angle=np.radians(60)):
    return np.stack(
        [bend(positions, max_angle * f / (frames - 1)) for f in range(frames)]
    ).astype(np.float32)


@pytest.fixture(scope="module")
def motion():
    positions, triangles = tube()
    return positions, triangles, animation(positions)


def test_binding_rigs_a_bending_tube(motion):
    positions, triangles, frames = motion
    payload, report = limber_core.rig_from_motion(
        positions=positions, triangles=triangles, frames=frames, fps=24.0, name="tube",
        config=FAST,
    )
    arm = payload["armature"]
    b = len(arm["bone_names"])
    assert b >= 2 and report["bones"] == b
    assert arm["parents"].dtype == np.int32 and arm["parents"].shape == (b,)
    assert arm["parents"][0] == -1 and (arm["parents"][1:] < np.arange(1, b)).all()
    assert arm["heads"].shape == (b, 3) and arm["tails"].shape == (b, 3)
    assert arm["rolls"].shape == (b,) and arm["deform"].dtype == bool and arm["deform"].all()
    skin = payload["skin"]
    v = positions.shape[0]
    assert skin["indices"].shape == skin["weights"].shape and skin["weights"].shape[0] == v
    assert skin["indices"].dtype == np.uint32 and (skin["indices"] < b).all()
    np.testing.assert_allclose(skin["weights"].sum(axis=1), 1.0, atol=1e-4)
    (action,) = payload["actions"]
    assert action["rotation_quaternion"].shape == (FRAMES, b, 4)
    assert action["location"].shape == (FRAMES, b, 3)
    assert action["fps"] == 24.0 and action["frame_start"] == 1
    q = action["rotation_quaternion"]
    np.testing.assert_allclose(np.linalg.norm(q, axis=2), 1.0, atol=1e-3)
    assert report["vertices"] == v and report["frames"] == FRAMES
    json.dumps(report)  # plain JSON types only


@pytest.mark.parametrize(
    "case",
    ["nan", "vertex_count", "single_frame", "unknown_config", "wrong_dtype"],
)
def test_binding_refuses_bad_input(motion, case):
    positions, triangles, frames = motion
    kwargs = dict(positions=positions, triangles=triangles, frames=frames, config=FAST)
    if case == "nan":
        bad = frames.copy()
        bad[3, 7, 1] = np.nan
        kwargs["frames"] = bad
    elif case == "vertex_count":
        kwargs["frames"] = np.ascontiguousarray(frames[:, :-1])
    elif case == "single_frame":
        kwargs["frames"] = np.ascontiguousarray(frames[:1])
    elif case == "unknown_config":
        kwargs["config"] = {**FAST, "no_such_setting": 1}
    elif case == "wrong_dtype":
        kwargs["frames"] = frames.astype(np.float64)
    with pytest.raises(limber_core.InputError):
        limber_core.rig_from_motion(**kwargs)


def test_defaults_accept_their_own_keys():
    defaults = limber_core.rig_from_motion_defaults()
    assert "voxel_resolution" in defaults and "refine_steps" in defaults


def _shape_key_tube(context):
    """The tube as a Blender mesh bending through one shape key keyed 0 -> 1
    over frames 1..12."""
    positions, triangles = tube()
    mesh = bpy.data.meshes.new("tube")
    mesh.from_pydata(positions.tolist(), [], triangles.tolist())
    mesh.update()
    obj = bpy.data.objects.new("tube", mesh)
    context.scene.collection.objects.link(obj)
    obj.shape_key_add(name="Basis")
    key = obj.shape_key_add(name="bend", from_mix=False)
    key.data.foreach_set("co", bend(positions, np.radians(60)).reshape(-1))
    key.value = 0.0
    key.keyframe_insert("value", frame=1)
    key.value = 1.0
    key.keyframe_insert("value", frame=FRAMES)
    context.scene.frame_start, context.scene.frame_end = 1, FRAMES
    context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj


def test_operator_writes_a_rig(addon):
    context = bpy.context
    source = _shape_key_tube(context)
    result = bpy.ops.limber.rig_from_motion(
        frame_start=1, frame_end=FRAMES, warmup_steps=100, refine_steps=100,
        config_json=json.dumps(FAST),
    )
    assert result == {"FINISHED"}
    target = context.view_layer.objects.active
    assert target is not None and target != source and target.type == "MESH"
    arm_obj = target.parent
    assert arm_obj is not None and arm_obj.type == "ARMATURE"
    bones = [b.name for b in arm_obj.data.bones]
    assert len(bones) >= 2
    assert sorted(g.name for g in target.vertex_groups) == sorted(bones)
    assert target.modifiers[0].type == "ARMATURE" and target.modifiers[0].object == arm_obj
    action = arm_obj.animation_data.action
    assert action is not None
    start, end = action.frame_range
    assert round(start) == 1 and round(end) == FRAMES
    last = json.loads(context.window_manager["limber_last_report"])
    assert last["source"] == source.name and last["report"]["bones"] == len(bones)
    # Skin from Motion is on by default for an example motion.
    assert last["report"]["skin_weights"] == "solved"
    # The source is untouched: still its shape-key animation, no rig.
    assert source.parent is None and len(source.modifiers) == 0


def test_operator_max_bones_and_paper_skin(addon):
    context = bpy.context
    _shape_key_tube(context)
    # The add-on's Bones per Vertex preference reaches the core: one bone
    # each (the smooth RBF skin would blend two or more near every joint).
    context.preferences.addons[addon.__name__].preferences.max_influences = 1
    result = bpy.ops.limber.rig_from_motion(
        frame_start=1, frame_end=FRAMES, warmup_steps=100, refine_steps=100,
        max_bones=3, solve_skin=False, config_json=json.dumps({**FAST, "rigid_parts": False}),
    )
    assert result == {"FINISHED"}
    arm_obj = context.view_layer.objects.active.parent
    assert 2 <= len(arm_obj.data.bones) <= 3
    last = json.loads(context.window_manager["limber_last_report"])["report"]
    assert last["skin_weights"] == "rbf" and last["bones"] == len(arm_obj.data.bones)
    target = context.view_layer.objects.active
    assert {len(v.groups) for v in target.data.vertices} == {1}


def test_operator_refuses_a_single_frame(addon):
    _shape_key_tube(bpy.context)
    with pytest.raises(RuntimeError, match="at least 2"):
        bpy.ops.limber.rig_from_motion(frame_start=3, frame_end=3)


def test_operator_refuses_more_frames_than_the_preferences_allow(addon):
    _shape_key_tube(bpy.context)
    bpy.context.preferences.addons[addon.__name__].preferences.max_frames = FRAMES - 1
    with pytest.raises(RuntimeError, match="more than Max Frames"):
        bpy.ops.limber.rig_from_motion(frame_start=1, frame_end=FRAMES)


def test_rest_shape_is_the_basis_and_the_scene_is_restored(addon):
    """Asked for the rest at a frame where the shape key is fully on, the
    operator's reader still gives the basis, and leaves the object's
    shape-key display and the current frame as they were."""
    from bl_ext.user_default.limber.operators.rig_from_motion import read_rest_mesh

    context = bpy.context
    source = _shape_key_tube(context)
    positions, _ = tube()
    context.scene.frame_set(5)
    source.active_shape_key_index = 1
    rest = read_rest_mesh(source, context, FRAMES)
    np.testing.assert_allclose(rest["positions"], positions, atol=1e-5)
    assert context.scene.frame_current == 5
    assert source.active_shape_key_index == 1 and not source.show_only_shape_key
    # At frame FRAMES the evaluated mesh is bent: the reader really ignored it.
    context.scene.frame_set(FRAMES)
    evaluated = source.evaluated_get(context.evaluated_depsgraph_get())
    bent = np.array([v.co[:] for v in evaluated.to_mesh().vertices])
    evaluated.to_mesh_clear()
    assert np.abs(bent - positions).max() > 0.1


def test_binding_turns_the_given_up_onto_the_fit_and_refuses_bad_ups(motion):
    positions, triangles, frames = motion
    kwargs = dict(positions=positions, triangles=triangles, frames=frames, config=FAST)
    _, report = limber_core.rig_from_motion(**kwargs)
    np.testing.assert_allclose(report["up"], [0, 0, 1], atol=1e-6)
    # The tube stands along object z; told that world up is object -y (an
    # object turned a quarter about x), the fit takes -y as up.
    _, report = limber_core.rig_from_motion(**kwargs, up=np.array([0, -1, 0], np.float32))
    np.testing.assert_allclose(report["up"], [0, -1, 0], atol=1e-6)
    assert report["mirror_axis"] in ("x", "z")
    for bad in (np.zeros(3, np.float32), np.array([np.nan, 0, 1], np.float32), np.ones(2, np.float32)):
        with pytest.raises(limber_core.InputError):
            limber_core.rig_from_motion(**kwargs, up=bad)


def test_object_up_is_world_z_in_object_space(addon):
    from bl_ext.user_default.limber.operators.rig_from_motion import object_up

    obj = _shape_key_tube(bpy.context)
    np.testing.assert_allclose(object_up(obj), [0, 0, 1], atol=1e-6)
    # Turned a quarter about x, object +y points along world +Z, so world up
    # is object +y; a non-uniform scale does not tilt the direction.
    obj.rotation_euler = (np.pi / 2, 0.0, 0.0)
    obj.scale = (1.0, 3.0, 0.5)
    bpy.context.view_layer.update()
    np.testing.assert_allclose(object_up(obj), [0, 1, 0], atol=1e-6)
    # Turned the other way, world up is object -y.
    obj.rotation_euler = (-np.pi / 2, 0.0, 0.0)
    bpy.context.view_layer.update()
    np.testing.assert_allclose(object_up(obj), [0, -1, 0], atol=1e-6)
    obj.scale = (0.0, 1.0, 1.0)
    bpy.context.view_layer.update()
    assert object_up(obj) is None


def _push_to_muted_track(holder, name, frame=1):
    """Moves `holder`'s active action into a new muted NLA track `name`."""
    data = holder.animation_data
    track = data.nla_tracks.new()
    track.name = name
    track.strips.new(name, frame, data.action)
    track.mute = True
    return track


def test_motion_only_in_muted_nla_tracks_is_named(addon):
    # Issue 17 item 6: a clip kept in muted NLA tracks (as Blender's glTF
    # importer leaves clips) does not play; the operator names the tracks.
    rfm = addon.operators.rig_from_motion
    source = _shape_key_tube(bpy.context)
    assert rfm.muted_motion_tracks(source) == [] and rfm.muted_motion_warning(source) is None
    keys = source.data.shape_keys
    _push_to_muted_track(keys, "Bend")
    keys.animation_data.action = None
    assert rfm.muted_motion_tracks(source) == [("tube shape keys", ["Bend"])]
    message = rfm.muted_motion_warning(source)
    assert "only by muted NLA tracks" in message and "'Bend'" in message, message
    # The operator still runs (a still mesh: the issue's "3 bones, RMSE
    # 0.00 %") and its report carries the warning.
    result = bpy.ops.limber.rig_from_motion(
        frame_start=1, frame_end=FRAMES, warmup_steps=100, refine_steps=100,
        config_json=json.dumps(FAST),
    )
    assert result == {"FINISHED"}
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert message in last["report"]["warnings"], last["report"]["warnings"]
    keys.animation_data.nla_tracks["Bend"].mute = False
    assert rfm.muted_motion_warning(source) is None


def test_operator_warns_about_muted_nla_tracks(addon):
    # The active action plays; a second clip sits in a muted track: the rig
    # is learnt and the report's warnings name the muted track.
    source = _shape_key_tube(bpy.context)
    keys = source.data.shape_keys
    action = keys.animation_data.action
    track = keys.animation_data.nla_tracks.new()
    track.name = "Other Clip"
    track.strips.new("Other Clip", 1, action)
    track.mute = True
    result = bpy.ops.limber.rig_from_motion(
        frame_start=1, frame_end=FRAMES, warmup_steps=100, refine_steps=100,
        config_json=json.dumps(FAST),
    )
    assert result == {"FINISHED"}
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert last["source"] == source.name
    warnings = last["report"]["warnings"]
    assert any("'Other Clip'" in w and "muted" in w for w in warnings), warnings
