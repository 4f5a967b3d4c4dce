"""``limber.reconstruct_from_model_sheet`` and ``limber.model_sheet_preview``.

Reconstruction (paper 003): the active mesh is the base mesh; the drawings
of a model sheet (one per yaw, DESIGN.md section 3's yaw convention) and
optional decal masks go to ``limber_core.model_sheet``, which fits a camera
per view, deforms the mesh to the drawings (Sec. 5), labels its faces with
the sheet's palette (Sec. 6.1) and lifts decals to coloured points (Sec. 6.2).

Write-back follows the rig operator's convention: the source object is left
as it was and the result goes onto a bare copy (``<name>_limber``, see
``result_copy``). Reading the drawings, the core's inputs, the result's
payload and its write-back (what the copy gets) live in ``model_sheet_io``;
this module holds the operators, their properties and the panel's settings.
"""

import os

import bpy

from .. import jobs, layered_render, model_sheet_io, native, result_copy
from ..model_sheet_io import DEFAULT_DECAL_RADIUS_PX, SheetInputError

# --------------------------------------------------------------- operators


class LIMBER_PG_sheet_view_name(bpy.types.PropertyGroup):
    """One drawing for the operator (scripts): {"name": Image datablock name, "yaw": degrees}."""

    yaw: bpy.props.FloatProperty(name="Yaw", description="Turn of the view about +Z in degrees (0: front, 90: the character's left)")


class LIMBER_PG_sheet_decal_name(bpy.types.PropertyGroup):
    """One decal mask for the operator: {"name": Image datablock name, "view": index}."""

    view: bpy.props.IntProperty(name="View", description="Index of the view the decal is drawn in", min=0)


class LIMBER_PG_sheet_view(bpy.types.PropertyGroup):
    """One drawing in the panel's list."""

    image: bpy.props.PointerProperty(name="Image", type=bpy.types.Image)
    yaw: bpy.props.FloatProperty(name="Yaw", description="Turn of the view about +Z in degrees (0: front, 90: the character's left)")


class LIMBER_PG_sheet_decal(bpy.types.PropertyGroup):
    image: bpy.props.PointerProperty(name="Mask", type=bpy.types.Image)
    view: bpy.props.IntProperty(name="View", description="Index of the view the decal is drawn in", min=0)


_SOURCES = [
    ("FOLDER", "Folder", "A folder with sheet.json and its view_*.png drawings"),
    ("IMAGES", "Images", "Image datablocks, one yaw each"),
]


class LIMBER_PG_sheet_settings(bpy.types.PropertyGroup):
    """The panel's model-sheet inputs (scene.limber_sheet)."""

    source: bpy.props.EnumProperty(name="Drawings", items=_SOURCES, default="FOLDER")
    folder: bpy.props.StringProperty(name="Sheet Folder", subtype="DIR_PATH")
    views: bpy.props.CollectionProperty(type=LIMBER_PG_sheet_view)
    active_view: bpy.props.IntProperty()
    decals: bpy.props.CollectionProperty(type=LIMBER_PG_sheet_decal)
    active_decal: bpy.props.IntProperty()
    seed: bpy.props.IntProperty(name="Seed", default=0, min=0)
    config_json: bpy.props.StringProperty(name="Advanced Config", description="Extra model-sheet settings as a JSON object")
    line_thickness: bpy.props.FloatProperty(name="Line Thickness", default=1.5, min=0.1, max=20.0, description="Preview line width in pixels")
    preview_path: bpy.props.StringProperty(name="Preview File", subtype="FILE_PATH", default="//limber_sheet_preview.png")


class LIMBER_OT_reconstruct_from_model_sheet(jobs.LimberJobOperator, bpy.types.Operator):
    """Fit the active mesh to a model sheet's drawings (cameras, deformation,
    palette colours, decals) and write the result onto a copy of the mesh"""

    bl_idname = "limber.reconstruct_from_model_sheet"
    bl_label = "Reconstruct From Model Sheet"
    # One undo step for the result; no REGISTER, so no Adjust Last Operation
    # panel re-running the fit synchronously. The inputs are the scene's
    # Model Sheet settings (the panel's) unless the call gives its own:
    # use_scene_settings given decides; else a call giving any of folder,
    # views, decals, seed or config_json runs with the call's (all of them),
    # one giving none with the scene's. SKIP_SAVE: nothing is remembered
    # from the last run.
    bl_options = {"UNDO"}

    use_scene_settings: bpy.props.BoolProperty(
        name="Use Panel Settings",
        description="Take drawings, decals, seed and config from the scene's Model Sheet panel",
        default=False,
        options={"HIDDEN", "SKIP_SAVE"},
    )
    folder: bpy.props.StringProperty(name="Sheet Folder", subtype="DIR_PATH", description="Folder with sheet.json and its drawings (empty: use Views)", options={"SKIP_SAVE"})
    views: bpy.props.CollectionProperty(type=LIMBER_PG_sheet_view_name, options={"SKIP_SAVE"})
    decals: bpy.props.CollectionProperty(type=LIMBER_PG_sheet_decal_name, options={"SKIP_SAVE"})
    seed: bpy.props.IntProperty(name="Seed", description="Random seed of the fit", default=0, min=0, options={"SKIP_SAVE"})
    decal_radius_px: bpy.props.FloatProperty(
        name="Decal Radius", description="Decal point radius in pixels of the first view",
        default=DEFAULT_DECAL_RADIUS_PX, min=0.05, options={"SKIP_SAVE"},
    )
    config_json: bpy.props.StringProperty(
        name="Advanced Config", description="Extra model-sheet settings as a JSON object (overrides seed)",
        default="", options={"SKIP_SAVE"},
    )

    @classmethod
    def poll(cls, context):
        problem = native.problem()
        if problem:
            cls.poll_message_set(problem)
            return False
        if context.mode != "OBJECT":
            cls.poll_message_set("Reconstruct From Model Sheet runs in Object Mode")
            return False
        return True

    def uses_scene_settings(self):
        """Whether this run takes its inputs from ``scene.limber_sheet`` (the
        rule above)."""
        given = self.properties.is_property_set
        if given("use_scene_settings"):
            return bool(self.use_scene_settings)
        return not any(given(name) for name in ("folder", "views", "decals", "seed", "config_json"))

    def _inputs(self, context):
        """(folder, [(image, yaw)], [(image, view)], seed, config_json)."""
        if self.uses_scene_settings():
            settings = context.scene.limber_sheet
            folder = settings.folder if settings.source == "FOLDER" else ""
            views = [(v.image, v.yaw) for v in settings.views] if settings.source == "IMAGES" else []
            decals = [(d.image, d.view) for d in settings.decals] if settings.source == "IMAGES" else []
            return folder, views, decals, settings.seed, settings.config_json
        images = bpy.data.images
        views = []
        for position, view in enumerate(self.views):
            if view.name not in images:
                raise SheetInputError(f"view {position}: no image named '{view.name}'")
            views.append((images[view.name], view.yaw))
        decals = []
        for position, decal in enumerate(self.decals):
            if decal.name not in images:
                raise SheetInputError(f"decal {position}: no image named '{decal.name}'")
            decals.append((images[decal.name], decal.view))
        return self.folder, views, decals, self.seed, self.config_json

    def prepare(self, context):
        obj = context.active_object
        if obj is None or obj.type != "MESH":
            raise SheetInputError("select the base mesh (a mesh object) first")
        folder, view_items, decal_items, seed, config_json = self._inputs(context)
        views, decals, config = model_sheet_io.load_sheet(
            folder, view_items, decal_items, seed, config_json
        )
        mesh_data = model_sheet_io.read_base_mesh(obj, context.evaluated_depsgraph_get())
        self.source_guard = result_copy.SourceGuard(obj)
        self._rest = mesh_data["positions"]
        self._tri_polygon = model_sheet_io.triangle_polygons(obj.data, mesh_data["tri_loops"])
        self._view_sources = model_sheet_io.writeback_sources(views)
        return model_sheet_io.core_inputs(obj.data, mesh_data, views, decals, config)

    def compute(self, inputs, job):
        return native.core().model_sheet(job=job, **inputs)

    def finish(self, context, result):
        def write(target):
            return model_sheet_io.write_sheet_result(
                context, target, self._tri_polygon, result, self._view_sources, self.decal_radius_px
            )

        source, target, _ = result_copy.write_onto_copy(
            context, self.source_guard, self._rest, write, result.get("report", {}),
            error=SheetInputError,
        )
        return (
            f"Limber fitted '{source.name}' to {len(self._view_sources)} drawings as '{target.name}': "
            f"{len(result['palette'])} palette colours, {len(result['decal_points'])} decal points"
        )


class LIMBER_OT_model_sheet_preview(bpy.types.Operator):
    """Render every drawing's view of the selected reconstruction through its
    fitted camera (flat colours, Freestyle lines, decals) and save a sheet:
    drawings above, renders below"""

    bl_idname = "limber.model_sheet_preview"
    bl_label = "Preview Model Sheet"
    bl_options = {"REGISTER"}

    filepath: bpy.props.StringProperty(name="Output", subtype="FILE_PATH", default="//limber_sheet_preview.png")
    line_thickness: bpy.props.FloatProperty(name="Line Thickness", default=1.5, min=0.1, max=20.0)
    samples: bpy.props.IntProperty(
        name="Samples", description="Cycles samples per pixel (flat colours only need anti-aliasing)",
        default=4, min=1, max=4096,
    )
    use_scene_settings: bpy.props.BoolProperty(default=False, options={"HIDDEN", "SKIP_SAVE"})

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "MESH" and context.mode == "OBJECT"

    def execute(self, context):
        path, thickness = self.filepath, self.line_thickness
        if self.use_scene_settings:
            settings = context.scene.limber_sheet
            path, thickness = settings.preview_path, settings.line_thickness
        path = bpy.path.abspath(path)
        if not path or path.startswith("//") or os.path.isdir(path):
            self.report({"ERROR"}, "Limber: choose a preview file path (save the .blend first for // paths)")
            return {"CANCELLED"}
        try:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            image, _ = layered_render.preview_sheet(
                context, context.active_object, path, thickness, self.samples
            )
        except (layered_render.RenderError, OSError) as error:
            self.report({"ERROR"}, f"Limber: {error}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Limber: sheet preview saved to '{path}' (image '{image.name}')")
        return {"FINISHED"}


class LIMBER_OT_sheet_list_edit(bpy.types.Operator):
    """Add or remove a row of the Model Sheet panel's views or decals"""

    bl_idname = "limber.sheet_list_edit"
    bl_label = "Edit Model Sheet List"
    bl_options = {"REGISTER", "UNDO", "INTERNAL"}

    which: bpy.props.EnumProperty(items=[("VIEWS", "Views", ""), ("DECALS", "Decals", "")])
    action: bpy.props.EnumProperty(items=[("ADD", "Add", ""), ("REMOVE", "Remove", "")])

    def execute(self, context):
        settings = context.scene.limber_sheet
        items = settings.views if self.which == "VIEWS" else settings.decals
        index_name = "active_view" if self.which == "VIEWS" else "active_decal"
        if self.action == "ADD":
            item = items.add()
            if self.which == "VIEWS":
                item.yaw = 90.0 * (len(items) - 1) % 360.0  # front, left, back, right
            setattr(settings, index_name, len(items) - 1)
        elif len(items):
            index = min(max(getattr(settings, index_name), 0), len(items) - 1)
            items.remove(index)
            setattr(settings, index_name, max(index - 1, 0))
        return {"FINISHED"}


property_groups = (
    LIMBER_PG_sheet_view_name,
    LIMBER_PG_sheet_decal_name,
    LIMBER_PG_sheet_view,
    LIMBER_PG_sheet_decal,
    LIMBER_PG_sheet_settings,
)
classes = property_groups + (
    LIMBER_OT_reconstruct_from_model_sheet, LIMBER_OT_model_sheet_preview, LIMBER_OT_sheet_list_edit
)


def register_scene_settings():
    bpy.types.Scene.limber_sheet = bpy.props.PointerProperty(type=LIMBER_PG_sheet_settings)


def unregister_scene_settings():
    del bpy.types.Scene.limber_sheet
