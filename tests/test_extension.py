"""The Limber extension as a user gets it: installed from its zip into a
scratch profile, enabled, its sidebar tab showing the pipelines and their
operators and preferences registered; the read/write path proven exact by
the tests' round-trip operator (``roundtrip_operator``, built on the
installed add-on's scene_read, result_copy, scene_write and job runtime) in
background mode writing native data; and the worker-thread runtime driven
the way Blender's modal loop drives it."""

import json
import pathlib
import threading
import time
import zipfile

import bpy
import numpy as np
import pytest

import limber_core

import roundtrip_operator
from conftest import ADDON_MODULE, REPO

CESIUM = REPO / "tests" / "fixtures" / "CesiumMan.glb"
SHAPE_KEY_BLEND = REPO / "blend_fixtures" / "shape_key_anim.blend"


def world_vertices(obj):
    """Evaluated vertex positions of `obj` in world space, f64[V,3]."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        world = np.array(evaluated.matrix_world, np.float64)
    finally:
        evaluated.to_mesh_clear()
    return co.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3]


def import_cesium():
    bpy.ops.import_scene.gltf(filepath=str(CESIUM))
    source = bpy.data.objects["Cesium_Man"]
    bpy.context.view_layer.objects.active = source
    source.select_set(True)
    return source


def test_extension_installs_from_its_zip(addon, extension_zip, profile_dir):
    with zipfile.ZipFile(extension_zip) as z:
        names = z.namelist()
        manifest = z.read("blender_manifest.toml").decode()
    wheels = [n for n in names if n.startswith("wheels/") and n.endswith(".whl")]
    assert len(wheels) == 1 and "abi3" in wheels[0]
    assert f'"./{wheels[0]}"' in manifest and 'blender_version_min = "4.5.0"' in manifest
    assert "[permissions]" in manifest
    installed = pathlib.Path(profile_dir) / "extensions" / "user_default" / "limber"
    assert (installed / "blender_manifest.toml").is_file()
    assert ADDON_MODULE in bpy.context.preferences.addons
    assert addon.__name__ == ADDON_MODULE
    # The native module is the wheel's, unpacked into the profile's shared
    # extension site-packages, not anything from the build tree.
    assert pathlib.Path(limber_core.__file__).resolve().is_relative_to(
        pathlib.Path(profile_dir).resolve()
    ), limber_core.__file__


@pytest.fixture
def roundtrip(addon):
    """``bpy.ops.limber.roundtrip_fixture``, registered on the enabled add-on
    for one test."""
    cls = roundtrip_operator.register()
    yield bpy.ops.limber.roundtrip_fixture
    roundtrip_operator.unregister(cls)


class _Layout:
    """Records what a panel's draw() puts in its layout."""

    def __init__(self, calls):
        self.calls = calls

    def column(self, **kw):
        return self

    def row(self, **kw):
        return self

    def box(self):
        return self

    def label(self, text="", **kw):
        self.calls.append(("label", text))

    def operator(self, idname, **kw):
        self.calls.append(("operator", idname))
        return type("Properties", (), {})()

    def prop(self, data, name, **kw):
        self.calls.append(("prop", name))

    def template_list(self, *args, **kw):
        self.calls.append(("list", args[0]))


def _drawn(panel):
    calls = []
    panel.draw(type("Panel", (), {"layout": _Layout(calls)})(), bpy.context)
    return calls


def test_sidebar_tab_shows_the_pipelines_and_preferences_serve_them(addon):
    panel = bpy.types.LIMBER_PT_main
    assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == (
        "VIEW_3D", "UI", "Limber")
    assert hasattr(bpy.types, "LIMBER_PT_last_run")
    # The tab's buttons are the pipelines', each in its sub-panel with its
    # options; the read/write round trip is no product.
    drawn = [c[1] for c in _drawn(panel) if c[0] == "operator"]
    for sub in (bpy.types.LIMBER_PT_rig, bpy.types.LIMBER_PT_animate, bpy.types.LIMBER_PT_transfer,
                bpy.types.LIMBER_PT_model_sheet):
        assert sub.bl_parent_id == "LIMBER_PT_main"
        drawn += [c[1] for c in _drawn(sub) if c[0] == "operator"]
    assert {"limber.rig_from_motion", "limber.animate_from_video",
            "limber.transfer_motion_from_video", "limber.reconstruct_from_model_sheet"} <= set(drawn), drawn
    assert not any("roundtrip" in name for name in drawn), drawn
    assert not hasattr(bpy.types, "LIMBER_OT_roundtrip")
    assert not any("roundtrip" in name for name in dir(bpy.ops.limber))
    for op, idname in ((bpy.types.LIMBER_OT_rig_from_motion, "limber.rig_from_motion"),
                       (bpy.types.LIMBER_OT_animate_from_video, "limber.animate_from_video"),
                       (bpy.types.LIMBER_OT_transfer_motion_from_video,
                        "limber.transfer_motion_from_video"),
                       (bpy.types.LIMBER_OT_reconstruct_from_model_sheet,
                        "limber.reconstruct_from_model_sheet")):
        assert op.bl_idname == idname
        # One undo step; no Adjust Last Operation redo re-running the job.
        assert set(op.bl_options) == {"UNDO"}
    # Poll: rigging needs an active mesh.
    assert not bpy.ops.limber.rig_from_motion.poll()
    prefs = bpy.context.preferences.addons[ADDON_MODULE].preferences
    assert prefs.max_influences == 4 and prefs.max_frames == 500
    assert addon.preferences.rig_settings(bpy.context) == ({"max_influences": 4}, 500)
    prefs.max_influences = 2
    assert addon.preferences.rig_settings(bpy.context)[0] == {"max_influences": 2}


def test_roundtrip_operator_rebuilds_cesium_man_exactly(roundtrip):
    source = import_cesium()
    before = {o.name for o in bpy.data.objects}
    source_groups = [g.name for g in source.vertex_groups]
    assert roundtrip() == {"FINISHED"}
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    target = bpy.data.objects[last["object"]]
    created = {o.name for o in bpy.data.objects} - before
    assert created == {target.name, last["created"]["armature_object"],
                       *last["created"]["point_clouds"]}
    # Source untouched.
    assert [g.name for g in source.vertex_groups] == source_groups
    assert [m.type for m in source.modifiers] == ["ARMATURE"]
    # Native data on the rebuilt character.
    rig = target.parent
    assert rig.type == "ARMATURE" and len(rig.data.bones) == 19
    assert [m.type for m in target.modifiers] == ["ARMATURE"] and target.modifiers[0].object == rig
    assert len(target.vertex_groups) == 19
    assert rig.animation_data.action.name == last["created"]["actions"][0]
    color = target.data.color_attributes["limber_normal_grey"]
    assert color.domain == "POINT"
    values = np.empty(len(color.data) * 4, np.float32)
    color.data.foreach_get("color", values)
    grey = values.reshape(-1, 4)[:, 0]
    assert grey.min() >= 0.5 - 3**0.5 / 6 - 1e-5 and grey.max() <= 0.5 + 3**0.5 / 6 + 1e-5
    cloud = bpy.data.objects[last["created"]["point_clouds"][0]]
    assert cloud.type == "POINTCLOUD" and cloud.parent == target
    assert len(cloud.data.points) == 2048
    # The round trip is exact: rest frames, skin and action rebuilt in Rust
    # deform the copy exactly as the source deforms, all through the walk.
    scene = bpy.context.scene
    for frame in (0, 7, 19, 33, 48):
        scene.frame_set(frame)
        error = np.abs(world_vertices(source) - world_vertices(target)).max()
        assert error < 1e-4, f"frame {frame}: rebuilt character is off by {error} m"
    # Heads agree with the source armature's, in world space.
    src_rig = bpy.data.objects["Armature"]
    for bone in rig.data.bones:
        want = src_rig.matrix_world @ src_rig.data.bones[bone.name].head_local
        got = rig.matrix_world @ bone.head_local
        assert (want - got).length < 1e-5, bone.name


def test_running_twice_gives_fresh_names(roundtrip):
    import_cesium()
    assert roundtrip() == {"FINISHED"}
    bpy.context.view_layer.objects.active = bpy.data.objects["Cesium_Man"]
    assert roundtrip("INVOKE_DEFAULT") == {"FINISHED"}  # runs execute() here
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    assert last["object"] == "Cesium_Man_limber.001"


def test_shape_key_animation_round_trips(roundtrip):
    bpy.ops.wm.open_mainfile(filepath=str(SHAPE_KEY_BLEND))
    source = next(o for o in bpy.data.objects if o.type == "MESH" and o.data.shape_keys)
    bpy.context.view_layer.objects.active = source
    keys = [k.name for k in source.data.shape_keys.key_blocks]
    assert roundtrip() == {"FINISHED"}
    last = json.loads(bpy.context.window_manager["limber_last_report"])
    target = bpy.data.objects[last["object"]]
    rebuilt = [k.name for k in target.data.shape_keys.key_blocks]
    assert rebuilt[1:] == keys[1:], (rebuilt, keys)
    action = source.data.shape_keys.animation_data.action
    start, end = (int(round(x)) for x in action.frame_range)
    for frame in range(start, end + 1, max(1, (end - start) // 5)):
        bpy.context.scene.frame_set(frame)
        error = np.abs(world_vertices(source) - world_vertices(target)).max()
        assert error < 1e-5, f"frame {frame}: off by {error}"


def test_failed_writeback_leaves_the_scene_as_it_was(addon, roundtrip, monkeypatch):
    import_cesium()
    snapshot = lambda: (sorted(o.name for o in bpy.data.objects), sorted(m.name for m in bpy.data.meshes),
                        sorted(a.name for a in bpy.data.actions), sorted(a.name for a in bpy.data.armatures))
    before = snapshot()

    def broken(context, target, payload, **kw):
        raise RuntimeError("disk on fire")

    # Every operator writes through result_copy and scene_write.write_character.
    monkeypatch.setattr(addon.scene_write, "write_character", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        roundtrip()
    assert snapshot() == before


def test_core_errors_reach_the_user_as_reports(roundtrip):
    # A mesh with a NaN vertex: the core refuses it and the operator reports
    # the core's message (background mode turns an ERROR report into RuntimeError).
    mesh = bpy.data.meshes.new("bad")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    mesh.vertices[1].co.x = float("nan")
    obj = bpy.data.objects.new("bad", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    with pytest.raises(RuntimeError, match="non-finite"):
        roundtrip()
    assert [o.name for o in bpy.data.objects] == ["bad"]


class _FakeWindowManager:
    def __init__(self):
        self.calls = []

    def event_timer_add(self, step, window=None):
        self.calls.append(("timer_add", step))
        return "timer"

    def event_timer_remove(self, timer):
        self.calls.append(("timer_remove", timer))

    def progress_begin(self, lo, hi):
        self.calls.append(("begin", lo, hi))

    def progress_update(self, value):
        self.calls.append(("update", value))

    def progress_end(self):
        self.calls.append(("end",))

    def modal_handler_add(self, op):
        self.calls.append(("modal_handler_add",))


class _FakeWorkspace:
    def __init__(self):
        self.texts = []

    def status_text_set(self, text):
        self.texts.append(text)


class _FakeContext:
    def __init__(self):
        self.window_manager = _FakeWindowManager()
        self.workspace = _FakeWorkspace()
        self.window = None


class _Event:
    def __init__(self, type, value="NOTHING"):
        self.type, self.value = type, value


def _fake_operator(addon, inputs, main_thread_ids):
    class FakeOp(addon.jobs.LimberJobOperator):
        bl_label = "Fake"

        def __init__(self):
            self.reports = []
            self.finished_with = None

        def report(self, kind, message):
            self.reports.append((set(kind), message))

        def prepare(self, context):
            main_thread_ids.append(threading.get_ident())
            return inputs

        def compute(self, inputs, job):
            return limber_core._roundtrip_fixture(job=job, **inputs)

        def finish(self, context, result):
            main_thread_ids.append(threading.get_ident())
            self.finished_with = result
            return "done"

    return FakeOp()


def _grid(n, stray_group=False):
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n
    positions = np.ascontiguousarray(np.c_[x.ravel(), y.ravel(), np.zeros(n * n)], np.float32)
    idx = np.arange(n * n, dtype=np.uint32).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    kw = {"positions": positions,
          "triangles": np.ascontiguousarray(np.r_[np.c_[a, b, c], np.c_[a, c, d]], np.uint32),
          "config": {"surface_points": 300_000}}
    if stray_group:
        kw["armature"] = {"bone_names": ["b"], "parents": np.array([-1], np.int32),
                          "armature_from_bone_rest": np.eye(4, dtype=np.float32)[None].copy(),
                          "bone_lengths": np.ones(1, np.float32)}
        kw["skin"] = {"group_names": ["b", "stray"],
                      "weights": np.ones((n * n, 2), np.float32)}
    return kw


def test_modal_runtime_polls_a_worker_and_writes_on_the_main_thread(addon):
    threads = []
    op = _fake_operator(addon, _grid(300, stray_group=True), threads)
    context = _FakeContext()
    assert op.start_modal(context) == {"RUNNING_MODAL"}
    state = {"RUNNING_MODAL"}
    deadline = time.monotonic() + 60
    while state == {"RUNNING_MODAL"} and time.monotonic() < deadline:
        time.sleep(0.01)
        state = op.modal(context, _Event("TIMER"))
    assert state == {"FINISHED"}
    main = threading.get_ident()
    assert threads == [main, main], "prepare and finish must run on the main thread"
    payload, report = op.finished_with
    assert report["vertices"] == 300 * 300
    kinds = [c[0] for c in context.window_manager.calls]
    assert kinds[0] == "timer_add" and "begin" in kinds and kinds[-2:] == ["timer_remove", "end"]
    assert context.workspace.texts[-1] is None and "Esc to cancel" in context.workspace.texts[0]
    warnings = [m for kind, m in op.reports if kind == {"WARNING"}]
    assert any("stray" in m for m in warnings), op.reports
    assert ({"INFO"}, "done") in op.reports


def test_escape_cancels_the_worker(addon):
    threads = []
    op = _fake_operator(addon, _grid(700), threads)
    context = _FakeContext()
    op.start_modal(context)
    # Esc while the worker runs; the worker then stops at its next checkpoint.
    state = op.modal(context, _Event("ESC", "PRESS"))
    assert op._worker is None or op._worker.core_job.cancelled
    deadline = time.monotonic() + 60
    while state in ({"RUNNING_MODAL"}, {"PASS_THROUGH"}) and time.monotonic() < deadline:
        time.sleep(0.01)
        state = op.modal(context, _Event("TIMER"))
    assert state == {"CANCELLED"}
    assert op.finished_with is None
    assert ({"WARNING"}, "Limber: cancelled") in op.reports
    assert context.window_manager.calls[-1] == ("end",)
