"""Rig From Motion learns from every clip by default (issue 17 item 6): as
``limber rig`` takes each glTF clip as one example motion, the Example
source plays each action that animates the selection alone (the active one
and those in NLA tracks, muted or not) over its own range, within the CLI's
frame budget, and the result has one action per clip named after it. The
scene's actions, NLA mute states and frame are as they were afterwards.
``clips='TIMELINE'`` keeps the old behaviour: what the timeline plays."""

import json
import pathlib

import bpy
import numpy as np
import pytest

FIXTURES = pathlib.Path(__file__).resolve().parent / "fixtures"
# Quick settings (as tests/test_rig_selection.py's QUICK): a short, rough fit.
QUICK = {
    "voxel_resolution": 64,
    "smoothing_sigma": 1.5,
    "refine_steps": 20,
    "skin_solve_rounds": 1,
    "skin_round_steps": 20,
    "batch_vertices": 256,
}
ROBOT_CLIPS = [
    "Dance", "Death", "Idle", "Jump", "No", "Punch", "Running", "Sitting", "Standing",
    "ThumbsUp", "Walking", "WalkJump", "Wave", "Yes",
]


class _Stop(RuntimeError):
    pass


def _patch_compute(monkeypatch, stop):
    """Records the operator's core inputs; `stop`: raise instead of fitting."""
    cls = bpy.types.LIMBER_OT_rig_from_motion
    calls, original = [], cls.compute

    def wrapped(self, inputs, job):
        calls.append(inputs)
        if stop:
            raise _Stop("inputs seen")
        return original(self, inputs, job)

    monkeypatch.setattr(cls, "compute", wrapped)
    return calls


@pytest.fixture
def small_budget(addon):
    """Max Frames 28: two frames of each of the robot's 14 clips."""
    from bl_ext.user_default.limber import preferences

    prefs = preferences.preferences(bpy.context)
    saved = prefs.max_frames
    prefs.max_frames = 28
    yield prefs
    prefs.max_frames = saved


def _import(name):
    bpy.ops.import_scene.gltf(filepath=str(FIXTURES / name))


def _select_all_meshes(active):
    context = bpy.context
    for obj in context.view_layer.objects:
        obj.select_set(obj.type == "MESH")
    context.view_layer.objects.active = active


def _state():
    """Every action, every animation data's active action and slot, NLA
    use, track mute and solo flags, and the frame."""
    holders = []
    for obj in bpy.data.objects:
        for holder in (obj, getattr(obj.data, "shape_keys", None)):
            data = getattr(holder, "animation_data", None) if holder is not None else None
            if data is None:
                continue
            holders.append((
                holder.name,
                data.action and data.action.name,
                data.action_slot and data.action_slot.identifier,
                data.use_nla,
                [(t.name, t.mute, t.is_solo) for t in data.nla_tracks],
            ))
    scene = bpy.context.scene
    return sorted(a.name for a in bpy.data.actions), holders, (scene.frame_current, scene.frame_subframe)


def _run(**extra):
    return bpy.ops.limber.rig_from_motion(
        warmup_steps=5, refine_steps=20, config_json=json.dumps(QUICK), **extra,
    )


def _pose(arm, keys):
    """Every pose bone's transform and every shape key's value, as stored."""
    bones = [
        (b, tuple(b.location), tuple(b.rotation_quaternion), tuple(b.rotation_euler), tuple(b.scale))
        for b in arm.pose.bones
    ]
    return bones, [(k, k.value) for k in keys.key_blocks]


def _play_alone(arm, keys, action, pose):
    """`action` alone on the robot as it was (`pose`, from `_pose`: what a
    channel the action does not key stands at), the NLA tracks muted."""
    bones, values = pose
    for bone, location, quaternion, euler, scale in bones:
        bone.location, bone.rotation_quaternion = location, quaternion
        bone.rotation_euler, bone.scale = euler, scale
    for block, value in values:
        block.value = value
    for data in (arm.animation_data, keys.animation_data):
        for track in data.nla_tracks:
            track.mute = True
    arm.animation_data.action = action
    arm.animation_data.action_slot = action.slots["OBRobotArmature"]
    keys.animation_data.action = action
    keys.animation_data.action_slot = action.slots["KEHead"]


def test_allot_is_the_cli_budget(addon):
    from bl_ext.user_default.limber import motion_clips

    # rustlib/core/src/pipeline/rig_from_motion/gltf_io.rs's allot test.
    assert motion_clips.allot([81, 24, 11]) == [60, 24, 11]
    many = motion_clips.allot([81, 24, 81, 18, 41, 21, 24, 11, 11, 39, 24, 21, 45, 41])
    assert sum(many) <= 120 and all(n >= 8 for n in many), many
    assert motion_clips.allot([5, 5, 1], total=3) == [2, 2, 1]
    assert motion_clips.clip_frames({"frame_start": 0.0, "frame_end": 23.0}, 3) == [0.0, 11.5, 23.0]


def test_every_clip_of_the_robot_is_one_motion_played_alone(small_budget, monkeypatch):
    context = bpy.context
    _import("RobotExpressive.glb")
    arm = bpy.data.objects["RobotArmature"]
    head = bpy.data.objects["Head"]
    _select_all_meshes(bpy.data.objects["Torso"])
    context.scene.frame_set(5)
    before = _state()
    pose = _pose(arm, head.data.shape_keys)
    calls = _patch_compute(monkeypatch, stop=True)

    with pytest.raises(RuntimeError, match="inputs seen"):
        _run()

    assert _state() == before
    assert _pose(arm, head.data.shape_keys) == pose
    (inputs,) = calls
    frames = inputs["frames"]
    assert frames.shape[0] == 28  # 2 frames of each of 14 clips
    # Each clip played alone: clip k's frames are its action's first and
    # last frames with that action alone on the armature and the head's keys.
    from bl_ext.user_default.limber import scene_read
    from bl_ext.user_default.limber.operators import rig_from_motion as rfm

    objects = rfm.rig_selection(context)
    keys = head.data.shape_keys
    blocks = frames.reshape(14, 2, -1, 3)
    for k in (0, 11, 13):  # Dance (the active one), Walking and Yes (muted tracks)
        action = bpy.data.actions[ROBOT_CLIPS[k]]
        _play_alone(arm, keys, action, pose)
        samples = scene_read.sample_meshes_at(objects, action.frame_range, context)
        want = np.concatenate(
            [scene_read.to_world(s["positions"], s["world_from_object"]) for s in samples], axis=1
        )
        np.testing.assert_allclose(blocks[k], want, atol=1e-5, err_msg=ROBOT_CLIPS[k])
    assert not np.allclose(blocks[11], blocks[12], atol=1e-3)


def test_the_default_rig_gets_one_action_per_clip(small_budget, capfd):
    context = bpy.context
    _import("RobotExpressive.glb")
    _select_all_meshes(bpy.data.objects["Torso"])
    context.scene.frame_set(3)
    before = _state()
    ranges = {name: tuple(bpy.data.actions[name].frame_range) for name in ROBOT_CLIPS}

    assert _run() == {"FINISHED"}

    output = capfd.readouterr()
    text = output.out + output.err
    last = json.loads(context.window_manager["limber_last_report"])
    report = last["report"]
    # One motion per clip, named after its action, in the file's order.
    assert [c["name"] for c in report["clips"]] == ROBOT_CLIPS
    assert [c["actions"] for c in report["clips"]] == [[n] for n in ROBOT_CLIPS]
    assert all(c["frames"] == 2 for c in report["clips"]) and report["frames"] == 28
    summary = next(line for line in text.splitlines() if "Limber rigged" in line)
    assert "clips: " in summary and all(f"'{n}' (2 frames)" in summary for n in ROBOT_CLIPS), summary
    # One action per clip on the new armature: the first active, the
    # others stashed in muted NLA tracks, each over its source's range.
    arm_obj = bpy.data.objects[last["created"]["armature_object"]]
    data = arm_obj.animation_data
    assert data.action.name == "Dance_limber"
    stashed = [strip.action.name for track in data.nla_tracks for strip in track.strips]
    assert sorted(stashed) == sorted(f"{n}_limber" for n in ROBOT_CLIPS[1:])
    assert all(track.mute for track in data.nla_tracks)
    for name in ROBOT_CLIPS:
        got = tuple(bpy.data.actions[f"{name}_limber"].frame_range)
        assert got == pytest.approx(ranges[name], abs=1e-4), name
    # The source scene as it was (the new result aside).
    after = _state()
    new = {f"{n}_limber" for n in ROBOT_CLIPS}
    assert [a for a in after[0] if a not in new] == before[0]
    assert [h for h in after[1] if h[0] != arm_obj.name] == before[1]
    assert after[2] == before[2]


def test_timeline_rigs_the_one_clip_playing(small_budget):
    context = bpy.context
    _import("RobotExpressive.glb")
    _select_all_meshes(bpy.data.objects["Torso"])
    before = _state()

    assert _run(clips="TIMELINE", frame_start=0, frame_end=5) == {"FINISHED"}

    last = json.loads(context.window_manager["limber_last_report"])
    assert "clips" not in last["report"] and last["report"]["frames"] == 6
    assert any("muted NLA tracks are not sampled" in w for w in last["report"]["warnings"])
    arm_obj = bpy.data.objects[last["created"]["armature_object"]]
    data = arm_obj.animation_data
    assert data.action is not None and len(data.nla_tracks) == 0
    after = _state()
    assert [h for h in after[1] if h[0] != arm_obj.name] == before[1] and after[2] == before[2]


def test_a_frame_range_given_to_the_call_means_the_timeline(small_budget, monkeypatch):
    _import("RobotExpressive.glb")
    _select_all_meshes(bpy.data.objects["Torso"])
    calls = _patch_compute(monkeypatch, stop=True)
    with pytest.raises(RuntimeError, match="inputs seen"):
        _run(frame_start=0, frame_end=3)
    assert calls[-1]["frames"].shape[0] == 4
    with pytest.raises(RuntimeError, match="inputs seen"):
        _run(frame_start=0, frame_end=3, clips="ALL")
    assert calls[-1]["frames"].shape[0] == 28


def test_the_scene_is_restored_when_sampling_fails(small_budget, monkeypatch):
    from bl_ext.user_default.limber import scene_read

    _import("RobotExpressive.glb")
    _select_all_meshes(bpy.data.objects["Torso"])
    bpy.context.scene.frame_set(7)
    before = _state()
    original, count = scene_read.sample_meshes_at, [0]

    def failing(*args, **kwargs):
        count[0] += 1
        if count[0] == 4:
            raise scene_read.SceneDataError("sampling broke")
        return original(*args, **kwargs)

    monkeypatch.setattr(scene_read, "sample_meshes_at", failing)
    with pytest.raises(RuntimeError, match="sampling broke"):
        _run()
    assert count[0] == 4
    assert _state() == before


def test_cesium_mans_per_joint_actions_are_one_walk(addon, monkeypatch):
    """CesiumMan's walk is 19 unnamed per-joint glTF animations (COLLADA2GLTF),
    which Blender's importer makes 19 actions ``Anim_0`` .. ``Anim_18`` in
    muted tracks; ``limber rig`` reads them as one clip "Animation". So does
    the operator: the 19 actions on disjoint channels play together, one
    motion, one output action."""
    context = bpy.context
    _import("CesiumMan.glb")
    arm = bpy.data.objects["Armature"]
    man = bpy.data.objects["Cesium_Man"]
    _select_all_meshes(man)
    before = _state()
    calls = _patch_compute(monkeypatch, stop=False)

    assert _run() == {"FINISHED"}

    last = json.loads(context.window_manager["limber_last_report"])
    arm_obj = bpy.data.objects[last["created"]["armature_object"]]
    after = _state()
    assert [h for h in after[1] if h[0] != arm_obj.name] == before[1] and after[2] == before[2]
    (clip,) = last["report"]["clips"]
    assert clip["name"] == "Animation" and clip["frames"] == 49
    assert sorted(clip["actions"]) == sorted(f"Anim_{i}" for i in range(19))
    assert arm_obj.animation_data.action.name == "Animation_limber"
    assert len(arm_obj.animation_data.nla_tracks) == 0
    # The frames are the whole walk: every track playing (the timeline with
    # all of them unmuted and no active action plays the same).
    from bl_ext.user_default.limber import scene_read

    data = arm.animation_data
    data.action = None
    for track in data.nla_tracks:
        track.mute = False
    frames = calls[0]["frames"]
    want = scene_read.sample_meshes_at([man], [1.0, 25.0, 49.0])[0]["positions"]
    np.testing.assert_allclose(frames[[0, 24, 48]], want, atol=1e-5)
    extent = float(np.ptp(frames[:, :, :], axis=0).max())
    assert extent > 0.1, extent
