"""Rig From Motion on a selection (issue 17 item 2, the Blender half):
RobotExpressive imported by Blender's glTF importer (rigid parts parented to
bones, two skinned hands, a head with shape keys), every part selected and
rigged in one run, read in world space; a static mesh in the selection is
left out and named; a bone-parented part alone is rigged too."""

import json
import pathlib

import bpy
import numpy as np
import pytest

FIXTURE = pathlib.Path(__file__).resolve().parent / "fixtures" / "RobotExpressive.glb"
CLIP = "Walking"
START, END = 1, 8
# Quick settings (as tests/test_rig_operator.py's FAST): a short, rough fit.
QUICK = {
    "voxel_resolution": 64,
    "smoothing_sigma": 1.5,
    "warmup_steps_per_motion": 100,
    "refine_steps": 100,
    "skin_solve_rounds": 2,
    "skin_round_steps": 100,
    "batch_vertices": 256,
}


def _robot(context):
    """RobotExpressive playing `CLIP` (armature and shape keys), and its
    meshes (the parts under its armature) by name."""
    bpy.ops.import_scene.gltf(filepath=str(FIXTURE))
    arm = bpy.data.objects["RobotArmature"]
    action = bpy.data.actions[CLIP]
    arm.animation_data.action = action
    meshes = sorted((o for o in arm.children if o.type == "MESH"), key=lambda o: o.name)
    for obj in meshes:
        keys = obj.data.shape_keys
        if keys is not None and keys.animation_data is not None:
            keys.animation_data.action = action
    context.scene.frame_set(START)
    return arm, meshes


def _static_box(context, name, offset):
    size = 0.3
    corners = [(x, y, z) for x in (-size, size) for y in (-size, size) for z in (0.0, 2 * size)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(corners, [], faces)
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = offset
    context.scene.collection.objects.link(obj)
    return obj


def _select(context, active, others=()):
    for obj in context.view_layer.objects:
        obj.select_set(False)
    for obj in (active, *others):
        obj.select_set(True)
    context.view_layer.objects.active = active


def _run(**extra):
    return bpy.ops.limber.rig_from_motion(
        frame_start=START, frame_end=END, warmup_steps=100, refine_steps=100,
        config_json=json.dumps(QUICK), **extra,
    )


def _world_vertices(obj, depsgraph):
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
    finally:
        evaluated.to_mesh_clear()
    matrix = np.array(evaluated.matrix_world, np.float64)
    return co.reshape(-1, 3).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]


def _rest_world(obj):
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    matrix = np.array(obj.matrix_world, np.float64)
    return co.reshape(-1, 3).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]


def _replay_errors(context, pairs):
    """(RMS distance of every copy's vertices from its source's, in world
    space, over the fitted frames; the same for the copies held at rest),
    both as fractions of the sources' bounding-box diagonal at START."""
    scene = context.scene
    fitted, still, diagonal = [], [], None
    rest = np.concatenate([_rest_world(copy) for _, copy in pairs])
    for frame in range(START, END + 1):
        scene.frame_set(frame)
        depsgraph = context.evaluated_depsgraph_get()
        want = np.concatenate([_world_vertices(source, depsgraph) for source, _ in pairs])
        got = np.concatenate([_world_vertices(copy, depsgraph) for _, copy in pairs])
        if diagonal is None:
            diagonal = float(np.linalg.norm(want.max(0) - want.min(0)))
        fitted.append(np.sum((got - want) ** 2, axis=1))
        still.append(np.sum((rest - want) ** 2, axis=1))
    rms = lambda d: float(np.sqrt(np.mean(np.concatenate(d)))) / diagonal  # noqa: E731
    return rms(fitted), rms(still)


def _snapshot(obj):
    from bl_ext.user_default.limber import result_copy

    return {
        "parent": (obj.parent.name if obj.parent else None, obj.parent_type, obj.parent_bone),
        "inverse": [tuple(row) for row in obj.matrix_parent_inverse],
        "basis": [tuple(row) for row in obj.matrix_basis],
        "modifiers": [(m.name, m.type, getattr(m, "object", None) and m.object.name) for m in obj.modifiers],
        "groups": [g.name for g in obj.vertex_groups],
        "mesh": (obj.data.name, result_copy.mesh_signature(obj.data)),
        "keys": None if obj.data.shape_keys is None else len(obj.data.shape_keys.key_blocks),
    }


def _check_copies(context, last, sources):
    """Every source has a copy with vertex groups and an Armature modifier
    on one shared new armature, parented to it (object parent)."""
    copies = [bpy.data.objects[name] for name in last["objects"]]
    assert last["sources"] == [s.name for s in sources]
    assert len(copies) == len(sources)
    arm_obj = bpy.data.objects[last["created"]["armature_object"]]
    assert arm_obj.type == "ARMATURE" and arm_obj.animation_data.action is not None
    bones = sorted(b.name for b in arm_obj.data.bones)
    assert len(bones) >= 2
    for source, copy in zip(sources, copies):
        assert copy != source and copy.type == "MESH"
        assert len(copy.data.vertices) == len(source.data.vertices)
        assert copy.parent == arm_obj and copy.parent_type == "OBJECT", copy.name
        assert sorted(g.name for g in copy.vertex_groups) == bones, copy.name
        assert any(len(v.groups) > 0 for v in copy.data.vertices), copy.name
        (modifier,) = copy.modifiers
        assert modifier.type == "ARMATURE" and modifier.object == arm_obj, copy.name
    assert context.view_layer.objects.active == copies[0]
    return copies


def test_the_whole_robot_is_rigged_in_world_space_and_a_static_mesh_left_out(addon, capfd):
    context = bpy.context
    arm, meshes = _robot(context)
    crate = _static_box(context, "Crate", (2.0, 0.0, 0.0))
    active = bpy.data.objects["Torso"]
    others = [m for m in meshes if m != active]
    _select(context, active, [*others, crate, arm])  # the armature is no mesh: ignored
    before = {obj.name: _snapshot(obj) for obj in [*meshes, crate]}
    armatures = {o.name for o in bpy.data.objects if o.type == "ARMATURE"}
    frame = context.scene.frame_current

    assert _run() == {"FINISHED"}

    output = capfd.readouterr()
    text = output.out + output.err
    last = json.loads(context.window_manager["limber_last_report"])
    # The active mesh first, then the others by name; the crate left out.
    sources = [active, *sorted(others, key=lambda o: o.name)]
    copies = _check_copies(context, last, sources)
    assert len(copies) == len(meshes) == 14
    assert [o.name for o in bpy.data.objects if o.type == "ARMATURE" and o.name not in armatures] == [
        last["created"]["armature_object"]
    ]
    assert last["left_out"] == [
        {"object": "Crate", "why": f"its vertices never move over frames {START}..{END}"}
    ]
    assert bpy.data.objects.get("Crate_limber") is None
    warnings = last["report"]["warnings"]
    assert any("left out 'Crate'" in w for w in warnings), warnings
    assert "left out 'Crate'" in text
    # The summary names the objects rigged and the one left out.
    summary = next(line for line in text.splitlines() if "Limber rigged" in line)
    assert all(f"'{m.name}'" in summary for m in meshes), summary
    assert "left out" in summary and "'Crate'" in summary, summary
    assert last["report"]["vertices"] == sum(len(m.data.vertices) for m in meshes)

    # Replayed, the copies follow the originals in world space: the copies
    # read in object space would sit at the bones' origins, far off.
    fitted, still = _replay_errors(context, list(zip(sources, copies)))
    assert fitted < 0.02 and fitted < 0.25 * still, (fitted, still)

    # The originals are as they were.
    context.scene.frame_set(frame)
    assert {obj.name: _snapshot(obj) for obj in [*meshes, crate]} == before
    assert arm.animation_data.action.name == CLIP


def test_a_bone_parented_part_alone_is_rigged(addon):
    context = bpy.context
    arm, meshes = _robot(context)
    part = bpy.data.objects["LowerLeg.L"]
    assert part.parent == arm and part.parent_type == "BONE"
    _select(context, part)
    before = _snapshot(part)

    assert _run() == {"FINISHED"}

    last = json.loads(context.window_manager["limber_last_report"])
    (copy,) = _check_copies(context, last, [part])
    assert last["left_out"] == []
    fitted, still = _replay_errors(context, [(part, copy)])
    assert fitted < 0.02 and fitted < 0.25 * still, (fitted, still)
    assert _snapshot(part) == before


def test_only_static_meshes_selected_is_the_cores_error(addon):
    context = bpy.context
    _robot(context)
    crate = _static_box(context, "Crate", (2.0, 0.0, 0.0))
    box = _static_box(context, "Box", (-2.0, 0.0, 0.0))
    _select(context, crate, [box])
    names = {o.name for o in bpy.data.objects}
    with pytest.raises(RuntimeError, match="never moves the mesh"):
        _run()
    assert {o.name for o in bpy.data.objects} == names


def _datablocks():
    return {kind: sorted(x.name for x in getattr(bpy.data, kind))
            for kind in ("objects", "meshes", "armatures", "actions")}


def _patch_compute(monkeypatch, compute):
    cls = bpy.types.LIMBER_OT_rig_from_motion
    original = cls.compute
    monkeypatch.setattr(
        cls, "compute", lambda self, inputs, job: compute(self, lambda: original(self, inputs, job))
    )


def test_a_part_deleted_while_the_job_runs_is_named_and_nothing_written(addon, monkeypatch):
    context = bpy.context
    _, meshes = _robot(context)
    _select(context, meshes[0], meshes[1:])
    before = {}

    def delete_a_foot(self, run):
        result = run()
        bpy.data.objects.remove(bpy.data.objects["Foot.R"], do_unlink=True)
        # What the modal loop polls on every tick: the lost part, by name.
        assert self.source_guard.lost() == "the source object 'Foot.R' was deleted"
        before.update(_datablocks())
        return result

    _patch_compute(monkeypatch, delete_a_foot)
    with pytest.raises(RuntimeError, match="'Foot.R' was deleted while the job ran; nothing was written"):
        _run()
    assert _datablocks() == before


def test_a_write_failing_midway_leaves_the_scene_as_it_was(addon, monkeypatch):
    """The skin of the last part refused (before anything is written), then
    its Armature modifier failing (after the armature, the primary copy and
    the other parts were written): both times every copy and the armature go
    again, and the originals are as they were."""
    from bl_ext.user_default.limber import scene_write

    context = bpy.context
    _, meshes = _robot(context)
    _select(context, meshes[0], meshes[1:])
    before = _datablocks()
    originals = {obj.name: _snapshot(obj) for obj in meshes}

    def bad_last_rows(self, run):
        payload, report = run()
        last = self._parts[-1]
        payload["skin"]["weights"][last["first"]:] = 2.0  # out of [0, 1]: refused
        return payload, report

    _patch_compute(monkeypatch, bad_last_rows)
    with pytest.raises(RuntimeError, match="weights must lie in"):
        _run()
    assert _datablocks() == before

    monkeypatch.undo()
    add_modifier = scene_write.armature.add_armature_modifier
    last_copy = f"{meshes[-1].name}_limber"
    calls = []

    def failing(target, arm_obj, rollback):
        calls.append(target.name)
        if target.name == last_copy:
            raise RuntimeError("modifier refused")
        return add_modifier(target, arm_obj, rollback)

    monkeypatch.setattr(scene_write.armature, "add_armature_modifier", failing)
    with pytest.raises(RuntimeError, match="modifier refused"):
        _run()
    assert len(calls) == len(meshes) and calls[-1] == last_copy
    assert _datablocks() == before
    assert {obj.name: _snapshot(obj) for obj in meshes} == originals


class _Stop(Exception):
    pass


def test_one_mesh_stays_in_object_space_unless_something_carries_it(addon, monkeypatch):
    """A single mesh whose world matrix stays put goes to the core in its
    object space with its object-space up, as before; carried by an animated
    empty, it goes in world space (up +Z) and the carrier's motion is in the
    frames."""
    from test_rig_operator import FRAMES, _shape_key_tube, bend, tube

    context = bpy.context
    source = _shape_key_tube(context)
    source.rotation_euler = (np.pi / 2, 0.0, 0.0)
    source.location = (3.0, 0.0, 0.0)
    context.view_layer.update()
    seen = []

    def stop(self, inputs, job):
        seen.append(inputs)
        raise _Stop("inputs seen")

    monkeypatch.setattr(bpy.types.LIMBER_OT_rig_from_motion, "compute", stop)
    positions, _ = tube()
    with pytest.raises(RuntimeError, match="inputs seen"):
        bpy.ops.limber.rig_from_motion(frame_start=1, frame_end=FRAMES)
    inputs = seen[0]
    np.testing.assert_allclose(inputs["positions"], positions, atol=1e-6)
    np.testing.assert_allclose(inputs["up"], [0, 1, 0], atol=1e-6)
    assert inputs["frames"].shape == (FRAMES, len(positions), 3)
    np.testing.assert_allclose(inputs["frames"][0], positions, atol=1e-6)

    carrier = bpy.data.objects.new("Carrier", None)
    context.scene.collection.objects.link(carrier)
    carrier.keyframe_insert("location", frame=1)
    carrier.location = (0.0, 1.0, 0.0)
    carrier.keyframe_insert("location", frame=FRAMES)
    source.parent = carrier
    seen.clear()
    with pytest.raises(RuntimeError, match="inputs seen"):
        bpy.ops.limber.rig_from_motion(frame_start=1, frame_end=FRAMES)
    inputs = seen[0]
    np.testing.assert_allclose(inputs["up"], [0, 0, 1])
    # World space: the rest turned a quarter about x and moved to x = 3; the
    # last frame carried one unit along y.
    turn = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float64)
    np.testing.assert_allclose(inputs["positions"], positions @ turn.T + [3, 0, 0], atol=1e-5)
    bent = bend(positions, np.radians(60))
    np.testing.assert_allclose(inputs["frames"][-1], bent @ turn.T + [3, 1, 0], atol=1e-4)
