"""Motion transfer through the binding and the Blender operator.

The target is animate-from-video's tube (two bones along +Z, smooth vertex
groups, made in bpy by ``test_animate_operator._scene``); the video shows
another tube, 15 % taller, bending at its own middle in front of the same
orthographic side camera (masks rasterised in numpy, frames the flat
colour where the mask is). A few optimisation steps only (the quality of
the transfer is measured in the core, ``transfer_quality``): checked here
are what crosses the boundary and what the operator writes. The binding's
payload keeps the bone names and hierarchy, moves heads to the adapted rest
and tails along their bones; bad input is refused before any work. The
operator writes a copy (armature of the same bones at the adapted rest,
the meshes re-bound with their vertex groups, a ``Limber Offsets`` shape
key at 1 over a Basis, one action key per frame) that replays the core's
animated mesh, also after a save and reload; the source stays as it was,
and a refused run changes nothing in the scene.
"""

import json
import math

import bpy
import numpy as np
import pytest

import limber_core

from test_animate_operator import COLOUR, FRAMES, _evaluated, _scene, _write_frames, armature_dict
from test_animate_operator import weights_of
from test_rig_operator import bend, tube
from test_rig_video import RES, masks_of, side_camera

QUICK = {"iterations": 4, "stage1_iterations": 2, "gaussians": 400}
# How much taller the filmed tube is than the target.
STRETCH = 1.15


def make_transfer_video(rings=13, segments=12):
    """The target tube's positions and triangles, and the frames f32[F,RES,
    RES,3] and masks of a taller tube bending at its middle."""
    positions, triangles = tube(rings=rings, segments=segments)
    source = positions * np.float32(STRETCH)
    truth = np.stack(
        [bend(source, math.radians(50) * f / (FRAMES - 1), pivot_z=STRETCH) for f in range(FRAMES)]
    ).astype(np.float32)
    masks = masks_of(truth, triangles)
    frames = np.zeros((FRAMES, RES, RES, 3), dtype=np.float32)
    frames[:] = np.array(COLOUR, dtype=np.float32)
    frames *= masks[..., None]
    return positions, triangles, frames, masks


@pytest.fixture(scope="module")
def video():
    return make_transfer_video()


def _call(video, **over):
    positions, triangles, frames, masks = video
    kwargs = dict(
        positions=positions, triangles=triangles,
        colors=np.tile(np.array(COLOUR, dtype=np.float32), (len(positions), 1)),
        armature=armature_dict(), weights=weights_of(positions), frames=frames, masks=masks,
        camera=side_camera(), config=QUICK, name="tube",
    )
    kwargs.update(over)
    return limber_core.transfer_motion(**kwargs)


def test_binding_transfers_the_motion_and_adapts_the_rig(video):
    positions = video[0]
    payload, report, animated = _call(video)
    core = report["report"]
    v = len(positions)
    assert core["frames"] == FRAMES and core["bones"] == 2 and core["vertices"] == v
    assert core["iterations"] == 4 and core["stage1_iterations"] == 2
    assert report["masks"] == "masks" and report["camera_estimate"] is None
    assert report["fps"] == 12.0
    assert animated.shape == (FRAMES, v, 3) and animated.dtype == np.float32
    assert np.isfinite(animated).all()
    scale = payload["global_scale"]
    # The filmed tube is 15 % larger: the adapted target grows (measured:
    # 1.21 after these few steps, from 1.24 by the masks' areas).
    assert 1.0 < scale < 1.5, scale
    assert payload["rest_vertices"].shape == (v, 3) and payload["offsets"].shape == (v, 3)
    assert payload["rest_vertices"].dtype == np.float32
    assert [b["bone"] for b in payload["bone_lengths"]] == ["lower", "upper"]
    ratio = payload["length_ratio"]
    assert ratio.shape == (2,) and np.all(ratio > 0)
    (action,) = payload["actions"]
    assert action["rotation_quaternion"].shape == (FRAMES, 2, 4)
    assert action["location"].shape == (FRAMES, 2, 3) and action["fps"] == 12.0
    np.testing.assert_allclose(np.linalg.norm(action["rotation_quaternion"], axis=2), 1.0,
                               atol=1e-5)
    # Same bones and hierarchy; heads at the adapted rest; each tail moved
    # along its own (unturned) bone: the lower one by its child's ratio, the
    # upper one (no child) by the global scale; rolls unchanged.
    arm = payload["armature"]
    assert arm["bone_names"] == ["lower", "upper"] and arm["name"] == "tube_rig"
    np.testing.assert_array_equal(arm["parents"], [-1, 0])
    assert arm["deform"].tolist() == [True, True]
    np.testing.assert_allclose(arm["rolls"], [0.0, 0.0], atol=1e-6)
    heads, tails = arm["heads"], arm["tails"]
    np.testing.assert_allclose(heads[0], [0, 0, 0], atol=1e-4)
    np.testing.assert_allclose((tails - heads)[:, :2], 0.0, atol=1e-5)
    np.testing.assert_allclose(tails[:, 2] - heads[:, 2], [ratio[1], scale], rtol=1e-5)
    # The upper head sits where the adapted lower bone says.
    np.testing.assert_allclose(heads[1, 2], ratio[1] * 1.0, rtol=1e-4)
    json.dumps(report)


def test_binding_is_deterministic(video):
    _, _, first = _call(video, config={**QUICK, "iterations": 2, "stage1_iterations": 1})
    _, _, second = _call(video, config={**QUICK, "iterations": 2, "stage1_iterations": 1})
    np.testing.assert_array_equal(first, second)


def test_seed_argument_replaces_the_configs(video):
    _, report, _ = _call(video, config={**QUICK, "iterations": 1, "stage1_iterations": 0}, seed=7)
    assert report["config"]["seed"] == 7


@pytest.mark.parametrize("case", ["no_armature", "no_weights", "empty_mask", "one_frame",
                                  "bad_config", "no_masks", "unweighted"])
def test_binding_refuses_bad_input(video, case):
    positions, _, frames, masks = video
    over = {}
    needle = {
        "no_armature": "rigged target",
        "no_weights": "rigged target",
        "empty_mask": "empty",
        "one_frame": "at least two",
        "bad_config": "not a valid motion-transfer config",
        "no_masks": "give masks=",
        "unweighted": "no weight",
    }[case]
    if case == "no_armature":
        over["armature"] = None
    elif case == "no_weights":
        over["weights"] = None
    elif case == "empty_mask":
        empty = masks.copy()
        empty[2] = 0.0
        over["masks"] = empty
    elif case == "one_frame":
        over.update(frames=frames[:1], masks=masks[:1])
    elif case == "bad_config":
        over["config"] = {"iteration": 3}
    elif case == "no_masks":
        over["masks"] = None
    else:
        w = weights_of(positions)
        w[3] = 0.0
        over["weights"] = w
    with pytest.raises(limber_core.InputError, match=needle):
        _call(video, **over)
    # InputError is a ValueError: a plain `except ValueError` catches it.
    assert issubclass(limber_core.InputError, ValueError)


def test_a_job_reports_progress_and_cancels_the_fit(video):
    """The job handle the operator polls (progress bar, Esc): the stages
    show while the fit runs, and cancelling stops it at its next step."""
    import threading
    import time

    job = limber_core.Job()
    outcome = {}

    def run():
        try:
            _call(video, config={**QUICK, "iterations": 5000}, job=job)
            outcome["result"] = "finished"
        except limber_core.Cancelled:
            outcome["result"] = "cancelled"

    worker = threading.Thread(target=run)
    worker.start()
    deadline = time.monotonic() + 30
    while job.progress()[0] != "optimise" and time.monotonic() < deadline:
        time.sleep(0.005)
    stage, fraction = job.progress()
    job.cancel()
    worker.join(30)
    assert not worker.is_alive()
    assert stage == "optimise" and 0.0 <= fraction < 1.0
    assert outcome["result"] == "cancelled" and job.cancelled


def test_defaults_are_a_valid_config():
    defaults = limber_core.transfer_motion_defaults()
    assert defaults["iterations"] >= 1 and "gaussians" in defaults and "seed" in defaults


# ------------------------------------------------------------------ Blender


def _capture(monkeypatch, addon):
    """Wraps the operator's compute so the test sees the core's result."""
    module = addon.operators.transfer_motion
    seen = {}
    original = module.LIMBER_OT_transfer_motion_from_video.compute

    def compute(self, inputs, job):
        seen["result"] = original(self, inputs, job)
        seen["inputs"] = inputs
        return seen["result"]

    monkeypatch.setattr(module.LIMBER_OT_transfer_motion_from_video, "compute", compute)
    return seen


def _snapshot():
    """What a refused or finished run must not touch in the source, and
    every datablock count."""
    data = bpy.data
    return {
        "objects": sorted(o.name for o in data.objects),
        "meshes": len(data.meshes), "armatures": len(data.armatures),
        "actions": len(data.actions), "cameras": len(data.cameras),
        "collections": len(data.collections), "shape_keys": len(data.shape_keys),
    }


def _source_state(obj, arm):
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return {
        "groups": [g.name for g in obj.vertex_groups],
        "modifiers": [(m.type, m.object.name if m.object else None) for m in obj.modifiers],
        "shape_keys": obj.data.shape_keys is None,
        "animation": (obj.animation_data is None, arm.animation_data is None),
        "co": co.tobytes(),
        "bones": [(b.name, tuple(b.head_local), tuple(b.tail_local)) for b in arm.data.bones],
        "parent": obj.parent,
    }


def _run(tmp_path, **over):
    kwargs = dict(video_dir=str(tmp_path / "video"), camera="side", config_json=json.dumps(QUICK))
    kwargs.update(over)
    return bpy.ops.limber.transfer_motion_from_video(**kwargs)


def _check_copy(copy, rig, source):
    """A mesh copy bound to the new rig: parent, modifier, the source's
    groups and the offsets key at 1 over a Basis."""
    assert copy.parent == rig and copy.name != source.name
    assert [(m.type, m.object) for m in copy.modifiers] == [("ARMATURE", rig)]
    assert [g.name for g in copy.vertex_groups] == [g.name for g in source.vertex_groups]
    keys = copy.data.shape_keys
    assert keys is not None
    assert [k.name for k in keys.key_blocks] == ["Basis", "Limber Offsets"]
    assert keys.key_blocks["Limber Offsets"].value == 1.0
    assert keys.key_blocks["Limber Offsets"].relative_key == keys.key_blocks["Basis"]


def test_operator_writes_an_adapted_animated_copy(addon, video, tmp_path, monkeypatch):
    obj = _scene(video, tmp_path)
    arm = bpy.data.objects["tube_rig"]
    seen = _capture(monkeypatch, addon)
    before = _source_state(obj, arm)
    source_weights = [
        [(v.index, round(g.weight, 6)) for v in obj.data.vertices for g in v.groups
         if g.group == group.index] for group in obj.vertex_groups
    ]
    assert _run(tmp_path) == {"FINISHED"}
    target = bpy.context.view_layer.objects.active
    assert target is not None and target.name != obj.name
    # The source is as it was.
    assert _source_state(obj, arm) == before
    rig = target.parent
    assert rig is not None and rig.type == "ARMATURE" and rig != arm
    assert [b.name for b in rig.data.bones] == ["lower", "upper"]
    assert [b.parent.name if b.parent else None for b in rig.data.bones] == [None, "lower"]
    _check_copy(target, rig, obj)
    # The vertex groups keep their weights.
    got = [
        [(v.index, round(g.weight, 6)) for v in target.data.vertices for g in v.groups
         if g.group == group.index] for group in target.vertex_groups
    ]
    assert got == source_weights
    payload, report, animated = seen["result"]
    # The adapted rest: the bones' heads and tails, the mesh's rest (basis)
    # and the offsets key.
    heads = np.array([b.head_local for b in rig.data.bones])
    tails = np.array([b.tail_local for b in rig.data.bones])
    np.testing.assert_allclose(heads, payload["armature"]["heads"], atol=1e-5)
    np.testing.assert_allclose(tails, payload["armature"]["tails"], atol=1e-5)
    v = len(target.data.vertices)
    co = np.empty(v * 3, np.float32)
    target.data.vertices.foreach_get("co", co)
    np.testing.assert_allclose(co.reshape(-1, 3), payload["rest_vertices"], atol=1e-5)
    key = target.data.shape_keys.key_blocks["Limber Offsets"]
    key_co = np.empty(v * 3, np.float32)
    key.points.foreach_get("co", key_co)
    np.testing.assert_allclose(key_co.reshape(-1, 3) - co.reshape(-1, 3), payload["offsets"],
                               atol=1e-5)
    # The motion: one key per frame on every curve, from the start frame.
    action = rig.animation_data.action
    assert action is not None and rig.animation_data.action_slot is not None
    start, end = action.frame_range
    assert (round(start), round(end)) == (1, FRAMES)
    channelbag = action.layers[0].strips[0].channelbag(rig.animation_data.action_slot)
    assert len(channelbag.fcurves) > 0
    assert all(len(c.keyframe_points) == FRAMES for c in channelbag.fcurves)
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert last["report"]["report"]["frames"] == FRAMES
    assert last["created"]["meshes"] == [target.name]

    # The copy replays the core's animated mesh (offsets, then the armature).
    diagonal = float(np.linalg.norm(np.ptp(video[0], axis=0)))
    errors = [np.abs(_evaluated(target, 1 + k) - animated[k]).max() / diagonal
              for k in range(FRAMES)]
    assert max(errors) < 1e-4, errors

    # Saved and reloaded: the same data and motion.
    path = tmp_path / "transferred.blend"
    name, rig_name = target.name, rig.name
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    reloaded = bpy.data.objects[name]
    assert reloaded.parent.name == rig_name
    assert reloaded.data.shape_keys.key_blocks["Limber Offsets"].value == 1.0
    assert bpy.data.objects[rig_name].animation_data.action is not None
    for k in range(FRAMES):
        err = np.abs(_evaluated(reloaded, 1 + k) - animated[k]).max() / diagonal
        assert err < 1e-4, (k, err)


def test_operator_on_the_armature_moves_every_mesh_it_deforms(addon, video, tmp_path):
    """With the armature active, each of its meshes is copied and re-bound
    (here the tube and a ring on its top, weighted to the upper bone)."""
    obj = _scene(video, tmp_path)
    arm = bpy.data.objects["tube_rig"]
    ring_positions, ring_triangles = tube(rings=2, segments=8, radius=0.25, height=0.1)
    ring_mesh = bpy.data.meshes.new("cap")
    ring_mesh.from_pydata((ring_positions + [0, 0, 1.8]).tolist(), [], ring_triangles.tolist())
    ring = bpy.data.objects.new("cap", ring_mesh)
    bpy.context.scene.collection.objects.link(ring)
    ring.vertex_groups.new(name="upper").add(list(range(len(ring_positions))), 1.0, "REPLACE")
    ring.modifiers.new("Armature", "ARMATURE").object = arm
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = arm
    arm.select_set(True)
    before = _snapshot()
    assert _run(tmp_path) == {"FINISHED"}
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    created = last["created"]
    assert len(created["meshes"]) == 2
    copies = [bpy.data.objects[n] for n in created["meshes"]]
    rig = bpy.data.objects[created["armature_object"]]
    # Meshes in name order when the armature is active: "cap", then "tube".
    for copy, source in zip(copies, (ring, obj)):
        _check_copy(copy, rig, source)
        assert len(copy.data.vertices) == len(source.data.vertices)
    after = _snapshot()
    assert set(before["objects"]) < set(after["objects"])
    assert set(after["objects"]) - set(before["objects"]) == {*created["meshes"], rig.name}
    assert last["report"]["report"]["vertices"] == len(obj.data.vertices) + len(ring_positions)


def test_operator_estimates_the_camera_when_asked(addon, video, tmp_path):
    _scene(video, tmp_path)
    config = {**QUICK, "iterations": 2, "stage1_iterations": 1}
    assert _run(tmp_path, camera_mode="ESTIMATE", camera="",
                config_json=json.dumps(config)) == {"FINISHED"}
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert last["report"]["camera_estimate"] is not None
    cameras = [o for o in bpy.data.objects if o.type == "CAMERA" and o.get("limber_estimated")]
    assert len(cameras) == 1, [o.name for o in bpy.data.objects]


@pytest.mark.parametrize("case", ["no_armature", "empty_mask", "one_frame", "bad_config",
                                  "no_folder", "resolution"])
def test_operator_refuses_bad_input_and_changes_nothing(addon, video, tmp_path, case):
    obj = _scene(video, tmp_path)
    arm = bpy.data.objects["tube_rig"]
    kwargs = {}
    needle = {
        "no_armature": "has no armature",
        "empty_mask": "empty",
        "one_frame": "at least two",
        "bad_config": "not a valid motion-transfer config",
        "no_folder": "does not exist",
        "resolution": "set the render resolution",
    }[case]
    if case == "no_armature":
        obj.modifiers.clear()
    elif case == "empty_mask":
        masks = video[3].copy()
        masks[1] = 0.0
        _write_frames(tmp_path / "blank", video[2], masks)
        kwargs["video_dir"] = str(tmp_path / "blank")
    elif case == "one_frame":
        kwargs.update(use_all_frames=False, frame_first=2, frame_last=2)
    elif case == "bad_config":
        kwargs["config_json"] = json.dumps({"iteration": 3})
    elif case == "no_folder":
        kwargs["video_dir"] = str(tmp_path / "nowhere")
    else:
        bpy.context.scene.render.resolution_x = RES * 2
    before, state = _snapshot(), _source_state(obj, arm)
    with pytest.raises(RuntimeError, match=needle):
        _run(tmp_path, **kwargs)
    assert _snapshot() == before
    assert _source_state(obj, arm) == state
    assert bpy.context.view_layer.objects.active == obj


def test_the_tabs_settings_run_unless_the_call_overrides_them(addon, video, tmp_path):
    """Options not given to the call are the Limber tab's (its video folder,
    camera and frame range); one given wins (the config)."""
    _scene(video, tmp_path)
    settings = bpy.context.scene.limber_transfer
    settings.video_dir = str(tmp_path / "video")
    settings.camera = bpy.data.objects["side"]
    settings.use_all_frames = False
    settings.frame_first, settings.frame_last = 1, 3
    settings.config_json = json.dumps({**QUICK, "iterations": 50})
    result = bpy.ops.limber.transfer_motion_from_video(
        config_json=json.dumps({**QUICK, "iterations": 3})
    )
    assert result == {"FINISHED"}
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert last["report"]["report"]["frames"] == 3
    assert last["report"]["report"]["iterations"] == 3


def test_panel_draws_the_options_each_choice_needs(addon):
    from test_panel_options import _draw

    panel = bpy.types.LIMBER_PT_transfer
    assert panel.bl_parent_id == "LIMBER_PT_main" and panel.bl_category == "Limber"
    assert panel.bl_label == "Motion Transfer"
    settings = bpy.context.scene.limber_transfer
    common = {"video_source", "masks", "camera_mode", "use_all_frames", "seed", "config_json"}
    cases = [
        ({"video_source": "FOLDER"}, {"video_dir"}, {"video_image"}),
        ({"video_source": "IMAGE"}, {"video_image"}, {"video_dir"}),
        ({"masks": "FOLDER"}, {"masks_dir"}, {"key_color"}),
        ({"masks": "KEY"}, {"key_color"}, {"masks_dir"}),
        ({"camera_mode": "OBJECT"}, {"camera"}, set()),
        ({"camera_mode": "ESTIMATE"}, set(), {"camera"}),
        ({"use_all_frames": False}, {"frame_first", "frame_last"}, set()),
        ({"use_all_frames": True}, set(), {"frame_first", "frame_last"}),
    ]
    for values, shown, hidden in cases:
        for key, value in values.items():
            setattr(settings, key, value)
        log = _draw(panel)
        props = {name for kind, name in log if kind == "prop"}
        assert common | shown <= props, (values, props)
        assert not props & hidden, (values, props & hidden)
        assert ("operator", "limber.transfer_motion_from_video") in log


def test_the_reloaded_blend_and_the_command_lines_glb_move_alike(addon, video, tmp_path):
    """Issue 15: the operator's output, saved to a .blend and reloaded,
    moves like `limber transfer`'s .glb of the same input.

    One rigged tube (``_scene``: two bones, smooth vertex groups, the video
    folder, the side camera) is the scene object the operator moves and,
    written with the core's glTF writer from the same arrays (positions,
    triangles, colours, weights and the bones' own rest frames, Blender's
    ``matrix_local``), the TARGET.gltf the CLI reads; both runs take the
    same frames, camera (``camera_json``), config and seed. The .blend is
    saved and reloaded; the reloaded copy's evaluated mesh at each frame
    (world space) is compared vertex by vertex with the CLI's .glb imported
    by Blender's importer and posed at the same frame (the importer keeps
    the file's vertex order, the target's: checked on the rest).

    Tolerance: 1% of the tube's diagonal for the posed meshes, as the
    animate cross-check. The fit is deterministic for equal inputs, but the
    two inputs are equal only to float rounding (joint rest from a
    quaternion and an inverse bind against Blender's bone matrices), and a
    few Adam steps are nearly the gradient's sign, so a component near zero
    lets rounding pick the direction: through the binding, one ulp on the
    positions or 4e-8 on a bone rotation moves this fit by 0.17-0.75% of
    the diagonal for each of seeds 0-7. Measured here: seeds 0-4, 6, 7
    agree to 4e-5 of the diagonal, seed 5 to 0.64% (its adapted rest to
    1e-5, the others' to 2e-7): the adapted rest (global scale, bone
    lengths) is held to 1e-4. Reading the .glb a frame late fails the
    check (measured: 1.4-5.6% of the diagonal on frames 1-5).

    The target is written by the core rather than by Blender's glTF
    exporter on purpose: the exporter's joints come back with world-aligned
    rest frames (Blender's bones have +Y along the bone), and the fit is not
    invariant to a joint's local frame (its rotations are stepped per local
    component), so that pair of runs differs by up to 1.2% of the diagonal
    at seed 5 (binding: 1.4% for identity frames against Blender's) -- a
    different input, not rounding."""
    import subprocess

    from test_animate_cli import HANG_GUARD_S, LIMBER

    if not LIMBER.exists():
        pytest.fail(f"{LIMBER} is missing: build it with `make cli`")
    seed = 3
    config = {**QUICK, "seed": seed}
    obj = _scene(video, tmp_path)
    arm = bpy.data.objects["tube_rig"]
    rest = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", rest)
    rest = rest.reshape(-1, 3)
    diagonal = float(np.linalg.norm(np.ptp(rest, axis=0)))

    # The CLI's input: the same mesh, weights, colours and bone frames.
    bones = list(arm.data.bones)
    names = [b.name for b in bones]
    parents = [names.index(b.parent.name) if b.parent else -1 for b in bones]
    bone_world = [b.matrix_local for b in bones]
    local = [w if p < 0 else bone_world[p].inverted() @ w for w, p in zip(bone_world, parents)]
    weights = weights_of(rest)
    target = tmp_path / "tube.gltf"
    limber_core.write_gltf(str(target), {
        "meshes": [{
            "name": "tube", "positions": rest, "triangles": video[1].astype(np.uint32),
            "colors": np.tile(np.array([*COLOUR, 1.0], np.float32), (len(rest), 1)),
            "skin": {
                "skeleton": 0, "joints": np.tile(np.array([0, 1, 0, 0], np.uint32), (len(rest), 1)),
                "weights": np.concatenate([weights, np.zeros_like(weights)], axis=1),
            },
        }],
        "skeletons": [{
            "name": "tube_rig", "joint_names": names, "parents": np.array(parents, np.int32),
            "rest_translation": np.array([m.to_translation() for m in local], np.float32),
            "rest_rotation": np.array([m.to_quaternion() for m in local], np.float32),
            "rest_scale": np.ones((len(bones), 3), np.float32),
            "bind_from_world": np.array([w.inverted() for w in bone_world], np.float32),
        }],
    })
    camera = addon.operators.rig_from_motion.camera_json(bpy.data.objects["side"],
                                                         bpy.context.scene)
    (tmp_path / "camera.json").write_text(json.dumps(camera))
    (tmp_path / "config.json").write_text(json.dumps(config))

    assert _run(tmp_path, seed=seed, config_json=json.dumps(config)) == {"FINISHED"}
    copy = bpy.context.view_layer.objects.active
    name = copy.name
    path = tmp_path / "transferred.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))

    out_glb = tmp_path / "transferred.glb"
    run = subprocess.run(
        [str(LIMBER), "transfer", str(target), "--video", str(tmp_path / "video"), "--camera",
         str(tmp_path / "camera.json"), "--config", str(tmp_path / "config.json"), "--seed",
         str(seed), "-o", str(out_glb)],
        capture_output=True, text=True, timeout=HANG_GUARD_S,
    )
    assert run.returncode == 0, run.stderr

    bpy.ops.wm.open_mainfile(filepath=str(path))
    reloaded = bpy.data.objects[name]
    assert reloaded.data.shape_keys.key_blocks["Limber Offsets"].value == 1.0
    world = np.array(reloaded.matrix_world)
    mine = [_evaluated(reloaded, 1 + k) @ world[:3, :3].T + world[:3, 3] for k in range(FRAMES)]

    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=str(out_glb))
    imported = [o for o in bpy.data.objects if o not in before]
    # (The importer also makes an icosphere: its bone display shape.)
    mesh = next(o for o in imported
                if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers))
    rig = next(o for o in imported if o.type == "ARMATURE")
    # The importer keeps the file's vertex order (the target's, Blender's):
    # its rest is the file's.
    (written,) = limber_core.read_gltf(str(out_glb))["meshes"]
    basis = np.empty(len(mesh.data.vertices) * 3, np.float32)
    mesh.data.vertices.foreach_get("co", basis)
    np.testing.assert_allclose(basis.reshape(-1, 3), written["positions"], atol=1e-5)
    adapted = np.empty(len(reloaded.data.vertices) * 3, np.float32)
    reloaded.data.vertices.foreach_get("co", adapted)
    assert np.abs(basis - adapted).max() < 1e-4 * diagonal
    start = round(rig.animation_data.action.frame_range[0])
    gaps = []
    for k in range(FRAMES):
        theirs = _evaluated(mesh, start + k)
        world = np.array(mesh.matrix_world)
        theirs = theirs @ world[:3, :3].T + world[:3, 3]
        assert theirs.shape == mine[k].shape
        gaps.append(float(np.linalg.norm(theirs - mine[k], axis=1).max()) / diagonal)
    assert max(gaps) < 0.01, gaps
