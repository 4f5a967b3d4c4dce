"""Background-script entry of the Limber extension.

Run through the installed extension (``.ci/with_extension.py -- demo --out
out --fixture tests/fixtures/CesiumMan.glb``, what ``make demo`` does) or
with a Blender binary::

    blender -b --python-exit-code 1 --python batch.py -- demo --out out --fixture CHAR.glb

Commands:

``demo --out DIR --fixture FILE.glb``
    The main job: imports an animated character (``make demo`` passes the
    repository's CesiumMan walk; the installed extension ships no test
    files and looks for none), rigs it from its own animation with the
    ``limber.rig_from_motion`` operator (RfM, paper 001), and writes
    ``DIR/demo.blend`` (source and rigged copy), ``DIR/demo.glb`` (the rigged
    copy through Blender's glTF exporter), ``DIR/demo.png`` (a small Cycles
    CPU render of the rigged copy mid-walk) and ``DIR/demo_report.json``.

``rig IN_DIR --out OUT_DIR [--config JSON] [--seed N] [--frame-start S --frame-end E]``
    Rigs every animated mesh of every ``.blend`` under IN_DIR with
    ``limber.rig_from_motion`` into ``OUT_DIR/<relative>.blend``, resumable
    from ``OUT_DIR/manifest.json`` like ``limber batch rig`` (batch_rig.py
    has the contract). Exit status 1 when some asset failed, 2 on bad usage.
"""

import argparse
import json
import math
import pathlib
import sys
import time

import bpy
from mathutils import Vector


class BatchError(RuntimeError):
    """A batch command that cannot run; the message says why."""


def _character_mesh():
    """The mesh to rig: the largest mesh deformed by an armature, else the largest mesh."""
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    if not meshes:
        raise BatchError("the imported file has no mesh object")

    def rigged(obj):
        return any(m.type == "ARMATURE" and m.object for m in obj.modifiers)

    return max(meshes, key=lambda o: (rigged(o), len(o.data.vertices)))


def _reset_scene():
    """Factory settings with an empty scene. They reset the preferences too,
    which disables add-ons, so the extension enables itself again."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if __package__ and __package__ not in bpy.context.preferences.addons:
        import addon_utils

        addon_utils.enable(__package__, default_set=True)
    if not hasattr(bpy.types, "LIMBER_OT_rig_from_motion"):
        raise BatchError(
            "the Limber extension is not enabled; run through .ci/with_extension.py or enable it"
        )


def _import(path):
    path = pathlib.Path(path).resolve()
    if not path.is_file():
        raise BatchError(f"{path} does not exist")
    _reset_scene()
    bpy.ops.import_scene.gltf(filepath=str(path))
    return _character_mesh()


def _bone_of(data_path):
    """The pose bone a data path animates ('pose.bones["hip"].location' ->
    'hip'), None for anything else."""
    prefix = 'pose.bones["'
    if not data_path.startswith(prefix):
        return None
    end = data_path.find('"]', len(prefix))
    return data_path[len(prefix):end] if end > 0 else None


def _animated_bones(action):
    bones = set()
    for layer in action.layers:
        for strip in layer.strips:
            if strip.type != "KEYFRAME":
                continue
            for channelbag in strip.channelbags:
                for fcurve in channelbag.fcurves:
                    bones.add(_bone_of(fcurve.data_path))
    return bones


def _play_split_clips(mesh_obj):
    """Plays a clip that the glTF file split into one animation per joint.

    COLLADA2GLTF-era files (CesiumMan among them) store one walk as one
    unnamed animation per joint; Blender's importer makes each an action on
    its own NLA track, muted, with only the first active, so the timeline
    shows one joint moving. The core's glTF reader merges such animations
    into one clip (io::gltf); this does the same in the scene: when every
    action animates bones no other action animates, the active action goes
    onto a track like the others (so all start on the same frame) and every
    track is unmuted. Returns the number of actions now playing together
    (0: nothing changed)."""
    armatures = [m.object for m in mesh_obj.modifiers if m.type == "ARMATURE" and m.object is not None]
    if not armatures or armatures[0].animation_data is None:
        return 0
    data = armatures[0].animation_data
    actions = []
    for track in data.nla_tracks:
        actions.extend(strip.action for strip in track.strips if strip.action and strip.action not in actions)
    if len(actions) + (data.action is not None and data.action not in actions) < 2:
        return 0
    seen = set()
    for action in [*actions, *([data.action] if data.action and data.action not in actions else [])]:
        bones = _animated_bones(action)
        if not bones or None in bones or bones & seen:
            return 0
        seen |= bones
    if data.action is not None and data.action not in actions:
        start = min(strip.frame_start for track in data.nla_tracks for strip in track.strips)
        active, slot = data.action, data.action_slot
        track = data.nla_tracks.new()
        track.name = active.name
        strip = track.strips.new(active.name, int(start), active)
        if slot is not None and hasattr(strip, "action_slot"):
            strip.action_slot = slot
        actions.append(active)
    # The importer also keeps the first action active on top of its own
    # track (one frame apart): the tracks alone play the clip.
    data.action = None
    for track in data.nla_tracks:
        track.mute = False
    return len(actions)


def _run_operator(active, name, **properties):
    """Runs ``bpy.ops.limber.<name>`` with `active` alone selected and
    active; returns the object it made and its report (from
    ``limber_last_report``) with the operator's seconds."""
    context = bpy.context
    for obj in context.view_layer.objects:
        obj.select_set(False)
    active.select_set(True)
    context.view_layer.objects.active = active
    started = time.perf_counter()
    result = getattr(bpy.ops.limber, name)(**properties)
    seconds = time.perf_counter() - started
    if result != {"FINISHED"}:
        raise BatchError(f"limber.{name} returned {result}; see the messages above")
    last = json.loads(context.window_manager["limber_last_report"])
    last["operator_seconds"] = seconds
    return bpy.data.objects[last["object"]], last


def _rig_from_motion(source):
    """Runs ``limber.rig_from_motion`` on `source` with its defaults; returns
    the rigged copy and the operator's report."""
    return _run_operator(source, "rig_from_motion", source="EXAMPLE")


def _export_rigged(path, target):
    """The rigged copy and its armature through Blender's glTF exporter."""
    context = bpy.context
    for obj in context.view_layer.objects:
        obj.select_set(False)
    target.select_set(True)
    if target.parent is not None:
        target.parent.select_set(True)
    context.view_layer.objects.active = target
    bpy.ops.export_scene.gltf(
        filepath=str(path), export_format="GLB", use_selection=True, export_animations=True,
        export_animation_mode="ACTIVE_ACTIONS",
    )
    if not pathlib.Path(path).is_file():
        raise BatchError(f"the glTF exporter did not write {path}")


def _frame_camera(scene, target, resolution):
    """A camera in front of the character (on -Y, looking along +Y, DESIGN.md
    section 3) framing its world bounding box, a sun and a grey world."""
    corners = [target.matrix_world @ Vector(c) for c in target.bound_box]
    lo = Vector([min(c[i] for c in corners) for i in range(3)])
    hi = Vector([max(c[i] for c in corners) for i in range(3)])
    centre = (lo + hi) / 2
    size = max(hi.z - lo.z, hi.x - lo.x, 1e-3)
    camera_data = bpy.data.cameras.new("limber_demo_camera")
    camera_data.lens = 50.0
    camera = bpy.data.objects.new("limber_demo_camera", camera_data)
    scene.collection.objects.link(camera)
    half_fov = math.atan(camera_data.sensor_width / (2 * camera_data.lens))
    distance = 0.65 * size / math.tan(half_fov) + max(hi.x - lo.x, hi.y - lo.y)
    # Look across the character's wider horizontal extent (its front or
    # back), turned 30 degrees for a three-quarter view; DESIGN.md's yaw:
    # 0 is the camera on -Y looking along +Y, counter-clockwise from above.
    yaw = 0.0 if (hi.x - lo.x) >= (hi.y - lo.y) else math.pi / 2
    yaw += math.radians(30)
    offset = Vector((math.sin(yaw), -math.cos(yaw), 0.0)) * distance
    camera.location = centre + offset
    camera.rotation_euler = (math.pi / 2, 0.0, yaw)
    scene.camera = camera
    sun_data = bpy.data.lights.new("limber_demo_sun", type="SUN")
    sun_data.energy = 3.0
    sun = bpy.data.objects.new("limber_demo_sun", sun_data)
    sun.rotation_euler = (math.radians(50), 0.0, math.radians(-30))
    scene.collection.objects.link(sun)
    if scene.world is None:
        scene.world = bpy.data.worlds.new("limber_demo_world")
    scene.world.use_nodes = True
    background = scene.world.node_tree.nodes.get("Background")
    if background is not None:
        background.inputs["Color"].default_value = (0.18, 0.2, 0.24, 1.0)
        background.inputs["Strength"].default_value = 0.8
    render = scene.render
    render.engine = "CYCLES"
    render.resolution_x = render.resolution_y = resolution
    render.resolution_percentage = 100
    render.image_settings.file_format = "PNG"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 16
    scene.cycles.use_denoising = False


def _render(path, target, resolution=256, frame=None):
    scene = bpy.context.scene
    _frame_camera(scene, target, resolution)
    if frame is not None:
        scene.frame_set(frame)
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    if not pathlib.Path(path).is_file():
        raise BatchError(f"the render did not write {path}")


def _save(path):
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)


def cmd_demo(args):
    out = pathlib.Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    fixture = pathlib.Path(args.fixture)
    source = _import(fixture)
    merged = _play_split_clips(source)
    target, last = _rig_from_motion(source)
    # The copy sits where the source stands: show the rig alone.
    source.hide_render = True
    source.hide_set(True)
    _render(out / "demo.png", target, resolution=args.resolution, frame=args.frame)
    _save(out / "demo.blend")
    _export_rigged(out / "demo.glb", target)
    last["fixture"] = str(fixture)
    last["split_clips_merged"] = merged
    last["outputs"] = {name: str(out / name) for name in ("demo.blend", "demo.glb", "demo.png")}
    (out / "demo_report.json").write_text(json.dumps(last, indent=2) + "\n")
    report = last["report"]
    rmse = report["fit_rmse_percent_diagonal"][0]
    print(
        f"limber demo: rigged {last['source']} -> {last['object']} from {report['frames']} frames: "
        f"{report['dense_joints']} dense joints -> {report['bones']} bones, fit RMSE {rmse:.2f}% of "
        f"the diagonal, {last['operator_seconds']:.0f} s; wrote {out}/demo.blend, demo.glb, demo.png"
    )
    return 0


def _batch_rig():
    if __package__:
        from . import batch_rig
    else:  # run as a script next to batch_rig.py
        sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
        import batch_rig
    return batch_rig


def cmd_rig(args):
    batch_rig = _batch_rig()
    try:
        return batch_rig.run(args)
    except batch_rig.UsageError as error:
        print(f"limber batch rig: {error}", file=sys.stderr)
        return 2


def parser():
    p = argparse.ArgumentParser(prog="limber batch", description="Limber background commands")
    sub = p.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="rig the bundled character from its animation (the main job)")
    demo.add_argument("--out", required=True, help="output folder")
    demo.add_argument("--fixture", required=True,
                      help="animated glTF character (make demo: tests/fixtures/CesiumMan.glb)")
    demo.add_argument("--resolution", type=int, default=256)
    demo.add_argument("--frame", type=int, default=12, help="frame to render")
    demo.set_defaults(func=cmd_demo)
    rig = sub.add_parser("rig", help="rig every animated mesh of a .blend library (resumable)")
    rig.add_argument("in_dir", metavar="IN_DIR", help="folder of .blend files (read only)")
    rig.add_argument("--out", required=True, metavar="OUT_DIR",
                     help="output folder (not inside IN_DIR); keeps manifest.json")
    rig.add_argument("--config", metavar="JSON_FILE", help="rig-from-motion settings (JSON object)")
    rig.add_argument("--seed", type=int, help="random seed of the fit (overrides --config)")
    rig.add_argument("--frame-start", type=int, help="first frame (default: each scene's)")
    rig.add_argument("--frame-end", type=int, help="last frame (default: each scene's)")
    rig.set_defaults(func=cmd_rig)
    return p


def main(argv=None):
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except BatchError as error:
        print(f"limber batch: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    # Under a Blender binary, our arguments follow "--".
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
