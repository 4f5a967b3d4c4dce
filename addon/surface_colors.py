"""Per-vertex linear RGB of a mesh's surface, the colour the video pipelines
compare with the frames (animate from video: `limber_core.animate_from_video`
``colors=``).

For each triangle corner, in this order:

1. the Base Color image of the corner's material (an Image Texture node
   upstream of the Principled BSDF's Base Color), sampled bilinearly at the
   corner's active-UV coordinate with repeat wrapping, as linear RGB
   (8-bit sRGB images are decoded; float images are taken as stored);
2. else the mesh's first colour attribute (point or corner domain);
3. else the material's Base Color value (Blender's default grey 0.8 with
   no material).

A vertex's colour is the mean of its corners' (a vertex on a UV seam
averages both sides), clamped to [0, 1].
"""

import numpy as np

from . import scene_read


def _linear_pixels(image):
    """f32[H,W,3] linear RGB of a bpy image, row 0 at the top."""
    width, height = image.size
    if width == 0 or height == 0:
        raise scene_read.SceneDataError(f"image '{image.name}' has no pixels (missing file?)")
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    rgb = pixels.reshape(height, width, 4)[::-1, :, :3]
    if not image.is_float and image.colorspace_settings.name == "sRGB":
        rgb = scene_read._srgb_to_linear(rgb)
    return np.ascontiguousarray(rgb, dtype=np.float32)


def sample_bilinear(rgb, uvs):
    """Bilinear samples f32[N,3] of `rgb` (f32[H,W,3], row 0 at the top) at
    UV coordinates f32[N,2] (v up, Blender's convention), repeat wrapping,
    pixel centres at (i + 0.5) / size."""
    height, width = rgb.shape[:2]
    x = uvs[:, 0] * width - 0.5
    y = (1.0 - uvs[:, 1]) * height - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    x1, y1 = (x0 + 1) % width, (y0 + 1) % height
    x0, y0 = x0 % width, y0 % height
    top = rgb[y0, x0] * (1.0 - fx) + rgb[y0, x1] * fx
    bottom = rgb[y1, x0] * (1.0 - fx) + rgb[y1, x1] * fx
    return top * (1.0 - fy) + bottom * fy


def vertex_colors(obj, mesh):
    """f32[V,3] linear RGB per vertex of `obj`, whose `scene_read.read_mesh`
    dict is `mesh` (see the module docs for the rule)."""
    vertex_count = len(mesh["positions"])
    tri_loops = mesh["tri_loops"].astype(np.int64)
    corner_verts = mesh["corner_verts"].astype(np.int64)
    corner_count = len(corner_verts)
    tri_material = mesh["tri_material"].astype(np.int64)
    material_colors = mesh["material_colors"][:, :3]
    slots = obj.material_slots
    corner_material = np.full(corner_count, -1, dtype=np.int64)
    corner_material[tri_loops.reshape(-1)] = np.repeat(tri_material, 3)
    corner_rgb = np.full((corner_count, 3), 0.8, dtype=np.float32)
    textured = np.zeros(corner_count, dtype=bool)
    uvs = mesh.get("uvs")
    for slot in range(len(slots)):
        in_slot = corner_material == slot
        if not in_slot.any():
            continue
        corner_rgb[in_slot] = material_colors[slot]
        image = scene_read._base_color_image(scene_read._principled(slots[slot].material))
        if image is None or uvs is None:
            continue
        corner_rgb[in_slot] = sample_bilinear(_linear_pixels(image), uvs[in_slot])
        textured |= in_slot
    attributes = mesh.get("colors") or {}
    if attributes:
        domain, values = next(iter(attributes.values()))
        values = values[:, :3]
        per_corner = values[corner_verts] if domain == "POINT" else values
        if len(per_corner) == corner_count:
            corner_rgb[~textured] = per_corner[~textured]
    sums = np.zeros((vertex_count, 3), dtype=np.float64)
    counts = np.zeros(vertex_count, dtype=np.int64)
    np.add.at(sums, corner_verts, corner_rgb)
    np.add.at(counts, corner_verts, 1)
    out = np.full((vertex_count, 3), 0.8, dtype=np.float32)
    seen = counts > 0
    out[seen] = (sums[seen] / counts[seen, None]).astype(np.float32)
    return np.ascontiguousarray(np.clip(out, 0.0, 1.0), dtype=np.float32)
