"""Layered rendering of a model-sheet reconstruction (paper 003, Sec. 6.3).

The paper composes three layers the way a model sheet is drawn:

- colour: the mesh with flat diffuse colours, no shading or lighting -- here
  an emission-only material reading the CORNER colour attribute
  ``limber_palette_colour`` (`flat_colour_material`), rendered with the
  Standard view transform so a palette colour comes out as itself;
- lines: silhouettes and contours from the geometry plus the colour-part
  boundaries -- here Freestyle on Cycles with one line set selecting
  silhouette, border, contour, external contour and edge marks (the palette
  boundaries are written as Freestyle edge marks), black lines of a given
  thickness in pixels (`freestyle_line_set`);
- decals: point clouds whose points take the visibility of their nearest
  triangle -- here each decal point is a small emissive sphere centred on the
  surface: where the surface is seen, the half sphere above it is seen; where
  the surface is hidden, the mesh in front hides the sphere too
  (`decal_material`, radius chosen by the caller).

The paper's image-space warps are not applied when rendering (Sec. 6.3: they
only absorb hand-drawing distortions). `preview_sheet` renders every input
view through its fitted camera and composes a sheet image, drawing above and
render below, saving and restoring the user's render settings even on error
(`RenderSettings`).

Pixels here are f32[H,W,4] sRGB with straight alpha, row 0 at the top (the
project's image convention and the core's model-sheet input).
"""

import os
import tempfile

import bpy
import numpy as np

PALETTE_ATTRIBUTE = "limber_palette_colour"
DECAL_ATTRIBUTE = "Color"  # scene_write names a point cloud's colours so
LINE_SET_NAME = "Limber Sheet Lines"
CAMERA_DRAWING_FILE = "limber_drawing"  # custom property: absolute path of the view's drawing
CAMERA_DRAWING_IMAGE = "limber_drawing_image"  # or: name of an Image datablock
CAMERA_VIEW_INDEX = "limber_view"
SHEET_CAMERAS = "limber_sheet_cameras"  # result object: collection of its fitted cameras
SHEET_DECALS = "limber_sheet_decals"  # result object: its decal point-cloud object


class RenderError(RuntimeError):
    """A preview that cannot be rendered; the message says how to fix it."""


# --------------------------------------------------------------- colour maths


def srgb_to_linear(values):
    values = np.asarray(values, dtype=np.float32)
    return np.where(values <= 0.04045, values / 12.92, ((values + 0.055) / 1.055) ** 2.4).astype(
        np.float32
    )


def linear_to_srgb(values):
    values = np.clip(np.asarray(values, dtype=np.float32), 0.0, None)
    return np.where(
        values <= 0.0031308, values * 12.92, 1.055 * np.power(values, 1.0 / 2.4) - 0.055
    ).astype(np.float32)


def image_pixels_srgb(image):
    """An Image datablock's pixels as f32[H,W,4] sRGB, straight alpha, row 0 on top.

    Byte images (8-bit PNG / JPEG) hold their file's values, which are sRGB
    for colour images; float images (16-bit PNG, EXR) hold scene-linear,
    premultiplied values, which are un-premultiplied and encoded as sRGB.
    """
    width, height = image.size
    if width == 0 or height == 0:
        raise RenderError(f"image '{image.name}' has no pixels (missing or unreadable file?)")
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    pixels = pixels.reshape(height, width, 4)[::-1].copy()
    if image.is_float:
        alpha = pixels[..., 3:4]
        rgb = np.where(alpha > 0.0, pixels[..., :3] / np.maximum(alpha, 1e-8), 0.0)
        if not image.colorspace_settings.is_data:
            rgb = linear_to_srgb(rgb)
        pixels[..., :3] = rgb
    return np.ascontiguousarray(np.clip(pixels, 0.0, 1.0), dtype=np.float32)


def load_image_file_srgb(path):
    """A PNG / JPEG / EXR file as f32[H,W,4] sRGB straight alpha (see image_pixels_srgb)."""
    if not os.path.isfile(path):
        raise RenderError(f"'{path}' does not exist")
    try:
        image = bpy.data.images.load(path, check_existing=False)
    except RuntimeError as error:
        raise RenderError(f"cannot read '{path}': {error}") from error
    try:
        return image_pixels_srgb(image)
    finally:
        bpy.data.images.remove(image)


# ------------------------------------------------------------------ materials


def emission_material(name, attribute_name, attribute_type="GEOMETRY"):
    """A material that shows `attribute_name` (a colour attribute) as its
    colour: Attribute -> Emission (strength 1) -> output. Emission ignores
    lights and shadows, so the render is the albedo-like flat layer of
    Sec. 6.3. Returns the new material (named `name`, or `name.001`...)."""
    material = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True  # always on (and deprecated) from 5.0
    tree = material.node_tree
    tree.nodes.clear()
    attribute = tree.nodes.new("ShaderNodeAttribute")
    attribute.attribute_type = attribute_type
    attribute.attribute_name = attribute_name
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(attribute.outputs["Color"], emission.inputs["Color"])
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    return material


def flat_colour_material(name="Limber Sheet Flat"):
    """The colour layer: the palette colour attribute, unlit."""
    return emission_material(name, PALETTE_ATTRIBUTE)


def decal_material(name="Limber Sheet Decal"):
    """The decal layer: each point's colour attribute, unlit."""
    return emission_material(name, DECAL_ATTRIBUTE)


# ---------------------------------------------------------------- render state


class RenderSettings:
    """Saves what a preview changes (engine, resolution, samples, colour
    management, Freestyle flags and line sets, output format and path, scene
    camera, compositing, objects' render visibility) and puts it back.

    Use as a context manager: the restore runs on success and on error.
    """

    def __init__(self, scene, view_layer):
        self.scene = scene
        self.view_layer = view_layer

    def __enter__(self):
        scene, render = self.scene, self.scene.render
        self._render = {
            name: getattr(render, name)
            for name in (
                "engine", "resolution_x", "resolution_y", "resolution_percentage",
                "film_transparent", "use_freestyle", "line_thickness_mode", "line_thickness",
                "filepath", "use_compositing", "use_sequencer", "pixel_aspect_x", "pixel_aspect_y",
            )
        }
        image = render.image_settings
        self._image = {n: getattr(image, n) for n in ("file_format", "color_mode", "color_depth")}
        view = scene.view_settings
        self._view = {n: getattr(view, n) for n in ("view_transform", "look", "exposure", "gamma")}
        self._cycles = {
            n: getattr(scene.cycles, n)
            for n in ("samples", "use_denoising", "device", "max_bounces", "use_adaptive_sampling")
        }
        self._camera = scene.camera
        settings = self.view_layer.freestyle_settings
        self._freestyle = (self.view_layer.use_freestyle, settings.mode)
        self._line_sets = [(ls.name, ls.show_render) for ls in settings.linesets]
        self._line_styles = {style.as_pointer() for style in bpy.data.linestyles}
        self._hidden = [(obj, obj.hide_render) for obj in scene.objects]
        return self

    def __exit__(self, *exc):
        scene, render = self.scene, self.scene.render
        # The engine first: engine-specific settings below belong to it.
        for name, value in self._render.items():
            setattr(render, name, value)
        for name, value in self._image.items():
            setattr(render.image_settings, name, value)
        for name, value in self._view.items():
            setattr(scene.view_settings, name, value)
        for name, value in self._cycles.items():
            setattr(scene.cycles, name, value)
        scene.camera = self._camera
        settings = self.view_layer.freestyle_settings
        self.view_layer.use_freestyle, settings.mode = self._freestyle
        kept = dict(self._line_sets)
        for line_set in list(settings.linesets):
            if line_set.name in kept:
                line_set.show_render = kept[line_set.name]
            else:  # ours
                settings.linesets.remove(line_set)
        for style in list(bpy.data.linestyles):
            if style.as_pointer() not in self._line_styles:  # made during the preview
                bpy.data.linestyles.remove(style)
        for obj, hidden in self._hidden:
            obj.hide_render = hidden
        return False


def freestyle_line_set(scene, view_layer, thickness_px):
    """Turns Freestyle on with one line set of black lines `thickness_px`
    wide on silhouettes, borders, contours, external contours and marked
    edges (the palette boundaries), visible lines only; other line sets are
    switched off for the render. Returns the line set."""
    if not thickness_px > 0.0:
        raise RenderError(f"line thickness must be positive, got {thickness_px}")
    render = scene.render
    render.use_freestyle = True
    render.line_thickness_mode = "ABSOLUTE"
    render.line_thickness = 1.0
    view_layer.use_freestyle = True
    settings = view_layer.freestyle_settings
    settings.mode = "EDITOR"
    for line_set in settings.linesets:
        line_set.show_render = False
    line_set = settings.linesets.new(LINE_SET_NAME)
    line_set.show_render = True
    line_set.select_by_visibility = True
    line_set.visibility = "VISIBLE"
    line_set.select_by_edge_types = True
    line_set.select_by_collection = False
    line_set.select_by_face_marks = False
    line_set.edge_type_combination = "OR"
    line_set.edge_type_negation = "INCLUSIVE"
    for flag in ("silhouette", "border", "contour", "external_contour", "edge_mark"):
        setattr(line_set, f"select_{flag}", True)
    for flag in ("crease", "ridge_valley", "suggestive_contour", "material_boundary"):
        setattr(line_set, f"select_{flag}", False)
    # After factory settings a new line set has no style (BLENDER_NOTES).
    style = bpy.data.linestyles.new(LINE_SET_NAME)
    style.color = (0.0, 0.0, 0.0)
    style.alpha = 1.0
    style.thickness = float(thickness_px)
    style.thickness_position = "CENTER"
    line_set.linestyle = style
    return line_set


def render_camera(context, camera_obj, resolution, path):
    """Renders the scene through `camera_obj` at `resolution` (w, h) into the
    PNG `path` and returns its pixels (f32[H,W,4] sRGB straight alpha).
    The caller has set up the scene (see `preview_sheet`)."""
    scene = context.scene
    render = scene.render
    render.resolution_x, render.resolution_y = int(resolution[0]), int(resolution[1])
    render.resolution_percentage = 100
    render.pixel_aspect_x = render.pixel_aspect_y = 1.0
    scene.camera = camera_obj
    render.filepath = path
    result = bpy.ops.render.render(write_still=True, scene=scene.name)
    if "FINISHED" not in result or not os.path.isfile(path):
        raise RenderError(f"rendering through '{camera_obj.name}' wrote no image at '{path}'")
    return load_image_file_srgb(path)


# --------------------------------------------------------------- composition


def over_white(pixels):
    """Straight-alpha sRGB RGBA over a white page, opaque RGBA out (composited
    in sRGB, as a page of drawings is)."""
    alpha = pixels[..., 3:4]
    out = np.empty_like(pixels)
    out[..., :3] = pixels[..., :3] * alpha + (1.0 - alpha)
    out[..., 3] = 1.0
    return out


def compose_sheet(drawings, renders):
    """One image: view k's drawing in column k of the top row, its render
    below it. All images share one size; returns f32[2H, K*W, 4] sRGB opaque."""
    if not drawings or len(drawings) != len(renders):
        raise RenderError(
            f"compose_sheet: {len(drawings)} drawings and {len(renders)} renders; give one render per drawing"
        )
    height, width = drawings[0].shape[:2]
    for index, image in enumerate(list(drawings) + list(renders)):
        if image.shape != (height, width, 4):
            raise RenderError(
                f"compose_sheet: image {index} is {list(image.shape)}, expected [{height}, {width}, 4]"
            )
    sheet = np.empty((2 * height, len(drawings) * width, 4), dtype=np.float32)
    for column, (drawing, render) in enumerate(zip(drawings, renders)):
        sheet[:height, column * width:(column + 1) * width] = over_white(drawing)
        sheet[height:, column * width:(column + 1) * width] = over_white(render)
    return sheet


def save_as_image(pixels, path, name):
    """Writes f32[H,W,4] sRGB pixels to the PNG `path` and returns an Image
    datablock `name` showing that file (reloaded if it exists)."""
    height, width = pixels.shape[:2]
    scratch = bpy.data.images.new("__limber_sheet_scratch", width, height, alpha=True)
    try:
        scratch.pixels.foreach_set(np.ascontiguousarray(pixels[::-1], dtype=np.float32).reshape(-1))
        scratch.filepath_raw = path
        scratch.file_format = "PNG"
        scratch.save()
    finally:
        bpy.data.images.remove(scratch)
    image = bpy.data.images.get(name)
    if image is not None and os.path.normpath(bpy.path.abspath(image.filepath)) == os.path.normpath(path):
        image.reload()
        return image
    image = bpy.data.images.load(path, check_existing=False)
    image.name = name
    return image


# --------------------------------------------------------------------- preview


def sheet_cameras(result_obj):
    """The fitted cameras of a reconstruction, in view order, with their
    drawings' pixels: [(camera object, (w, h), drawing f32[H,W,4])]."""
    name = result_obj.get(SHEET_CAMERAS)
    collection = bpy.data.collections.get(name) if isinstance(name, str) else None
    if collection is None:
        raise RenderError(
            f"'{result_obj.name}' has no fitted cameras (custom property '{SHEET_CAMERAS}'); "
            "run Reconstruct From Model Sheet first and select its result"
        )
    cameras = sorted(
        (o for o in collection.objects if o.type == "CAMERA"),
        key=lambda o: int(o.get(CAMERA_VIEW_INDEX, 0)),
    )
    if not cameras:
        raise RenderError(f"collection '{collection.name}' holds no cameras")
    views = []
    for camera in cameras:
        resolution = camera.data.get("limber_resolution")
        if resolution is None or len(resolution) != 2:
            raise RenderError(f"camera '{camera.name}' has no 'limber_resolution'")
        if camera.get(CAMERA_DRAWING_FILE):
            drawing = load_image_file_srgb(camera[CAMERA_DRAWING_FILE])
        elif camera.get(CAMERA_DRAWING_IMAGE) in bpy.data.images:
            drawing = image_pixels_srgb(bpy.data.images[camera[CAMERA_DRAWING_IMAGE]])
        else:
            raise RenderError(
                f"camera '{camera.name}': its drawing ('{camera.get(CAMERA_DRAWING_FILE)}' / "
                f"image '{camera.get(CAMERA_DRAWING_IMAGE)}') is gone"
            )
        size = (int(resolution[0]), int(resolution[1]))
        if drawing.shape[:2] != (size[1], size[0]):
            raise RenderError(
                f"camera '{camera.name}' renders {size[0]}x{size[1]} but its drawing is "
                f"{drawing.shape[1]}x{drawing.shape[0]}"
            )
        views.append((camera, size, drawing))
    return views


def preview_sheet(context, result_obj, out_path, line_thickness=1.5, samples=4, image_name=None):
    """Renders every view of a reconstruction through its fitted camera
    (colour + line + decal layers) and saves the sheet (drawings above,
    renders below) as the PNG `out_path`, loaded as an Image datablock.

    Only the result and its decal point cloud render; the user's render
    settings are restored afterwards, also on error. Returns (image,
    renders list of f32[H,W,4]).
    """
    if result_obj is None or result_obj.type != "MESH":
        raise RenderError("select the mesh a model-sheet reconstruction created")
    if samples < 1:
        raise RenderError(f"samples must be at least 1, got {samples}")
    if not hasattr(context.scene, "cycles"):
        raise RenderError("the preview renders with Cycles; enable the Cycles add-on")
    views = sheet_cameras(result_obj)
    shown = {result_obj.as_pointer()}
    decals = bpy.data.objects.get(result_obj.get(SHEET_DECALS) or "")
    if decals is not None:
        shown.add(decals.as_pointer())
    scene = context.scene
    renders = []
    with RenderSettings(scene, context.view_layer), tempfile.TemporaryDirectory(
        prefix="limber-sheet-"
    ) as scratch:
        render = scene.render
        render.engine = "CYCLES"
        scene.cycles.device = "CPU"
        scene.cycles.samples = int(samples)
        scene.cycles.use_denoising = False
        scene.cycles.use_adaptive_sampling = False
        # Only unlit surfaces are seen: camera rays end on them, no bounce adds anything.
        scene.cycles.max_bounces = 0
        render.film_transparent = True
        render.use_compositing = False
        render.use_sequencer = False
        render.image_settings.file_format = "PNG"
        render.image_settings.color_mode = "RGBA"
        render.image_settings.color_depth = "8"
        # Standard: a palette colour renders as itself (AgX / Filmic would tone-map it).
        scene.view_settings.view_transform = "Standard"
        scene.view_settings.look = "None"
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        for obj in scene.objects:
            obj.hide_render = obj.as_pointer() not in shown
        freestyle_line_set(scene, context.view_layer, line_thickness)
        for index, (camera, size, _drawing) in enumerate(views):
            renders.append(render_camera(context, camera, size, os.path.join(scratch, f"view_{index}.png")))
    sheet = compose_sheet([view[2] for view in views], renders)
    image = save_as_image(sheet, out_path, image_name or f"{result_obj.name} sheet preview")
    return image, renders
