"""Writing a job's result onto a copy of its source object.

Every Limber operator leaves the selected object as it was and writes what
the core made onto a bare copy next to it (``<name>_limber``). This module
is that convention, shared by the operators:

- `unique_name`: a free datablock name (``base``, ``base.001``, ...);
- `name_payload`: free names for every datablock a ``scene_write`` payload
  creates (armature, actions, point clouds), derived from the copy's name;
- `bare_copy`: the copy itself, with the core's positions;
- `SourceGuard`: what a job remembers of its source when it starts, checked
  before writing back so a source deleted, replaced or edited while the job
  ran is reported instead of written onto (`SourceGuards`: the same for a
  job of several sources);
- `write_onto_copy`: the whole write-back (check the source, copy, write,
  select, record the report), all or nothing: when writing fails the copy
  is removed again; `write_onto_copies` the same for several sources, one
  copy each.
"""

import hashlib
import json

import bpy
import numpy as np

# Where the last job's result is recorded (the Last Run panel shows it;
# background scripts read it back as JSON).
LAST_REPORT = "limber_last_report"


def unique_name(collection, base):
    """`base`, or `base.001`, ... : the first name `collection` does not hold."""
    if collection.get(base) is None:
        return base
    for index in range(1, 10_000):
        name = f"{base}.{index:03d}"
        if collection.get(name) is None:
            return name
    raise ValueError(f"no free name for '{base}'")


def name_payload(payload, target):
    """Gives every datablock the payload creates a free name derived from the
    target's, so running twice never collides with the first result."""
    data = bpy.data
    if "armature" in payload:
        base = unique_name(data.objects, f"{target.name}_rig")
        payload["armature"]["name"] = unique_name(data.armatures, base)
    for action in payload.get("actions", []):
        action["name"] = unique_name(data.actions, f"{action['name']}_limber")
    animation = payload.get("shape_keys", {}).get("animation")
    if animation is not None:
        animation["name"] = unique_name(data.actions, f"{animation['name']}_limber")
    for cloud in payload.get("point_clouds", []):
        cloud["name"] = unique_name(data.objects, f"{target.name}_surface")
    return payload


def bare_copy(context, source, positions, matrix_world=None):
    """A bare copy of `source` (materials and UVs kept; no modifiers, vertex
    groups, shape keys, parent or animation) with the core's `positions`
    (f32[V,3], object space), linked to the source's collections, at the
    source's world matrix or at `matrix_world` (a mathutils.Matrix) when
    given."""
    mesh = source.data.copy()
    mesh.name = unique_name(bpy.data.meshes, f"{source.data.name}_limber")
    obj = bpy.data.objects.new(unique_name(bpy.data.objects, f"{source.name}_limber"), mesh)
    try:
        if mesh.shape_keys is not None:
            obj.shape_key_clear()
        obj.vertex_groups.clear()
        obj.modifiers.clear()
        obj.animation_data_clear()
        mesh.animation_data_clear()
        mesh.vertices.foreach_set("co", np.ascontiguousarray(positions, np.float32).reshape(-1))
        mesh.update()
        obj.matrix_world = (source.matrix_world if matrix_world is None else matrix_world).copy()
        collections = source.users_collection or (context.scene.collection,)
        for collection in collections:
            collection.objects.link(obj)
    except Exception:
        remove_copy(obj)
        raise
    return obj


def remove_copy(obj):
    """Removes a copy made by `bare_copy` and its mesh."""
    mesh = obj.data
    bpy.data.objects.remove(obj, do_unlink=True)
    bpy.data.meshes.remove(mesh)


def mesh_signature(mesh):
    """(vertices, edges, corners, faces, digest) of a mesh datablock: its
    element counts and a BLAKE2b digest of every vertex position as stored
    (one ``foreach_get``, a few ms per million vertices). Equal signatures:
    the geometry a job read from the mesh is still there."""
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    digest = hashlib.blake2b(co.tobytes(), digest_size=16).hexdigest()
    return (len(mesh.vertices), len(mesh.edges), len(mesh.loops), len(mesh.polygons), digest)


class SourceGuard:
    """The source object of a running job, as it was when the job read it.

    Remembers the object's name, its ``session_uid`` (unique in a Blender
    session, never reused, kept across undo: a new object given the old
    one's name is another object), its mesh datablock's ``session_uid`` and
    `mesh_signature`. Holds no bpy reference (one would dangle once the
    object is deleted or an undo reloads the file).

    `lost()` is the cheap check the job runtime polls while the worker runs:
    None while an object with that uid exists, else the reason.
    `check(error)` is the full check before writing back: it returns the
    source object, found by uid (so a rename meanwhile is harmless), or
    raises `error` saying what happened: deleted, replaced by another object
    of that name, given another mesh, its mesh edited (other element counts
    or positions), or in Edit Mode (its mesh data would be stale).
    """

    def __init__(self, obj):
        self.name = obj.name
        self.uid = obj.session_uid
        self.mesh_uid = obj.data.session_uid if obj.data is not None else None
        self.signature = mesh_signature(obj.data) if obj.type == "MESH" else None

    def _find(self):
        obj = bpy.data.objects.get(self.name)
        if obj is not None and obj.session_uid == self.uid:
            return obj
        for candidate in bpy.data.objects:  # renamed meanwhile
            if candidate.session_uid == self.uid:
                return candidate
        return None

    def lost(self):
        """None while the source object exists, else why the job cannot write."""
        if self._find() is not None:
            return None
        if bpy.data.objects.get(self.name) is not None:
            return f"the source object '{self.name}' was replaced by another object of that name"
        return f"the source object '{self.name}' was deleted"

    def check(self, error=ValueError):
        """The source object, unchanged since the job read it; else raises `error`."""
        obj = self._find()
        if obj is None:
            raise error(f"{self.lost()} while the job ran; nothing was written")
        if obj.mode == "EDIT":
            raise error(
                f"the source object '{obj.name}' is in Edit Mode; nothing was written "
                "(leave Edit Mode and run the job again)"
            )
        mesh_uid = obj.data.session_uid if obj.data is not None else None
        if mesh_uid != self.mesh_uid:
            raise error(
                f"the source object '{obj.name}' was given another mesh while the job ran; "
                "nothing was written (run the job again)"
            )
        if self.signature is not None and mesh_signature(obj.data) != self.signature:
            raise error(
                f"the source object '{obj.name}' was edited while the job ran; nothing was "
                "written (run the job again on the edited mesh)"
            )
        return obj


class SourceGuards:
    """The sources of a job that reads several objects: a `SourceGuard` of
    each, in order. `lost()` is the first lost source's reason (None while
    all exist), `check(error)` the list of source objects, each checked by
    `SourceGuard.check`."""

    def __init__(self, objects):
        self.guards = [SourceGuard(obj) for obj in objects]

    def lost(self):
        for guard in self.guards:
            reason = guard.lost()
            if reason is not None:
                return reason
        return None

    def check(self, error=ValueError):
        return [guard.check(error) for guard in self.guards]


def write_onto_copy(context, source, positions, write, report, error=ValueError):
    """Writes a result onto a bare copy of the job's source object.

    `source` is the job's `SourceGuard` (checked first with
    ``SourceGuard.check(error)``: a source deleted, replaced or edited while
    the job ran raises `error` and nothing is written), or, for older
    callers, the source's name (then only its existence is checked).

    `write(target)` writes the result onto the copy (one
    ``scene_write.write_character`` call, itself all or nothing) and returns
    its dict of created names. If it raises, the copy is removed and the
    error propagates, so the scene is as it was. Afterwards the copy is the
    only selected object and the active one, and `report` (the core's
    report dict) is recorded under ``window_manager[LAST_REPORT]`` as
    {"object", "source", "created", "report"}. `error` is the exception
    class raised when the source was removed or changed while the job ran.

    Returns (source, target, created).
    """
    if isinstance(source, SourceGuard):
        source = source.check(error)
    else:
        name, source = source, bpy.data.objects.get(source)
        if source is None:
            raise error(f"the source object '{name}' was removed meanwhile")
    target = bare_copy(context, source, positions)
    try:
        created = write(target)
    except Exception:
        remove_copy(target)
        raise
    for obj in context.view_layer.objects:
        obj.select_set(False)
    target.select_set(True)
    context.view_layer.objects.active = target
    context.window_manager[LAST_REPORT] = json.dumps(
        {"object": target.name, "source": source.name, "created": created, "report": report},
        default=str,
    )
    return source, target, created


def write_onto_copies(context, sources, positions, write, report, matrices=None, record=None,
                      error=ValueError):
    """Writes one result onto bare copies of several source objects.

    `sources` is the job's `SourceGuards` (checked first: a source deleted,
    replaced or edited while the job ran raises `error` and nothing is
    written); `positions` the copies' f32[V,3] object-space positions, one
    per source; `matrices` their world matrices (mathutils.Matrix; default
    each source's own). `write(copies)` writes the result onto the copies
    and returns its dict of created names; if it raises, every copy is
    removed and the error propagates. Afterwards the copies are the selected
    objects, the first one active, and the report is recorded under
    ``window_manager[LAST_REPORT]`` as {"object", "source" (the first copy
    and its source), "objects", "sources" (all, in order), "created",
    "report"} plus the items of `record`.

    Returns (sources, copies, created).
    """
    objects = sources.check(error)
    matrices = matrices or [None] * len(objects)
    copies = []
    try:
        for source, points, matrix in zip(objects, positions, matrices):
            copies.append(bare_copy(context, source, points, matrix))
        created = write(copies)
    except Exception:
        for copy in reversed(copies):
            remove_copy(copy)
        raise
    for obj in context.view_layer.objects:
        obj.select_set(False)
    for copy in copies:
        copy.select_set(True)
    context.view_layer.objects.active = copies[0]
    context.window_manager[LAST_REPORT] = json.dumps(
        {
            "object": copies[0].name,
            "source": objects[0].name,
            "objects": [copy.name for copy in copies],
            "sources": [source.name for source in objects],
            "created": created,
            "report": report,
            **(record or {}),
        },
        default=str,
    )
    return objects, copies, created
