"""``batch.py rig IN_DIR --out OUT_DIR``: rig a whole library of .blend files.

The Blender counterpart of ``limber batch rig`` (rustlib/cli/src/batch.rs),
with the same contract:

- every ``.blend`` under IN_DIR (recursive, sorted by relative path; names
  starting with ``.`` are skipped, so are symlinked folders and ``*.blend1``
  backups) is opened, each of its animated meshes (sorted by name: an
  Armature modifier whose armature has an action, shape keys with an action
  or drivers, or a Mesh Cache / Mesh Sequence Cache modifier) is rigged with
  ``limber.rig_from_motion``, and the file is saved as
  ``OUT_DIR/<relative>.blend`` plus ``OUT_DIR/<relative>.report.json``;
- inputs are only read; OUT_DIR must not be IN_DIR or inside it (exit 2);
- every output, and ``OUT_DIR/manifest.json`` after each asset, is written
  atomically (a temporary file in the same folder, then ``os.replace``);
- the manifest (format ``limber-batch-blend-rig-manifest``, version 1)
  records per asset its status (``done`` / ``failed``), the input's size and
  mtime, a hash of the settings, output paths (relative to OUT_DIR), the
  error message of a failure, warnings and seconds. A re-run skips assets
  that are ``done`` with the same input size, mtime and settings and whose
  output still exists; everything else (failed, new, changed) is rigged again;
- a bad asset (unreadable file, no animated mesh, a core error) is recorded
  as failed and the batch goes on; exit status 0 when every asset is done,
  1 when some failed; stdout ends with ``N done, M failed, K skipped``.
"""

import json
import os
import pathlib
import sys
import time

import bpy

MANIFEST = "manifest.json"
FORMAT = "limber-batch-blend-rig-manifest"


class UsageError(Exception):
    """Bad arguments (exit status 2, like the CLI's)."""


def fnv1a(data):
    """64-bit FNV-1a as 16 hex digits (the CLI's settings hash)."""
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"


def _stamp(path):
    st = os.stat(path)
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns}


def _collect(root):
    """Relative paths (tuples of names) of the .blend files under root."""
    found = []
    for dirpath, dirnames, filenames in os.walk(root):  # followlinks=False
        dirnames[:] = [
            d for d in dirnames
            if not d.startswith(".") and not os.path.islink(os.path.join(dirpath, d))
        ]
        rel_dir = pathlib.Path(dirpath).relative_to(root).parts
        for name in filenames:
            if name.startswith(".") or not name.lower().endswith(".blend"):
                continue
            if os.path.isfile(os.path.join(dirpath, name)):
                found.append((*rel_dir, name))
    return sorted(found)


def _write_json_atomic(path, data):
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _load_config(config_path, seed):
    import limber_core

    defaults = limber_core.rig_from_motion_defaults()
    config = dict(defaults)
    if config_path:
        try:
            extra = json.loads(pathlib.Path(config_path).read_text())
        except (OSError, ValueError) as error:
            raise UsageError(f"bad --config {config_path}: {error}") from None
        if not isinstance(extra, dict):
            raise UsageError(f"bad --config {config_path}: not a JSON object")
        unknown = sorted(set(extra) - set(defaults))
        if unknown:
            raise UsageError(f"bad --config {config_path}: unknown settings {unknown}")
        config.update(extra)
    if seed is not None:
        if seed < 0:
            raise UsageError("--seed must be >= 0")
        config["seed"] = int(seed)
    return config


def _is_animated(obj):
    if obj.type != "MESH":
        return False
    for mod in obj.modifiers:
        if mod.type == "ARMATURE" and mod.object is not None:
            anim = mod.object.animation_data
            if anim is not None and anim.action is not None:
                return True
        if mod.type in {"MESH_CACHE", "MESH_SEQUENCE_CACHE"}:
            return True
    keys = obj.data.shape_keys
    if keys is not None and keys.animation_data is not None:
        anim = keys.animation_data
        if anim.action is not None or len(anim.drivers) > 0:
            return True
    return False


def _rig_open_file(args, config):
    """Rigs every animated mesh of the open file; returns (reports, warnings)."""
    context = bpy.context
    if context.mode != "OBJECT" and context.view_layer.objects.active is not None:
        bpy.ops.object.mode_set(mode="OBJECT")
    scene = context.scene
    names = sorted(o.name for o in context.view_layer.objects if _is_animated(o))
    if not names:
        raise RuntimeError("no animated mesh (armature action, shape-key animation or mesh cache)")
    start = scene.frame_start if args.frame_start is None else args.frame_start
    end = scene.frame_end if args.frame_end is None else args.frame_end
    reports, warnings = [], []
    for name in names:
        obj = bpy.data.objects[name]
        for other in context.view_layer.objects:
            other.select_set(False)
        obj.hide_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        try:
            # Every option given: a file's saved Limber-tab settings
            # (scene.limber_rig) must not change what the batch does.
            result = bpy.ops.limber.rig_from_motion(
                source="EXAMPLE", clips="TIMELINE", grounded=True, frame_start=start,
                frame_end=end,
                seed=int(config["seed"]), config_json=json.dumps(config),
            )
        except RuntimeError as error:
            raise RuntimeError(f"'{name}': {str(error).strip()}") from None
        if result != {"FINISHED"}:
            raise RuntimeError(f"'{name}': limber.rig_from_motion returned {result}")
        last = json.loads(context.window_manager["limber_last_report"])
        report = last.get("report", {})
        warnings += [f"'{name}': {w}" for w in report.get("warnings", []) or []]
        reports.append(last)
    return reports, warnings


def _rig_asset(args, config, config_hash, in_path, out_dir, output_rel, report_rel):
    started = time.perf_counter()
    output = out_dir / output_rel
    report_path = out_dir / report_rel
    tmp = output.with_name(f".{output.name}.tmp-{os.getpid()}.blend")
    entry = {"config_hash": config_hash, "output": None, "report": None, "error": None,
             "warnings": []}
    try:
        # Taken before reading, so an input edited during the rig is redone next time.
        entry["input"] = _stamp(in_path)
        output.parent.mkdir(parents=True, exist_ok=True)
        try:
            bpy.ops.wm.open_mainfile(filepath=str(in_path), load_ui=False)
        except RuntimeError as error:
            raise RuntimeError(f"cannot open: {str(error).strip()}") from None
        reports, warnings = _rig_open_file(args, config)
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, check_existing=False)
        _write_json_atomic(report_path, {"input": str(in_path), "rigged": reports})
        os.replace(tmp, output)
        entry.update(status="done", output=output_rel, report=report_rel, warnings=warnings)
    except Exception as error:  # noqa: BLE001 - recorded, the batch goes on
        entry.setdefault("input", {"size": 0, "mtime_ns": 0})
        # Outputs of an earlier version of this asset are stale now.
        for stale in (output, report_path):
            try:
                stale.unlink()
            except OSError:
                pass
        entry.update(status="failed", error=str(error).strip() or type(error).__name__)
    finally:
        for leftover in (tmp, tmp.with_name(tmp.name + "@")):
            if leftover.exists():
                leftover.unlink()
    entry["seconds"] = time.perf_counter() - started
    return entry


def _resolve(path):
    """Absolute, symlink-free form of a path that need not exist yet."""
    return pathlib.Path(os.path.realpath(os.path.abspath(path)))


def run(args):
    """The ``rig`` command; returns the exit status."""
    package = __package__ or ""
    if package and package not in bpy.context.preferences.addons:
        import addon_utils

        addon_utils.enable(package, default_set=True)
    if not hasattr(bpy.types, "LIMBER_OT_rig_from_motion"):
        raise UsageError(
            "the Limber extension is not enabled; run through .ci/with_extension.py or enable it"
        )
    in_dir = pathlib.Path(args.in_dir)
    if not in_dir.is_dir():
        raise UsageError(f"{in_dir}: rig needs a folder as IN_DIR")
    in_dir = _resolve(in_dir)
    out_resolved = _resolve(args.out)
    if out_resolved == in_dir or in_dir in out_resolved.parents:
        raise UsageError(
            f"OUT_DIR {args.out} is IN_DIR or inside it; batch rig never writes into its input library"
        )
    if (args.frame_start is None) != (args.frame_end is None):
        raise UsageError("give both --frame-start and --frame-end, or neither")
    if args.frame_start is not None and args.frame_end <= args.frame_start:
        raise UsageError("--frame-end must be after --frame-start")
    config = _load_config(args.config, args.seed)
    settings = {"config": config, "frame_start": args.frame_start, "frame_end": args.frame_end,
                "grounded": True}
    config_hash = fnv1a(json.dumps(settings, sort_keys=True, separators=(",", ":")).encode())

    rels = _collect(in_dir)
    out_resolved.mkdir(parents=True, exist_ok=True)
    out_dir = out_resolved.resolve()
    manifest_path = out_dir / MANIFEST
    if manifest_path.exists():
        try:
            manifest = json.loads(manifest_path.read_text())
        except ValueError as error:
            raise UsageError(f"{manifest_path}: unreadable ({error}); remove it") from None
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise UsageError(
                f"{manifest_path}: not a .blend batch rig manifest; remove it or pick another OUT_DIR"
            )
        manifest.setdefault("assets", {})
    else:
        manifest = {"format": FORMAT, "version": 1, "assets": {}}

    todo, skipped = [], 0
    for rel in rels:
        key = "/".join(rel)
        output_rel = key
        report_rel = key[: -len(".blend")] + ".report.json"
        in_path = in_dir.joinpath(*rel)
        old = manifest["assets"].get(key)
        try:
            unchanged = (
                old is not None and old.get("status") == "done"
                and old.get("input") == _stamp(in_path)
                and old.get("config_hash") == config_hash
                and (out_dir / output_rel).is_file()
            )
        except OSError:
            unchanged = False
        if unchanged:
            skipped += 1
        else:
            todo.append((key, in_path, output_rel, report_rel))

    done = failed = 0
    for index, (key, in_path, output_rel, report_rel) in enumerate(todo, 1):
        if _resolve(out_dir / output_rel).is_relative_to(in_dir):  # a symlinked folder in OUT_DIR
            entry = {"status": "failed", "input": _stamp(in_path), "config_hash": config_hash,
                     "output": None, "report": None, "warnings": [], "seconds": 0.0,
                     "error": f"its output {output_rel} would land inside IN_DIR"}
        else:
            entry = _rig_asset(args, config, config_hash, in_path, out_dir, output_rel, report_rel)
        if entry["status"] == "done":
            done += 1
            print(f"limber: [{index}/{len(todo)}] {key}: done in {entry['seconds']:.1f} s",
                  file=sys.stderr)
        else:
            failed += 1
            print(f"limber: [{index}/{len(todo)}] {key}: failed: {entry['error']}", file=sys.stderr)
        manifest["assets"][key] = entry
        _write_json_atomic(manifest_path, manifest)
    # Written even when there was nothing to do, so the manifest always exists.
    _write_json_atomic(manifest_path, manifest)
    print(f"{done} done, {failed} failed, {skipped} skipped")
    return 1 if failed else 0
