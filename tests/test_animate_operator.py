"""Animate from video through the binding and the Blender operator.

A tube rigged with two bones (an armature and smooth vertex groups, made
here in bpy) bends at its middle in front of an orthographic side camera;
its masks are rasterised in numpy (``test_rig_video.masks_of``) and its
frames are the tube's flat colour where the mask is. The binding and
``bpy.ops.limber.animate_from_video`` animate the still tube back from those
frames. Checked: the fit follows the bend (silhouette IoU, the upper bone
turns), the operator writes a copy (armature copy with the action, vertex
groups, per-frame correction shape keys keyed one-hot) and leaves the
source as it was, the copy replays the core's animated mesh frame by
frame, also after a save and reload of the .blend; bad input is refused
before any work; an estimated camera becomes a camera object.
"""

import json
import math

import bpy
import numpy as np
import pytest

import limber_core

from test_rig_operator import bend, tube
from test_rig_video import ORTHO_SCALE, RES, masks_of, side_camera

FRAMES = 6
COLOUR = (0.6, 0.35, 0.2)
QUICK = {"epochs": 200, "anchors": 256, "guidance_samples": 256, "correction_hidden": [8],
         "correction": "always"}


def weights_of(positions):
    """f32[V,2]: lower and upper bone weights, blending over z in 0.8..1.2."""
    t = np.clip((positions[:, 2] - 0.8) / 0.4, 0.0, 1.0)
    upper = t * t * (3.0 - 2.0 * t)
    return np.stack([1.0 - upper, upper], axis=1).astype(np.float32)


def armature_dict():
    """The two bones along +Z as the binding takes them: Blender's rest
    frame of a bone pointing up (+Y of the bone along world +Z, roll 0)."""
    frame = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float32)
    rest = np.zeros((2, 4, 4), dtype=np.float32)
    for b, z in enumerate((0.0, 1.0)):
        rest[b, :3, :3] = frame
        rest[b, :3, 3] = (0.0, 0.0, z)
        rest[b, 3, 3] = 1.0
    return {"bone_names": ["lower", "upper"], "parents": np.array([-1, 0], dtype=np.int32),
            "armature_from_bone_rest": rest, "bone_lengths": np.ones(2, dtype=np.float32)}


def make_video(rings=13, segments=12, turn_deg=0.0):
    """The tube's positions, triangles, frames f32[F,RES,RES,3] and masks;
    `turn_deg` turns the tube about its axis first."""
    positions, triangles = tube(rings=rings, segments=segments)
    c, s = math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))
    positions = (positions @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]], np.float32)).astype(np.float32)
    truth = np.stack(
        [bend(positions, math.radians(60) * f / (FRAMES - 1)) for f in range(FRAMES)]
    ).astype(np.float32)
    masks = masks_of(truth, triangles)
    frames = np.zeros((FRAMES, RES, RES, 3), dtype=np.float32)
    frames[:] = np.array(COLOUR, dtype=np.float32)
    frames *= masks[..., None]
    return positions, triangles, frames, masks


@pytest.fixture(scope="module")
def video():
    return make_video()


def _call(video, **over):
    positions, triangles, frames, masks = video
    kwargs = dict(
        positions=positions, triangles=triangles,
        colors=np.tile(np.array(COLOUR, dtype=np.float32), (len(positions), 1)),
        armature=armature_dict(), weights=weights_of(positions), frames=frames, masks=masks,
        camera=side_camera(), config=QUICK, name="tube",
    )
    kwargs.update(over)
    return limber_core.animate_from_video(**kwargs)


def _upper_bend_deg(action, frame):
    """How far the upper bone's axis (its +Y) turns from the lower's at
    `frame` of a payload action (twist about the axis, which a round tube
    of one colour cannot show, left out)."""
    w, x, y, z = action["rotation_quaternion"][frame, 1]
    # +Y turned by the quaternion: its y component is 1 - 2 (x^2 + z^2).
    cos = float(np.clip(1.0 - 2.0 * (x * x + z * z), -1.0, 1.0))
    return math.degrees(math.acos(cos))


def test_binding_animates_the_tube_from_its_video(video):
    positions, _, _, _ = video
    payload, report, animated = _call(video)
    core = report["report"]
    assert core["frames"] == FRAMES and core["bones"] == 2 and core["rig_source"] == "mesh skin"
    assert core["correction_fitted"] and report["masks"] == "masks"
    assert report["camera_estimate"] is None and report["fps"] == 12.0
    assert core["mean_iou"] > 0.95, core["iou"]
    assert animated.shape == (FRAMES, len(positions), 3) and animated.dtype == np.float32
    (action,) = payload["actions"]
    assert action["rotation_quaternion"].shape == (FRAMES, 2, 4)
    assert action["location"].shape == (FRAMES, 2, 3) and action["fps"] == 12.0
    # The bend grows to 60 degrees over the clip and the fit follows it
    # (measured: within 1 degree at every frame).
    bends = [_upper_bend_deg(action, k) for k in range(FRAMES)]
    truth = [60.0 * k / (FRAMES - 1) for k in range(FRAMES)]
    assert np.abs(np.array(bends) - truth).max() < 4.0, (bends, truth)
    arm = payload["armature"]
    assert arm["bone_names"] == ["lower", "upper"]
    np.testing.assert_allclose(arm["heads"], [[0, 0, 0], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(arm["tails"], [[0, 0, 1], [0, 0, 2]], atol=1e-6)
    np.testing.assert_allclose(arm["rolls"], [0.0, 0.0], atol=1e-6)
    keys = payload["shape_keys"]
    assert keys["deltas"].shape == (FRAMES, len(positions), 3)
    np.testing.assert_array_equal(keys["animation"]["values"], np.eye(FRAMES, dtype=np.float32))
    json.dumps(report)


def test_binding_discovers_a_rig_when_the_mesh_has_none(video):
    """No armature: rig from motion finds one in the masks, then the video
    animates it."""
    from test_rig_video import FAST

    positions, _, _, _ = video
    payload, report, animated = _call(video, armature=None, weights=None, rig_config=FAST)
    core = report["report"]
    assert core["rig_source"] == "rig_from_motion"
    assert report["rig_report"]["sources"] == ["video"]
    bones = len(payload["armature"]["bone_names"])
    assert bones >= 2 and core["bones"] == bones
    assert payload["skin"]["weights"].shape[0] == len(positions)
    assert core["mean_iou"] > 0.9, core["iou"]


def test_binding_is_deterministic(video):
    _, _, first = _call(video, config={**QUICK, "epochs": 4})
    _, _, second = _call(video, config={**QUICK, "epochs": 4})
    np.testing.assert_array_equal(first, second)


@pytest.mark.parametrize("case", ["no_masks", "both", "one_frame", "unweighted", "scaled_bone",
                                  "bad_config", "colours", "guidance_dir", "half_rig",
                                  "rig_config_with_rig"])
def test_binding_refuses_bad_input(video, case):
    positions, _, frames, masks = video
    over = {}
    if case == "no_masks":
        over["masks"] = None
    elif case == "both":
        over["segment"] = "median"
    elif case == "one_frame":
        over.update(frames=frames[:1], masks=masks[:1])
    elif case == "unweighted":
        w = weights_of(positions)
        w[3] = 0.0
        over["weights"] = w
    elif case == "scaled_bone":
        arm = armature_dict()
        arm["armature_from_bone_rest"][1, :3, :3] *= 2.0
        over["armature"] = arm
    elif case == "bad_config":
        over["config"] = {"epochs": 0}
    elif case == "colours":
        over["colors"] = np.zeros((3, 3), dtype=np.float32)
    elif case == "half_rig":
        over["weights"] = None
    elif case == "rig_config_with_rig":
        over["rig_config"] = {"refine_steps": 10}
    else:
        over["guidance_dir"] = "/nonexistent/guidance"
    with pytest.raises(limber_core.InputError):
        _call(video, **over)


# ------------------------------------------------------------------ Blender


def _write_frames(folder, frames, masks):
    """RGBA PNG frames (straight alpha) written by Blender."""
    folder.mkdir(parents=True, exist_ok=True)
    for f in range(len(frames)):
        image = bpy.data.images.new(f"frame_{f}", RES, RES, alpha=True)
        rgba = np.empty((RES, RES, 4), dtype=np.float32)
        # Straight alpha: the colour everywhere, the mask in alpha; the
        # file stores sRGB, which the reader decodes back to linear.
        srgb = np.where(np.array(COLOUR) <= 0.0031308, 12.92 * np.array(COLOUR),
                        1.055 * np.array(COLOUR) ** (1 / 2.4) - 0.055)
        rgba[..., :3] = srgb
        rgba[..., 3] = masks[f]
        image.pixels.foreach_set(rgba[::-1].reshape(-1))
        image.filepath_raw = str(folder / f"frame_{f:04d}.png")
        image.file_format = "PNG"
        image.save()
        bpy.data.images.remove(image)


def _scene(video, tmp_path):
    """The rigged tube, a side camera and the video folder in the empty
    scene the `addon` fixture gives."""
    positions, triangles, frames, masks = video
    context = bpy.context
    scene = context.scene
    scene.render.resolution_x = scene.render.resolution_y = RES
    scene.render.resolution_percentage = 100
    scene.render.fps, scene.render.fps_base = 12, 1.0
    scene.frame_start = 1
    cam_data = bpy.data.cameras.new("side")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = ORTHO_SCALE
    cam = bpy.data.objects.new("side", cam_data)
    cam.location = (5.0, 0.0, 1.0)
    cam.rotation_euler = (math.pi / 2, 0.0, math.pi / 2)
    scene.collection.objects.link(cam)
    scene.camera = cam
    arm_data = bpy.data.armatures.new("tube_rig")
    arm = bpy.data.objects.new("tube_rig", arm_data)
    scene.collection.objects.link(arm)
    context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    lower = arm_data.edit_bones.new("lower")
    lower.head, lower.tail = (0, 0, 0), (0, 0, 1)
    upper = arm_data.edit_bones.new("upper")
    upper.head, upper.tail = (0, 0, 1), (0, 0, 2)
    upper.parent = lower
    bpy.ops.object.mode_set(mode="OBJECT")
    mesh = bpy.data.meshes.new("tube")
    mesh.from_pydata(positions.tolist(), [], triangles.tolist())
    mesh.update()
    colour = mesh.color_attributes.new("Col", "FLOAT_COLOR", "POINT")
    colour.data.foreach_set("color", np.tile([*COLOUR, 1.0], len(positions)).astype(np.float32))
    obj = bpy.data.objects.new("tube", mesh)
    scene.collection.objects.link(obj)
    weights = weights_of(positions)
    for b, name in enumerate(("lower", "upper")):
        group = obj.vertex_groups.new(name=name)
        for v in np.nonzero(weights[:, b] > 0)[0]:
            group.add([int(v)], float(weights[v, b]), "REPLACE")
    modifier = obj.modifiers.new("Armature", "ARMATURE")
    modifier.object = arm
    for o in context.view_layer.objects:
        o.select_set(False)
    context.view_layer.objects.active = obj
    obj.select_set(True)
    context.view_layer.update()
    _write_frames(tmp_path / "video", frames, masks)
    return obj


def _evaluated(obj, frame):
    scene = bpy.context.scene
    scene.frame_set(frame)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
    finally:
        evaluated.to_mesh_clear()
    return co.reshape(-1, 3)


def _capture(monkeypatch, addon):
    """Wraps the operator's compute so the test sees the core's result."""
    module = addon.operators.animate_from_video
    seen = {}
    original = module.LIMBER_OT_animate_from_video.compute

    def compute(self, inputs, job):
        seen["result"] = original(self, inputs, job)
        return seen["result"]

    monkeypatch.setattr(module.LIMBER_OT_animate_from_video, "compute", compute)
    return seen


def test_operator_writes_an_animated_copy_that_replays_the_core(addon, video, tmp_path, monkeypatch):
    obj = _scene(video, tmp_path)
    seen = _capture(monkeypatch, addon)
    source_groups = [g.name for g in obj.vertex_groups]
    result = bpy.ops.limber.animate_from_video(
        video_dir=str(tmp_path / "video"), camera="side", config_json=json.dumps(QUICK),
        epochs=QUICK["epochs"],
    )
    assert result == {"FINISHED"}
    context = bpy.context
    target = context.view_layer.objects.active
    assert target is not None and target.name != obj.name
    # The source is as it was: its own armature, groups, no animation.
    assert [g.name for g in obj.vertex_groups] == source_groups
    assert obj.data.shape_keys is None and obj.animation_data is None
    assert bpy.data.objects["tube_rig"].animation_data is None
    rig = target.parent
    assert rig is not None and rig.type == "ARMATURE" and rig.name != "tube_rig"
    assert [b.name for b in rig.data.bones] == ["lower", "upper"]
    action = rig.animation_data.action
    assert action is not None and rig.animation_data.action_slot is not None
    start, end = action.frame_range
    assert (round(start), round(end)) == (1, FRAMES)
    keys = target.data.shape_keys
    assert keys is not None and len(keys.key_blocks) == FRAMES + 1  # basis + one per frame
    assert keys.animation_data is not None and keys.animation_data.action is not None
    last = json.loads(context.window_manager["limber_last_report"])
    assert last["report"]["report"]["frames"] == FRAMES

    payload, report, animated = seen["result"]
    diagonal = float(np.linalg.norm(np.ptp(video[0], axis=0)))
    for k in range(FRAMES):
        got = _evaluated(target, 1 + k)
        err = np.abs(got - animated[k]).max() / diagonal
        assert err < 1e-4, (k, err)

    # Saved and reloaded, the copy replays the same motion.
    path = tmp_path / "animated.blend"
    name = target.name
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    reloaded = bpy.data.objects[name]
    for k in range(FRAMES):
        err = np.abs(_evaluated(reloaded, 1 + k) - animated[k]).max() / diagonal
        assert err < 1e-4, (k, err)


def test_operator_rigs_an_unrigged_mesh_from_the_video_first(addon, video, tmp_path):
    obj = _scene(video, tmp_path)
    obj.modifiers.clear()
    obj.vertex_groups.clear()
    from test_rig_video import FAST

    rig = bpy.context.scene.limber_rig
    rig.warmup_steps, rig.refine_steps = 60, 60
    # The tab's Advanced Config reaches the discovery too (a thin tube needs
    # a finer voxel grid than the default to show its joint).
    rig.config_json = json.dumps({k: v for k, v in FAST.items() if "steps" not in k})
    result = bpy.ops.limber.animate_from_video(
        video_dir=str(tmp_path / "video"), camera="side", config_json=json.dumps(QUICK),
    )
    assert result == {"FINISHED"}
    target = bpy.context.view_layer.objects.active
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert last["report"]["report"]["rig_source"] == "rig_from_motion"
    assert last["report"]["rig_report"]["warmup"]["steps"] == 60
    assert target.parent is not None and target.parent.type == "ARMATURE"
    assert len(target.parent.data.bones) == last["report"]["report"]["bones"] >= 2
    assert target.parent.animation_data.action is not None


def test_operator_estimates_the_camera_when_asked(addon, video, tmp_path):
    _scene(video, tmp_path)
    result = bpy.ops.limber.animate_from_video(
        video_dir=str(tmp_path / "video"), camera_mode="ESTIMATE",
        config_json=json.dumps({**QUICK, "epochs": 3}), epochs=3,
    )
    assert result == {"FINISHED"}
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert last["report"]["camera_estimate"] is not None
    cameras = [o for o in bpy.data.objects if o.type == "CAMERA" and o.get("limber_estimated")]
    assert len(cameras) == 1, [o.name for o in bpy.data.objects]


@pytest.mark.parametrize("case", ["no_folder", "no_alpha", "range", "resolution", "bad_config",
                                  "no_guidance_folder", "trellis_without_checkpoint"])
def test_operator_refuses_bad_input_and_writes_nothing(addon, video, tmp_path, case):
    obj = _scene(video, tmp_path)
    before = sorted(o.name for o in bpy.data.objects)
    kwargs = dict(video_dir=str(tmp_path / "video"), camera="side", config_json=json.dumps(QUICK))
    needle = {
        "bad_config": "not a valid animate-from-video config",
        "no_guidance_folder": "guidance folder",
        "trellis_without_checkpoint": "no TRELLIS checkpoint folder given",
        "no_folder": "does not exist",
        "no_alpha": "no alpha",
        "range": "not in the video",
        "resolution": "set the render resolution",
    }[case]
    if case == "bad_config":
        kwargs["config_json"] = json.dumps({"epoch": 3})
    elif case == "no_guidance_folder":
        kwargs.update(guidance="FOLDER", guidance_dir=str(tmp_path / "nowhere"))
    elif case == "trellis_without_checkpoint":
        kwargs["guidance"] = "TRELLIS"
    elif case == "no_folder":
        kwargs["video_dir"] = str(tmp_path / "nowhere")
    elif case == "no_alpha":
        opaque = tmp_path / "opaque"
        _write_frames(opaque, video[2], np.ones_like(video[3]))
        kwargs["video_dir"] = str(opaque)
    elif case == "range":
        kwargs.update(use_all_frames=False, frame_first=2, frame_last=FRAMES + 3)
    else:
        bpy.context.scene.render.resolution_x = RES * 2
    with pytest.raises(RuntimeError, match=needle):
        bpy.ops.limber.animate_from_video(**kwargs)
    assert sorted(o.name for o in bpy.data.objects) == before


def test_binding_finds_the_masks_of_plain_footage_with_a_chroma_key(video):
    """Frames with no mask, the tube against a green screen: the chroma-key
    segmenter finds it and the fit is as good as with the true masks."""
    _, _, frames, masks = video
    green = np.array([0.0, 1.0, 0.0], dtype=np.float32)
    plain = np.where(masks[..., None] > 0.5, frames, green).astype(np.float32)
    _, report, _ = _call(video, frames=plain, masks=None, segment="key=00ff00")
    assert report["masks"] == "chroma-key"
    assert report["report"]["mean_iou"] > 0.95, report["report"]["iou"]


def test_panel_draws_the_options_each_choice_needs(addon):
    from test_panel_options import _draw

    panel = bpy.types.LIMBER_PT_animate
    assert panel.bl_parent_id == "LIMBER_PT_main" and panel.bl_category == "Limber"
    settings = bpy.context.scene.limber_animate
    common = {"video_source", "masks", "camera_mode", "use_all_frames", "guidance", "seed",
              "epochs", "config_json"}
    trellis = {"trellis_checkpoint", "dinov2_repo", "dinov2_weights"}
    cases = [
        ({"video_source": "FOLDER"}, {"video_dir"}, {"video_image"}),
        ({"video_source": "IMAGE"}, {"video_image"}, {"video_dir"}),
        ({"masks": "FOLDER"}, {"masks_dir"}, {"key_color"}),
        ({"masks": "KEY"}, {"key_color"}, {"masks_dir"}),
        ({"masks": "ALPHA"}, set(), {"masks_dir", "key_color"}),
        ({"camera_mode": "OBJECT"}, {"camera"}, set()),
        ({"camera_mode": "ESTIMATE"}, set(), {"camera"}),
        ({"use_all_frames": False}, {"frame_first", "frame_last"}, set()),
        ({"use_all_frames": True}, set(), {"frame_first", "frame_last"}),
        ({"guidance": "NONE"}, set(), {"guidance_dir"} | trellis),
        ({"guidance": "FOLDER"}, {"guidance_dir"}, trellis),
        ({"guidance": "TRELLIS"}, trellis, {"guidance_dir"}),
    ]
    for values, shown, hidden in cases:
        for key, value in values.items():
            setattr(settings, key, value)
        log = _draw(panel)
        props = {name for kind, name in log if kind == "prop"}
        assert common | shown <= props, (values, props)
        assert not props & hidden, (values, props & hidden)
        assert ("operator", "limber.animate_from_video") in log


def test_the_tabs_settings_run_unless_the_call_overrides_them(addon, video, tmp_path):
    """Options not given to the call are the Limber tab's (here its video
    folder, camera and frame range); one given wins (its epochs)."""
    _scene(video, tmp_path)
    settings = bpy.context.scene.limber_animate
    settings.video_dir = str(tmp_path / "video")
    settings.camera = bpy.data.objects["side"]
    settings.use_all_frames = False
    settings.frame_first, settings.frame_last = 1, 3
    settings.epochs = 500
    settings.config_json = json.dumps({**QUICK, "epochs": 500})
    result = bpy.ops.limber.animate_from_video(config_json=json.dumps({**QUICK, "epochs": 2}))
    assert result == {"FINISHED"}
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert last["report"]["report"]["frames"] == 3
    assert last["report"]["report"]["epochs"] == 2


class StraightFlow:
    """A closed-form shape flow in Python: straight-line rectified flow to
    known per-frame meshes (the bent tube's true frames), x the stacked
    vertex positions, conditioned by the frame index its image encodes."""

    name = "straight-python"

    def __init__(self, truth, triangles):
        self.truth, self.triangles = truth, triangles
        self.dim = truth[0].size
        self.images = []

    def encode_cond(self, image):
        self.images.append(image.shape)
        return len(self.images) - 1

    def velocity(self, x, t, cond):
        return ((x - self.truth[cond].reshape(-1)) / max(t, 1e-6)).astype(np.float32)

    def decode(self, x):
        return x.reshape(-1, 3).astype(np.float32), self.triangles


def test_a_python_shape_flow_reaches_eq_9(video):
    """A Python provider's shape flow is the fit's guidance: its frames are
    encoded once each, its decoded meshes enter L_shape (Eq. 9) and change
    the fit, and the correction network runs with it. (Whether guidance
    makes the fit better is measured in the core, on characters whose
    motion the video leaves ambiguous: bench/RESULTS.md; a round tube of
    one colour turns about its axis unseen by every term.)"""
    positions, triangles, _, _ = video
    truth = np.stack(
        [bend(positions, math.radians(60) * f / (FRAMES - 1)) for f in range(FRAMES)]
    ).astype(np.float32)
    flow = StraightFlow(truth, triangles)
    config = {**QUICK, "correction": "with_guidance"}
    _, report, guided = _call(video, shape_flow=flow, config=config)
    core = report["report"]
    assert core["guidance"] == "straight-python" and core["correction_fitted"]
    assert flow.images == [(RES, RES, 4)] * FRAMES
    assert core["final_losses"]["shape"] > 0.0
    _, plain, unguided = _call(video, config=config)
    assert plain["report"]["guidance"] == "none" and plain["report"]["final_losses"]["shape"] == 0.0
    assert not plain["report"]["correction_fitted"]
    assert np.abs(guided - unguided).max() > 1e-3
    with pytest.raises(limber_core.InputError, match="not both"):
        _call(video, shape_flow=flow, guidance_dir=".")


@pytest.mark.parametrize("case", ["no_dim", "raises", "wrong_shape", "bad_mesh"])
def test_shape_flow_failures_are_clear(video, case):
    positions, triangles, _, _ = video
    flow = StraightFlow(np.stack([positions] * FRAMES), triangles)
    error = limber_core.ProviderError
    if case == "no_dim":
        del flow.dim
        error = limber_core.InputError
    elif case == "raises":
        flow.velocity = lambda x, t, cond: (_ for _ in ()).throw(RuntimeError("model exploded"))
    elif case == "wrong_shape":
        flow.velocity = lambda x, t, cond: np.zeros(3, np.float32)
    else:
        flow.decode = lambda x: (x.reshape(-1, 3), np.array([[0, 1, 10**6]], np.uint32))
    with pytest.raises(error):
        _call(video, shape_flow=flow)


def test_the_operator_and_the_command_line_replay_the_same_motion(addon, tmp_path):
    """The tube exported to .glb with its rig goes through `limber animate`
    with the same frames, camera and config as the operator; the CLI's
    .glb, imported back, replays the operator's motion frame by frame (as
    point sets: the exporter may reorder vertices). The two are separate
    fits of inputs equal up to rounding (Blender's bone matrices against
    the file's joint transforms), and Adam's first steps are nearly the
    gradient's sign, so where the loss is nearly flat rounding picks the
    direction: they agree to a fraction of a percent of the diagonal
    (measured 0.4% at most), not to float precision. A writer's convention
    gone wrong (a root turned about the wrong point, a frame off by one)
    moves the tube by tenths of the diagonal; the exact checks of each
    writer are the Blender replay test above and the core's pose-channel
    and glTF tests. The tube is square and turned 20 degrees: a round one
    turns about its axis unseen, and a square one seen along a diagonal
    turns either way alike, which rounding then decides (measured: 2.8%
    apart)."""
    import subprocess

    from test_animate_cli import LIMBER, HANG_GUARD_S

    video = make_video(segments=4, turn_deg=20.0)
    obj = _scene(video, tmp_path)
    for polygon in obj.data.polygons:
        polygon.use_smooth = True  # no vertex split on export
    obj.parent = bpy.data.objects["tube_rig"]  # the exporter skins children only
    # Colour from the material (the exporter's baseColorFactor), the same
    # for both paths.
    obj.data.color_attributes.remove(obj.data.color_attributes["Col"])
    material = bpy.data.materials.new("tube")
    bpy_compat = addon.bpy_compat
    if not bpy_compat.material_uses_nodes(material):
        material.use_nodes = True
    material.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*COLOUR, 1.0)
    obj.data.materials.append(material)
    config = {**QUICK, "correction": "never"}
    result = bpy.ops.limber.animate_from_video(
        video_dir=str(tmp_path / "video"), camera="side", config_json=json.dumps(config),
    )
    assert result == {"FINISHED"}
    copy = bpy.context.view_layer.objects.active
    diagonal = float(np.linalg.norm(np.ptp(video[0], axis=0)))
    mine = [_evaluated(copy, 1 + k) @ np.array(copy.matrix_world)[:3, :3].T
            + np.array(copy.matrix_world)[:3, 3] for k in range(FRAMES)]

    for o in bpy.context.view_layer.objects:
        o.select_set(o.name in ("tube", "tube_rig"))
    source_glb = tmp_path / "tube.glb"
    bpy.ops.export_scene.gltf(filepath=str(source_glb), export_format="GLB", use_selection=True,
                              export_animations=False)
    camera = addon.operators.rig_from_motion.camera_json(bpy.data.objects["side"], bpy.context.scene)
    (tmp_path / "camera.json").write_text(json.dumps(camera))
    (tmp_path / "config.json").write_text(json.dumps(config))
    out_glb = tmp_path / "animated.glb"
    run = subprocess.run(
        [str(LIMBER), "animate", str(source_glb), "--video", str(tmp_path / "video"), "--camera",
         str(tmp_path / "camera.json"), "--config", str(tmp_path / "config.json"), "-o", str(out_glb)],
        capture_output=True, text=True, timeout=HANG_GUARD_S,
    )
    assert run.returncode == 0, run.stderr

    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=str(out_glb))
    imported = [o for o in bpy.data.objects if o not in before]
    # (The importer also makes an icosphere: its bone display shape.)
    mesh = next(o for o in imported
                if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers))
    arm = next(o for o in imported if o.type == "ARMATURE")
    start = round(arm.animation_data.action.frame_range[0])
    gaps = []
    for k in range(FRAMES):
        theirs = _evaluated(mesh, start + k)
        world = np.array(mesh.matrix_world)
        theirs = theirs @ world[:3, :3].T + world[:3, 3]
        assert len(theirs) == len(mine[k])
        # Symmetric nearest-point distance between the two vertex sets.
        d = np.linalg.norm(mine[k][:, None] - theirs[None], axis=2)
        gaps.append(max(d.min(axis=1).max(), d.min(axis=0).max()) / diagonal)
    assert max(gaps) < 0.01, gaps
