"""Options in the panel (issue 12 item 3): the pipelines' options live in the
Limber tab (``scene.limber_rig``, ``scene.limber_sheet``), the operators
keep no Adjust Last Operation redo, and an option given to an operator call
overrides the scene's; the job's source object is protected while the job
runs (deleted, replaced or edited: reported, nothing written), on the
background path (``execute``) and on the modal worker path; and a missing
or broken native module gives a clear message in the poll, the panel, the
Preferences and the job runtime, never a traceback."""

import importlib
import json
import sys
import time
import types

import bpy
import numpy as np
import pytest

import limber_core

from conftest import ADDON_MODULE
from test_rig_operator import FAST, FRAMES, _shape_key_tube

RIG = "LIMBER_OT_rig_from_motion"
SHEET = "LIMBER_OT_reconstruct_from_model_sheet"


class _Stop(Exception):
    """Raised by a test's compute() to end a run once its inputs are seen."""


def _datablocks():
    data = bpy.data
    return {kind: sorted(x.name for x in getattr(data, kind))
            for kind in ("objects", "meshes", "armatures", "actions", "collections", "pointclouds")}


def _patch_compute(monkeypatch, op_name, compute):
    """Replaces the operator's compute(inputs, job) for one test; returns the
    list of its calls' inputs."""
    cls = getattr(bpy.types, op_name)
    calls = []
    original = cls.compute

    def wrapped(self, inputs, job):
        calls.append(inputs)
        return compute(self, inputs, job, lambda: original(self, inputs, job))

    monkeypatch.setattr(cls, "compute", wrapped)
    return calls


def _stop(self, inputs, job, run):
    raise _Stop("inputs seen")


# ------------------------------------------------------------ the options


def test_pipelines_keep_no_redo_panel(addon):
    for name in (RIG, SHEET):
        options = set(getattr(bpy.types, name).bl_options)
        assert "UNDO" in options and "REGISTER" not in options, (name, options)
    assert bpy.context.scene.limber_rig.bl_rna.identifier == "LIMBER_PG_rig_settings"
    # Every operator override is SKIP_SAVE: Blender never fills one in from
    # the last run, so an option not given is the scene's.
    props = bpy.ops.limber.rig_from_motion.get_rna_type().properties
    for prop in props:
        if prop.identifier != "rna_type":
            assert prop.is_skip_save, prop.identifier


def test_scene_settings_drive_one_run_through_the_job_runtime(addon, monkeypatch):
    """Options changed in the panel (the scene settings) are what a plain
    call runs with, once."""
    context = bpy.context
    source = _shape_key_tube(context)
    settings = context.scene.limber_rig
    settings.use_animation_range = False
    settings.frame_start, settings.frame_end = 1, FRAMES
    settings.warmup_steps, settings.refine_steps = 100, 100
    settings.max_bones, settings.solve_skin, settings.seed = 3, False, 7
    settings.config_json = json.dumps({**FAST, "rigid_parts": False})
    calls = _patch_compute(monkeypatch, RIG, lambda self, inputs, job, run: run())
    assert bpy.ops.limber.rig_from_motion() == {"FINISHED"}
    assert len(calls) == 1, "the job ran more than once"
    (inputs,) = calls
    config = inputs["config"]
    assert config["max_bones"] == 3 and config["seed"] == 7 and config["solve_skin_weights"] is False
    assert config["voxel_resolution"] == FAST["voxel_resolution"]
    assert inputs["frames"].shape[0] == FRAMES
    target = context.view_layer.objects.active
    assert target is not None and target != source
    assert 2 <= len(target.parent.data.bones) <= 3
    last = json.loads(context.window_manager["limber_last_report"])
    assert last["source"] == source.name and last["report"]["skin_weights"] == "rbf"


def test_an_option_given_to_the_call_overrides_the_scene(addon, monkeypatch):
    context = bpy.context
    _shape_key_tube(context)
    settings = context.scene.limber_rig
    settings.max_bones, settings.seed, settings.grounded = 3, 5, False
    settings.config_json = json.dumps(FAST)
    calls = _patch_compute(monkeypatch, RIG, _stop)
    with pytest.raises(RuntimeError, match="inputs seen"):
        bpy.ops.limber.rig_from_motion(max_bones=2, frame_end=6, grounded=True)
    config = calls[-1]["config"]
    # Given: max_bones, frame_end, grounded; the rest is the scene's.
    assert config["max_bones"] == 2 and config["seed"] == 5
    assert calls[-1]["grounded"] is True
    assert calls[-1]["frames"].shape[0] == 6  # frames 1 (the animation's start) .. 6
    # Nothing is remembered from that call: the next plain call is the scene's.
    with pytest.raises(RuntimeError, match="inputs seen"):
        bpy.ops.limber.rig_from_motion()
    config = calls[-1]["config"]
    assert config["max_bones"] == 3 and calls[-1]["grounded"] is False
    assert calls[-1]["frames"].shape[0] == FRAMES  # the animation's range
    # The settings' own frame range once the animation's is switched off
    # (the timeline's: every clip is sampled over its own range).
    settings.clips = "TIMELINE"
    settings.use_animation_range = False
    settings.frame_start, settings.frame_end = 2, 5
    with pytest.raises(RuntimeError, match="inputs seen"):
        bpy.ops.limber.rig_from_motion()
    assert calls[-1]["frames"].shape[0] == 4
    # A bad Advanced Config in the panel is a clear error, before any work.
    settings.config_json = "{not json"
    with pytest.raises(RuntimeError, match="Advanced Config is not valid JSON"):
        bpy.ops.limber.rig_from_motion()
    assert len(calls) == 3


def test_video_camera_from_the_settings_or_the_call(addon, monkeypatch):
    from bl_ext.user_default.limber.operators import rig_from_motion as module

    context = bpy.context
    _shape_key_tube(context)
    cam_a, cam_b = (bpy.data.objects.new(n, bpy.data.cameras.new(n)) for n in ("cam_a", "cam_b"))
    for cam in (cam_a, cam_b):
        context.scene.collection.objects.link(cam)
    settings = context.scene.limber_rig
    settings.source, settings.camera, settings.video_dir = "VIDEO", cam_a, "/videos"
    folders = []

    def read_video(folder, shaded):
        folders.append(folder)
        return np.zeros((2, 4, 4), np.float32), None

    def camera_json(camera, scene):
        raise _Stop(f"camera {camera.name}")

    monkeypatch.setattr(module, "read_video", read_video)
    monkeypatch.setattr(module, "camera_json", camera_json)
    with pytest.raises(RuntimeError, match="camera cam_a"):
        bpy.ops.limber.rig_from_motion()
    with pytest.raises(RuntimeError, match="camera cam_b"):
        bpy.ops.limber.rig_from_motion(camera="cam_b")
    settings.camera = None
    context.scene.camera = cam_b
    with pytest.raises(RuntimeError, match="camera cam_b"):
        bpy.ops.limber.rig_from_motion()
    assert folders == ["/videos"] * 3


def _opaque_image(name, size=16):
    image = bpy.data.images.new(name, size, size, alpha=True)
    image.pixels.foreach_set(np.ones(size * size * 4, np.float32))
    return image


def test_model_sheet_runs_with_the_panel_settings_unless_the_call_gives_inputs(addon, monkeypatch):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=4)
    front, side, back = (_opaque_image(n) for n in ("front", "side", "back"))
    settings = bpy.context.scene.limber_sheet
    settings.source, settings.seed = "IMAGES", 4
    view = settings.views.add()
    view.image, view.yaw = front, 0.0
    calls = _patch_compute(monkeypatch, SHEET, _stop)
    with pytest.raises(RuntimeError, match="inputs seen"):
        bpy.ops.limber.reconstruct_from_model_sheet()  # F3 / a plain call: the panel's
    assert len(calls[-1]["views"]) == 1 and calls[-1]["config"]["seed"] == 4
    with pytest.raises(RuntimeError, match="inputs seen"):
        bpy.ops.limber.reconstruct_from_model_sheet(
            views=[{"name": side.name, "yaw": 0.0}, {"name": back.name, "yaw": 180.0}])
    assert len(calls[-1]["views"]) == 2 and calls[-1]["config"]["seed"] == 0
    with pytest.raises(RuntimeError, match="no drawings"):
        bpy.ops.limber.reconstruct_from_model_sheet(use_scene_settings=False)
    with pytest.raises(RuntimeError, match="inputs seen"):
        bpy.ops.limber.reconstruct_from_model_sheet(use_scene_settings=True)
    assert len(calls) == 3


class _Recorder:
    """A layout that checks every prop and operator it is given exists."""

    def __init__(self, log):
        self.log = log

    def column(self, **kw):
        return self

    def row(self, **kw):
        return self

    def box(self):
        return self

    def label(self, text="", **kw):
        self.log.append(("label", text))

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, name
        self.log.append(("prop", name))

    def operator(self, idname, **kw):
        category, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, category), name), idname
        self.log.append(("operator", idname))
        return types.SimpleNamespace()

    def template_list(self, *args, **kw):
        self.log.append(("list", args[0]))


def _draw(panel_class, context=None, instance=None):
    log = []
    panel = instance or types.SimpleNamespace(layout=_Recorder(log))
    panel.layout = _Recorder(log)
    panel_class.draw(panel, context or bpy.context)
    return log


def test_rig_panel_draws_the_options_of_each_source(addon):
    panel = bpy.types.LIMBER_PT_rig
    assert panel.bl_parent_id == "LIMBER_PT_main" and panel.bl_category == "Limber"
    settings = bpy.context.scene.limber_rig
    expected = {
        "EXAMPLE": {"clips", "solve_skin"},
        "VIDEO": {"video_dir", "camera", "video_shaded"},
        "SCORE": {"prompt", "checkpoint"},
    }
    common = {"source", "seed", "warmup_steps", "refine_steps", "max_bones", "grounded", "config_json"}
    for source, own in expected.items():
        settings.source = source
        log = _draw(panel)
        props = {name for kind, name in log if kind == "prop"}
        assert common | own <= props, (source, props)
        others = set().union(*(v for k, v in expected.items() if k != source)) - own
        assert not props & others, (source, props & others)
        assert ("operator", "limber.rig_from_motion") in log
    settings.source = "EXAMPLE"
    # Every clip (the default) is sampled over its own range: no frame range.
    settings.use_animation_range = False
    props = {name for kind, name in _draw(panel) if kind == "prop"}
    assert not {"use_animation_range", "frame_start", "frame_end"} & props, props
    settings.clips = "TIMELINE"
    props = {name for kind, name in _draw(panel) if kind == "prop"}
    assert {"use_animation_range", "frame_start", "frame_end"} <= props


# ------------------------------------------------------ source protection


def _mutate(case, obj):
    if case == "deleted":
        bpy.data.objects.remove(obj, do_unlink=True)
    elif case == "replaced":
        name = obj.name
        bpy.data.objects.remove(obj, do_unlink=True)
        other = bpy.data.objects.new(name, bpy.data.meshes.new("other"))
        bpy.context.scene.collection.objects.link(other)
    elif case == "edited":
        obj.data.vertices[3].co.x += 0.25
    elif case == "remeshed":
        obj.data = bpy.data.meshes.new("other")
    elif case == "edit_mode":
        bpy.context.view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
    else:
        raise AssertionError(case)


EXPECTED = {
    "deleted": "was deleted while the job ran; nothing was written",
    "replaced": "was replaced by another object of that name",
    "edited": "was edited while the job ran; nothing was written",
    "remeshed": "was given another mesh",
    "edit_mode": "is in Edit Mode; nothing was written",
}


@pytest.mark.parametrize("case", sorted(EXPECTED))
def test_a_source_changed_while_the_rig_job_runs_is_reported_and_nothing_written(
        addon, monkeypatch, case):
    """The job's source is changed between prepare and finish (here inside
    compute: in background mode execute() runs it on the main thread)."""
    source = _shape_key_tube(bpy.context)
    bpy.context.scene.limber_rig.config_json = json.dumps(FAST)
    before = {}

    def change(self, inputs, job, run):
        _mutate(case, source)
        before.update(_datablocks())
        return {"actions": []}, {"bones": 0}  # never looked at: the check comes first

    _patch_compute(monkeypatch, RIG, change)
    last = bpy.context.window_manager.get("limber_last_report")
    with pytest.raises(RuntimeError, match=EXPECTED[case]):
        bpy.ops.limber.rig_from_motion()
    if case == "edit_mode":
        bpy.ops.object.mode_set(mode="OBJECT")
    assert _datablocks() == before
    assert bpy.context.window_manager.get("limber_last_report") == last


def test_a_renamed_or_moved_source_is_still_the_source(addon):
    from bl_ext.user_default.limber.result_copy import SourceGuard

    obj = _shape_key_tube(bpy.context)
    guard = SourceGuard(obj)
    obj.name = "renamed"
    obj.location = (1.0, 2.0, 3.0)
    assert guard.lost() is None and guard.check() == obj
    bpy.data.objects.remove(obj, do_unlink=True)
    assert guard.lost() == "the source object 'tube' was deleted"


def test_a_source_deleted_while_the_model_sheet_job_runs_is_reported(addon, monkeypatch):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=4)
    sphere = bpy.context.active_object
    image = _opaque_image("view")
    before = {}

    def change(self, inputs, job, run):
        bpy.data.objects.remove(sphere, do_unlink=True)
        before.update(_datablocks())
        return {"report": {}}

    calls = _patch_compute(monkeypatch, SHEET, change)
    with pytest.raises(RuntimeError, match="was deleted while the job ran; nothing was written"):
        bpy.ops.limber.reconstruct_from_model_sheet(views=[{"name": image.name, "yaw": 0.0}])
    assert len(calls) == 1 and _datablocks() == before


class _FakeWindowManager:
    def event_timer_add(self, step, window=None):
        return "timer"

    def event_timer_remove(self, timer):
        pass

    def progress_begin(self, lo, hi):
        pass

    def progress_update(self, value):
        pass

    def progress_end(self):
        pass

    def modal_handler_add(self, op):
        pass


class _Event:
    def __init__(self, type, value="NOTHING"):
        self.type, self.value = type, value


def _grid(n):
    y, x = np.mgrid[0:n, 0:n].astype(np.float32) / n
    positions = np.ascontiguousarray(np.c_[x.ravel(), y.ravel(), np.zeros(n * n)], np.float32)
    idx = np.arange(n * n, dtype=np.uint32).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return {"positions": positions,
            "triangles": np.ascontiguousarray(np.r_[np.c_[a, b, c], np.c_[a, c, d]], np.uint32),
            "config": {"surface_points": 300_000}}


def _guarded_operator(addon, obj):
    """A job operator on the add-on's runtime whose source is `obj`."""
    from bl_ext.user_default.limber.result_copy import SourceGuard

    class GuardedOp(addon.jobs.LimberJobOperator):
        bl_label = "Guarded"

        def __init__(self):
            self.reports = []
            self.finished_with = None

        def report(self, kind, message):
            self.reports.append((set(kind), message))

        def prepare(self, context):
            self.source_guard = SourceGuard(obj)
            return _grid(700)

        def compute(self, inputs, job):
            return limber_core._roundtrip_fixture(job=job, **inputs)

        def finish(self, context, result):
            self.source_guard.check()  # as result_copy.write_onto_copy does
            self.finished_with = result
            return "done"

    return GuardedOp()


def test_a_source_deleted_mid_job_cancels_the_worker_and_reports(addon):
    """The modal path: the runtime polls the source on its timer, cancels the
    worker once it is gone and reports that instead of "cancelled"."""
    obj = _shape_key_tube(bpy.context)
    op = _guarded_operator(addon, obj)
    context = types.SimpleNamespace(window_manager=_FakeWindowManager(), workspace=None, window=None)
    assert op.start_modal(context) == {"RUNNING_MODAL"}
    worker = op._worker
    bpy.data.objects.remove(obj, do_unlink=True)
    state = {"RUNNING_MODAL"}
    started = time.monotonic()
    while state == {"RUNNING_MODAL"} and time.monotonic() < started + 60:
        state = op.modal(context, _Event("TIMER"))
        time.sleep(0.01)
    assert state == {"CANCELLED"}
    assert worker.core_job.cancelled and op.finished_with is None
    errors = [m for kind, m in op.reports if kind == {"ERROR"}]
    assert errors == ["Limber: the source object 'tube' was deleted while the job ran; nothing was written"]


# --------------------------------------------------------- native module


@pytest.fixture
def native(addon, monkeypatch):
    """The add-on's native module loader; forgets its cache around the test."""
    module = addon.native
    module.reset()
    yield module
    monkeypatch.undo()
    module.reset()
    assert module.problem() is None


@pytest.mark.parametrize("broken", ["missing", "other_version"])
def test_a_missing_or_broken_native_module_gives_a_clear_message(addon, native, monkeypatch, broken):
    _shape_key_tube(bpy.context)
    assert native.problem() is None and bpy.ops.limber.rig_from_motion.poll()
    if broken == "missing":
        monkeypatch.setitem(sys.modules, "limber_core", None)  # import raises ImportError
        expected = "could not be loaded"
    else:
        monkeypatch.setitem(sys.modules, "limber_core", types.ModuleType("limber_core"))
        expected = "is from another Limber version"
    native.reset()
    message = native.problem()
    assert expected in message and "Reinstall the Limber extension built for this platform" in message
    assert native.platform_name() in message and "Traceback" not in message
    with pytest.raises(native.NativeModuleError, match=expected):
        native.core()
    # Operators: disabled, saying why (Blender puts the poll message in the error).
    for op in (bpy.ops.limber.rig_from_motion, bpy.ops.limber.reconstruct_from_model_sheet):
        assert not op.poll()
        with pytest.raises(RuntimeError, match=expected):
            op()
    # The Limber tab and the Preferences show it.
    labels = [text for kind, text in _draw(bpy.types.LIMBER_PT_main) if kind == "label"]
    assert labels[0] == "Limber cannot run here" and expected in " ".join(labels)
    prefs = bpy.context.preferences.addons[ADDON_MODULE].preferences
    labels = [text for kind, text in _draw(type(prefs), instance=types.SimpleNamespace(bl_rna=prefs.bl_rna))
              if kind == "label"]
    assert labels and labels[0] == "Limber cannot run here" and expected in " ".join(labels)
    # The job runtime reports it and cancels (a script calling execute()).
    op = _guarded_operator(addon, bpy.context.active_object)
    assert op.execute(bpy.context) == {"CANCELLED"}
    (report,) = op.reports
    assert report[0] == {"ERROR"} and expected in report[1]
    context = types.SimpleNamespace(window_manager=_FakeWindowManager(), workspace=None, window=None)
    assert op.start_modal(context) == {"CANCELLED"} and op._worker is None


def test_message_lines_fit_a_panel(addon):
    lines = addon.native.wrap("word " * 40 + "x" * 80, width=30)
    assert all(len(line) <= 30 for line in lines[:-1]) and lines[-1] == "x" * 80
    assert " ".join(lines) == ("word " * 40).strip() + " " + "x" * 80


def test_the_extension_enables_without_its_native_module(addon, native, monkeypatch):
    """Registration imports nothing native: with ``limber_core`` unloadable
    the add-on still enables, and says what is wrong instead of failing."""
    import addon_utils

    addon_utils.disable(ADDON_MODULE, default_set=True)
    monkeypatch.setitem(sys.modules, "limber_core", None)
    native.reset()
    addon_utils.enable(ADDON_MODULE, default_set=True)
    assert ADDON_MODULE in bpy.context.preferences.addons
    assert hasattr(bpy.types, "LIMBER_PT_rig") and hasattr(bpy.context.scene, "limber_rig")
    labels = [text for kind, text in _draw(bpy.types.LIMBER_PT_main) if kind == "label"]
    assert labels[0] == "Limber cannot run here"
    assert not bpy.ops.limber.rig_from_motion.poll()
    monkeypatch.undo()
    # Enabling may have imported the add-on afresh: reset the loader it uses now.
    loader = importlib.import_module(ADDON_MODULE + ".native")
    loader.reset()
    assert loader.problem() is None
