#!/usr/bin/env python3
"""Pictures of the Limber tab's panels for the README, drawn from their layout.

    .venv/bin/python .ci/panel_pictures.py [--extension-dir build/extension] [--out docs/panels]

Background Blender cannot draw its UI, so this installs the built extension
into a scratch Blender profile (as ``.ci/with_extension.py`` does), builds a
small scene per pipeline (the character it works on, active), and calls the
pipeline panel's ``draw(context)`` (and its sub-panels') with a recording
stand-in for ``layout``. Every ``prop(data, "name")`` is resolved through
``data.bl_rna`` to the property's UI name, kind and current value, every
``operator("limber.x")`` to the operator's label; the record is laid out
roughly as Blender lays out a sidebar panel (property split, aligned
columns, boxes, rows) and written as one plain SVG per pipeline, in the
colours of Blender's default dark theme (read from ``bpy``'s preferences).

The settings are the defaults (a fresh scene), so a picture changes only
when a panel's code, a property's name or default, or an operator's label
does; ``tests/test_panel_pictures.py`` regenerates the pictures and compares
them with the committed ones. A layout call this stand-in does not know
raises an error naming it: teach ``_Layout`` the call, then regenerate.
"""

import argparse
import os
import pathlib
import shutil
import sys
import tempfile
import types
from xml.sax.saxutils import escape, quoteattr

ROOT = pathlib.Path(__file__).resolve().parent.parent
ADDON_MODULE = "bl_ext.user_default.limber"
DEFAULT_OUT = ROOT / "docs" / "panels"

# pipeline picture -> (panel idname, the scene it is drawn for)
PIPELINES = {
    "rig_from_motion": ("LIMBER_PT_rig", "animated_mesh"),
    "animate_from_video": ("LIMBER_PT_animate", "rigged_mesh"),
    "motion_transfer": ("LIMBER_PT_transfer", "rigged_mesh"),
    "model_sheet": ("LIMBER_PT_model_sheet", "base_mesh"),
}
# Limber panels with no picture of their own: the tab's main panel (drawn as
# the frame of every picture) and the report of the last run.
NOT_PICTURED = {"LIMBER_PT_main", "LIMBER_PT_last_run"}
MAIN_PANEL = "LIMBER_PT_main"

# Geometry (Blender's UI units at resolution scale 1).
UNIT = 20  # one row
GAP = 2  # between the items of a column or row that is not aligned
HEADER = 24  # a panel header
TAB = 22  # the sidebar's tab strip
PANEL_WIDTH = 300
MARGIN = 8  # panel content margin
SPLIT = 0.4  # use_property_split: the label column's share
CHAR = 6.1  # average advance of the 11 px UI font, for clipping text
FONT = "Inter, 'DejaVu Sans', 'Helvetica Neue', Arial, sans-serif"


# ------------------------------------------------------------------ record


class _Layout:
    """A recording stand-in for ``bpy.types.UILayout``: sub-layouts and
    items in the order the draw code makes them, each prop and operator
    resolved to what Blender would show."""

    def __init__(self, kind, parent=None, align=False, factor=0.0, rows=None):
        self.kind = kind
        self.align = align
        self.factor = factor
        self.children = []
        inherit = parent is not None
        self.use_property_split = parent.use_property_split if inherit else False
        self.use_property_decorate = parent.use_property_decorate if inherit else True
        self.enabled = True
        self.active = True
        self.alert = False
        self.scale_x = 1.0
        self.scale_y = 1.0
        self.alignment = "EXPAND"
        self.emboss = "NORMAL"
        self.operator_context = "INVOKE_DEFAULT"
        self.activate_init = False
        self.ui_units_x = 0.0
        self.ui_units_y = 0.0

    def __getattr__(self, name):
        # Only reached for names not set in __init__ nor defined below.
        raise AttributeError(
            f"panel_pictures: the layout stand-in does not know `layout.{name}`; "
            "add it to _Layout in .ci/panel_pictures.py")

    # sub-layouts
    def _sub(self, kind, **kw):
        sub = _Layout(kind, self, **kw)
        self.children.append(sub)
        return sub

    def row(self, align=False, heading="", heading_ctxt="", translate=True):
        return self._sub("row", align=align)

    def column(self, align=False, heading="", heading_ctxt="", translate=True):
        return self._sub("column", align=align)

    def column_flow(self, columns=0, align=False):
        return self._sub("column", align=align)

    def grid_flow(self, row_major=False, columns=0, even_columns=False, even_rows=False, align=False):
        return self._sub("column", align=align)

    def box(self):
        return self._sub("box")

    def split(self, factor=0.0, align=False):
        return self._sub("split", align=align, factor=factor)

    def panel(self, idname, default_closed=False):
        header = self._sub("subheader")
        body = None if default_closed else self._sub("column")
        return header, body

    # items
    def _item(self, **item):
        item.setdefault("enabled", self.enabled and self.active)
        self.children.append(item)
        return item

    def label(self, text="", text_ctxt="", translate=True, icon="NONE", icon_value=0):
        self._item(kind="label", text=text, icon=icon)

    def separator(self, factor=1.0, type="AUTO"):
        self._item(kind="separator", factor=factor)

    def separator_spacer(self):
        self._item(kind="separator", factor=1.0)

    def prop(self, data, property, text=None, text_ctxt="", translate=True, icon="NONE",
             placeholder="", expand=False, slider=False, toggle=-1, icon_only=False,
             event=False, full_event=False, emboss=True, index=-1, icon_value=0,
             invert_checkbox=False):
        rna = data.bl_rna.properties.get(property)
        if rna is None:
            raise KeyError(f"panel_pictures: {data.bl_rna.identifier} has no property {property!r}")
        self._item(kind="prop", **_resolve(data, rna, text, expand, icon_only),
                   split=self.use_property_split, decorate=self.use_property_decorate)

    def operator(self, operator, text=None, text_ctxt="", translate=True, icon="NONE",
                 emboss=True, depress=False, icon_value=0, search_weight=0.0):
        label = _operator_label(operator)
        self._item(kind="operator", idname=operator, label=label,
                   text=label if text is None else text, icon=icon)
        return types.SimpleNamespace()  # the draw code may set the call's properties

    def template_list(self, listtype_name, list_id, dataptr, propname, active_dataptr,
                      active_propname, item_dyntip_propname="", rows=5, maxrows=5,
                      type="DEFAULT", columns=9, sort_reverse=False, sort_lock=False):
        import bpy

        ui_list = getattr(bpy.types, listtype_name)
        items = getattr(dataptr, propname)
        active = getattr(active_dataptr, active_propname)
        drawn = []
        for index, item in enumerate(items):
            row = _Layout("row")
            ui_list.draw_item(ui_list, _CONTEXT, row, dataptr, item, 0, active_dataptr,
                              active_propname, index)
            drawn.append((row, index == active))
        self._item(kind="list", rows=max(rows, len(drawn)), items=drawn)


def _operator_label(idname):
    import bpy

    category, name = idname.split(".")
    op = getattr(getattr(bpy.ops, category), name)
    try:
        return op.get_rna_type().name
    except KeyError as error:
        raise KeyError(f"panel_pictures: the panel draws {idname!r}, which is not registered") from error


def _enum_name(rna, value):
    for item in rna.enum_items:
        if item.identifier == value:
            return item.name
    return str(value)


def _number(rna, value):
    if rna.type == "INT":
        return str(value)
    return f"{value:.{rna.precision}f}"


def _resolve(data, rna, text, expand, icon_only):
    """What Blender shows for ``prop(data, rna.identifier, text=text)``."""
    value = getattr(data, rna.identifier)
    label = rna.name if text is None else text
    if icon_only:
        label = ""
    kind = rna.type
    if kind == "BOOLEAN" and not rna.is_array:
        return {"widget": "checkbox", "label": label, "value": bool(value)}
    if kind in {"INT", "FLOAT"} and rna.is_array:
        values = list(value)
        if rna.subtype in {"COLOR", "COLOR_GAMMA"}:
            return {"widget": "colour", "label": label, "value": values}
        return {"widget": "vector", "label": label,
                "value": [_number(rna, v) for v in values]}
    if kind in {"INT", "FLOAT"}:
        return {"widget": "number", "label": label, "value": _number(rna, value)}
    if kind == "ENUM":
        if expand:
            options = [(item.name, item.identifier == value) for item in rna.enum_items]
            return {"widget": "expand", "label": label, "value": options}
        return {"widget": "menu", "label": label, "value": _enum_name(rna, value)}
    if kind == "STRING":
        widget = "path" if rna.subtype in {"DIR_PATH", "FILE_PATH", "FILE_NAME"} else "text"
        return {"widget": widget, "label": label, "value": value}
    if kind == "POINTER":
        return {"widget": "pointer", "label": label, "value": "" if value is None else value.name}
    raise TypeError(f"panel_pictures: no picture for {rna.identifier!r}, a {kind} property")


# ------------------------------------------------------------------ theme


def _theme():
    import bpy

    ui = bpy.context.preferences.themes[0].user_interface

    def colour(c):
        rgb = "#" + "".join(f"{round(max(0.0, min(1.0, v)) * 255):02x}" for v in c[:3])
        return (rgb, round(float(c[3]), 3) if len(c) > 3 else 1.0)

    theme = {"region": colour(bpy.context.preferences.themes[0].view_3d.space.header),
             "panel_header": colour(ui.panel_header), "panel_back": colour(ui.panel_back),
             "panel_sub_back": colour(ui.panel_sub_back), "panel_title": colour(ui.panel_title),
             "panel_text": colour(ui.panel_text), "panel_outline": colour(ui.panel_outline)}
    for widget in ("wcol_regular", "wcol_tool", "wcol_text", "wcol_num", "wcol_option",
                   "wcol_menu", "wcol_radio", "wcol_box", "wcol_list_item", "wcol_tab"):
        w = getattr(ui, widget)
        theme[widget] = {"inner": colour(w.inner), "inner_sel": colour(w.inner_sel),
                         "text": colour(w.text), "text_sel": colour(w.text_sel),
                         "outline": colour(w.outline)}
    return theme


# ------------------------------------------------------------------ layout


def _clip(text, width):
    """`text` cut with an ellipsis to about `width` pixels of the UI font."""
    most = max(0, int(width / CHAR))
    return text if len(text) <= most else (text[: max(0, most - 1)] + "\u2026")


class _Svg:
    def __init__(self, theme):
        self.theme = theme
        self.parts = []

    def rect(self, x, y, w, h, fill, r=3, outline=None):
        colour, alpha = fill
        attrs = f'x="{x:g}" y="{y:g}" width="{w:g}" height="{h:g}" rx="{r:g}" fill="{colour}"'
        if alpha < 1.0:
            attrs += f' fill-opacity="{alpha:g}"'
        if outline is not None:
            attrs += f' stroke="{outline[0]}" stroke-width="1"'
            if outline[1] < 1.0:
                attrs += f' stroke-opacity="{outline[1]:g}"'
        self.parts.append(f"<rect {attrs}/>")

    def text(self, x, y, text, fill, anchor="start", width=None, dim=False):
        if width is not None:
            text = _clip(text, width)
        if not text:
            return
        opacity = ' fill-opacity="0.5"' if dim else ""
        anchor_attr = "" if anchor == "start" else f' text-anchor="{anchor}"'
        self.parts.append(f'<text x="{x:g}" y="{y:g}" fill="{fill[0]}"{anchor_attr}{opacity}>'
                          f"{escape(text)}</text>")

    def path(self, d, stroke, width=1.5, fill="none"):
        self.parts.append(f'<path d="{d}" fill="{fill}" stroke="{stroke[0]}" '
                          f'stroke-width="{width:g}" stroke-linecap="round" stroke-linejoin="round"/>')

    def open(self, tag, **attrs):
        text = "".join(f" {k.rstrip('_').replace('_', '-')}={quoteattr(str(v))}" for k, v in attrs.items())
        self.parts.append(f"<{tag}{text}>")

    def close(self, tag):
        self.parts.append(f"</{tag}>")


def _fixed_width(node):
    """The width an icon-only button column takes in a row, else None."""
    if isinstance(node, _Layout) and node.kind == "column" and node.children and all(
            isinstance(c, dict) and c["kind"] == "operator" and not c["text"] for c in node.children):
        return UNIT + 4
    return None


def _place(svg, node, x, y, w):
    """Draws `node` (a sub-layout or an item) at (x, y), `w` wide; returns its height."""
    if isinstance(node, dict):
        return _item(svg, node, x, y, w)
    if node.kind == "subheader":
        return _items_row(svg, node, x, y, w)
    if node.kind == "box":
        pad = 6
        inner = _Svg(svg.theme)
        h = _column(inner, node.children, x + pad, y + pad, w - 2 * pad, node.align) + 2 * pad
        svg.rect(x, y, w, h, svg.theme["wcol_box"]["inner"], r=4, outline=svg.theme["wcol_box"]["outline"])
        svg.parts.extend(inner.parts)
        return h
    if node.kind in {"row", "split"}:
        return _items_row(svg, node, x, y, w)
    return _column(svg, node.children, x, y, w, node.align)


def _column(svg, children, x, y, w, align):
    gap = 0 if align else GAP
    cursor, drawn = y, False
    for child in children:
        h = _place(svg, child, x, cursor, w)
        if h:
            cursor += h + gap
            drawn = True
    return cursor - y - (gap if drawn else 0)


def _items_row(svg, node, x, y, w):
    children = node.children
    if not children:
        return 0
    gap = 0 if node.align else GAP
    fixed = [_fixed_width(c) for c in children]
    free = w - sum(f for f in fixed if f) - gap * (len(children) - 1)
    loose = [i for i, f in enumerate(fixed) if not f]
    widths = [f or 0 for f in fixed]
    if node.kind == "split" and node.factor > 0 and len(loose) > 1:
        widths[loose[0]] = free * node.factor
        for i in loose[1:]:
            widths[i] = free * (1 - node.factor) / (len(loose) - 1)
    else:
        for i in loose:
            widths[i] = free / len(loose)
    h, cursor = 0, x
    for child, cw in zip(children, widths):
        h = max(h, _place(svg, child, cursor, y, cw))
        cursor += cw + gap
    return h


def _item(svg, item, x, y, w):
    theme, kind = svg.theme, item["kind"]
    dim = not item["enabled"]
    if kind == "separator":
        return round(6 * item["factor"])
    if kind == "label":
        svg.text(x + 2, y + 14, item["text"], theme["wcol_regular"]["text"], width=w - 4, dim=dim)
        return UNIT
    if kind == "operator":
        col = theme["wcol_tool"]
        svg.open("g", class_="operator", data_operator=item["idname"])
        svg.rect(x, y, w, UNIT, col["inner"], outline=col["outline"])
        if item["text"]:
            svg.text(x + w / 2, y + 14, item["text"], col["text"], anchor="middle", width=w - 8, dim=dim)
        else:
            _icon(svg, item["icon"], x + w / 2, y + UNIT / 2, col["text"])
        svg.close("g")
        return UNIT
    if kind == "list":
        col = theme["wcol_list_item"]
        h = item["rows"] * UNIT + 4
        svg.rect(x, y, w, h, theme["wcol_box"]["inner"], r=4, outline=theme["wcol_box"]["outline"])
        for i, (row, active) in enumerate(item["items"]):
            if active:
                svg.rect(x + 2, y + 2 + i * UNIT, w - 4, UNIT, col["inner_sel"], r=2)
            _place(svg, row, x + 4, y + 2 + i * UNIT, w - 8)
        return h
    if kind == "prop":
        return _prop(svg, item, x, y, w, dim)
    raise TypeError(f"panel_pictures: no picture for a {kind} item")


def _icon(svg, icon, cx, cy, colour):
    if icon == "ADD":
        svg.path(f"M{cx - 4:g} {cy:g}H{cx + 4:g}M{cx:g} {cy - 4:g}V{cy + 4:g}", colour)
    elif icon == "REMOVE":
        svg.path(f"M{cx - 4:g} {cy:g}H{cx + 4:g}", colour)
    else:
        svg.rect(cx - 4, cy - 4, 8, 8, colour, r=2)


def _prop(svg, item, x, y, w, dim):
    theme, widget, label = svg.theme, item["widget"], item["label"]
    if item["split"] and item["decorate"]:  # the animate (keyframe) dot's column
        w -= UNIT
    if item["split"] and widget not in {"expand"}:
        left = round(w * SPLIT)
        if widget != "checkbox":
            svg.text(x + left - 6, y + 14, label, theme["wcol_regular"]["text"], anchor="end",
                     width=left - 8, dim=dim)
            label = ""
        x, w = x + left, w - left
    if widget == "checkbox":
        col = theme["wcol_option"]
        box = 14
        top = y + (UNIT - box) / 2
        svg.rect(x + 2, top, box, box, col["inner_sel"] if item["value"] else col["inner"], r=3,
                 outline=col["outline"])
        if item["value"]:
            svg.path(f"M{x + 5:g} {top + 7:g}L{x + 8:g} {top + 10:g}L{x + 13:g} {top + 4:g}",
                     col["text_sel"], width=2)
        svg.text(x + box + 8, y + 14, label, col["text"], width=w - box - 10, dim=dim)
        return UNIT
    if widget == "expand":
        col = theme["wcol_radio"]
        options = item["value"]
        each = w / len(options)
        for i, (name, selected) in enumerate(options):
            svg.rect(x + i * each, y, each, UNIT, col["inner_sel"] if selected else col["inner"],
                     outline=col["outline"])
            svg.text(x + i * each + each / 2, y + 14, name, col["text_sel"] if selected else col["text"],
                     anchor="middle", width=each - 8, dim=dim)
        return UNIT
    if widget == "vector":
        col = theme["wcol_num"]
        for i, value in enumerate(item["value"]):
            svg.rect(x, y + i * UNIT, w, UNIT, col["inner"], r=0 if 0 < i < len(item["value"]) - 1 else 3,
                     outline=col["outline"])
            svg.text(x + w / 2, y + i * UNIT + 14, value, col["text"], anchor="middle", dim=dim)
        return UNIT * len(item["value"])
    if widget == "number":
        col = theme["wcol_num"]
        svg.rect(x, y, w, UNIT, col["inner"], outline=col["outline"])
        if label:
            svg.text(x + 8, y + 14, label, col["text"], width=w * 0.6, dim=dim)
            svg.text(x + w - 8, y + 14, item["value"], col["text"], anchor="end", dim=dim)
        else:
            svg.text(x + w / 2, y + 14, item["value"], col["text"], anchor="middle", dim=dim)
        return UNIT
    # Fields with a name beside them when not split: the name takes the left part.
    if label:
        left = round(w * SPLIT)
        svg.text(x + 2, y + 14, label, theme["wcol_regular"]["text"], width=left - 6, dim=dim)
        x, w = x + left, w - left
    if widget == "colour":
        col = theme["wcol_regular"]
        rgb = "#" + "".join(f"{round(max(0.0, min(1.0, v)) * 255):02x}" for v in item["value"][:3])
        svg.rect(x, y, w, UNIT, (rgb, 1.0), outline=col["outline"])
        return UNIT
    if widget == "menu":
        col = theme["wcol_menu"]
        svg.rect(x, y, w, UNIT, col["inner"], outline=col["outline"])
        svg.text(x + 8, y + 14, item["value"], col["text"], width=w - 26, dim=dim)
        cx, cy = x + w - 11, y + UNIT / 2
        svg.path(f"M{cx - 3:g} {cy - 1.5:g}L{cx:g} {cy + 1.5:g}L{cx + 3:g} {cy - 1.5:g}", col["text"])
        return UNIT
    col = theme["wcol_text"]
    button = UNIT if widget == "path" else 0
    svg.rect(x, y, w - button, UNIT, col["inner"], outline=col["outline"])
    svg.text(x + 6, y + 14, item["value"], col["text"], width=w - button - 12, dim=dim)
    if widget == "path":  # the file browser button beside the field
        tool = theme["wcol_tool"]
        svg.rect(x + w - button, y, button, UNIT, tool["inner"], outline=tool["outline"])
        bx, by = x + w - button / 2, y + UNIT / 2
        svg.path(f"M{bx - 5:g} {by + 4:g}V{by - 4:g}H{bx - 1:g}L{bx + 1:g} {by - 2:g}H{bx + 5:g}"
                 f"V{by + 4:g}Z", tool["text"], width=1.2)
    return UNIT


# ------------------------------------------------------------------ panels


def _limber_panels():
    """The registered panels of the Limber tab, by idname, in registration order."""
    import bpy

    return {cls.bl_idname: cls for cls in bpy.types.Panel.__subclasses__()
            if getattr(cls, "bl_category", None) == "Limber"}


def _record(cls, context):
    layout = _Layout("column")
    cls.draw(types.SimpleNamespace(layout=layout, bl_label=cls.bl_label), context)
    return layout


def _panel(svg, cls, context, panels, x, y, w, sub):
    """Draws panel `cls` open, its body and its open sub-panels; returns its height."""
    theme = svg.theme
    inner = _Svg(theme)
    inner.open("g", class_="panel", data_panel=cls.bl_idname)
    # header: the disclosure triangle and the title
    if sub:
        inner.rect(x, y, w, HEADER, theme["panel_sub_back"], r=0)
    cx, cy = x + 12, y + HEADER / 2
    inner.path(f"M{cx - 3.5:g} {cy - 2:g}L{cx:g} {cy + 2:g}L{cx + 3.5:g} {cy - 2:g}", theme["panel_title"])
    inner.text(x + 24, y + 16, cls.bl_label, theme["panel_title"], width=w - 30)
    cursor = y + HEADER
    body = _record(cls, context)
    h = _column(inner, body.children, x + MARGIN, cursor + 4, w - 2 * MARGIN, False)
    cursor += (h + 10) if h else 2
    for child in panels.values():
        if getattr(child, "bl_parent_id", None) != cls.bl_idname or child.bl_idname in _SKIP:
            continue
        poll = getattr(child, "poll", None)
        if poll is not None and not poll(context):
            continue
        cursor += _panel(inner, child, context, panels, x, cursor, w, sub=True) + 1
    inner.close("g")
    height = cursor - y
    if not sub:  # a sub-panel lies on its parent's background, its header shaded
        svg.rect(x, y, w, height, theme["panel_back"], r=4, outline=theme["panel_outline"])
        svg.rect(x, y, w, HEADER, theme["panel_header"], r=4)
    svg.parts.extend(inner.parts)
    return height


_SKIP = set()
_CONTEXT = None


class _Context:
    """bpy.context with another active object."""

    def __init__(self, active):
        self.active_object = self.object = active

    def __getattr__(self, name):
        import bpy

        return getattr(bpy.context, name)


def _scene(kind):
    """A fresh scene (factory settings, the add-on enabled) holding the
    character a pipeline works on: a mesh, alone ("animated_mesh",
    "base_mesh": the panel reads no more of it) or deformed by an armature
    ("rigged_mesh"); returns the mesh, which the picture has active."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    import addon_utils

    addon_utils.enable(ADDON_MODULE, default_set=True)
    scene = bpy.context.scene
    name = "Base" if kind == "base_mesh" else "Character"
    mesh = bpy.data.objects.new(name, bpy.data.meshes.new(name))
    scene.collection.objects.link(mesh)
    if kind == "base_mesh" or kind == "animated_mesh":
        return mesh
    arm = bpy.data.objects.new(f"{name}_rig", bpy.data.armatures.new(f"{name}_rig"))
    scene.collection.objects.link(arm)
    modifier = mesh.modifiers.new("Armature", "ARMATURE")
    modifier.object = arm
    return mesh


def picture(pipeline):
    """The SVG text of one pipeline's panel (the add-on must be installed)."""
    global _CONTEXT, _SKIP
    idname, kind = PIPELINES[pipeline]
    active = _scene(kind)
    _CONTEXT = _Context(active)
    panels = _limber_panels()
    # Only this pipeline's panel (and its sub-panels) inside the main one.
    _SKIP = {i for i, c in panels.items() if getattr(c, "bl_parent_id", None) == MAIN_PANEL} - {idname}
    theme = _theme()
    svg = _Svg(theme)
    x, y, w = 6, 6, PANEL_WIDTH - 12
    height = _panel(svg, panels[MAIN_PANEL], _CONTEXT, panels, x, y, w, sub=False) + 12
    width = PANEL_WIDTH + TAB
    # The sidebar's tab strip with the Limber tab.
    tab = theme["wcol_tab"]
    strip = [f'<rect x="{PANEL_WIDTH}" y="0" width="{TAB}" height="{height:g}" '
             f'fill="{tab["inner"][0]}"/>',
             f'<rect x="{PANEL_WIDTH + 2}" y="6" width="{TAB - 4}" height="62" rx="3" '
             f'fill="{tab["inner_sel"][0]}"/>',
             f'<text x="{PANEL_WIDTH + TAB / 2 + 4:g}" y="37" fill="{tab["text_sel"][0]}" '
             f'text-anchor="middle" transform="rotate(90 {PANEL_WIDTH + TAB / 2:g} 37)">Limber</text>']
    head = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height:g}" '
            f'viewBox="0 0 {width} {height:g}" font-family="{escape(FONT)}" font-size="11">\n'
            f"<title>Limber tab: {escape(panels[idname].bl_label)} panel (drawn from its layout "
            f"by .ci/panel_pictures.py)</title>\n"
            f'<rect width="{PANEL_WIDTH}" height="{height:g}" fill="{theme["region"][0]}"/>\n')
    return head + "\n".join(strip + svg.parts) + "\n</svg>\n"


def uncovered_panels():
    """Limber panels that are neither pictured nor deliberately left out."""
    pictured = {idname for idname, _ in PIPELINES.values()}
    panels = _limber_panels()
    parents = {idname: getattr(c, "bl_parent_id", "") for idname, c in panels.items()}

    def covered(idname):
        while idname:
            if idname in pictured or idname in NOT_PICTURED:
                return True
            idname = parents.get(idname, "")
        return False

    return sorted(i for i in panels if not covered(i))


def write_all(out_dir):
    """Writes one SVG per pipeline into `out_dir`; returns their paths."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for pipeline in PIPELINES:
        path = out_dir / f"{pipeline}.svg"
        path.write_text(picture(pipeline), encoding="utf-8", newline="\n")
        paths.append(path)
    return paths


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--extension-dir", default=str(ROOT / "build" / "extension"))
    parser.add_argument("--out", default=str(DEFAULT_OUT))
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT / ".ci"))
    import with_extension

    zip_path = with_extension.find_zip(args.extension_dir).resolve()
    profile = pathlib.Path(tempfile.mkdtemp(prefix="limber-pictures-profile-"))
    os.environ["BLENDER_USER_RESOURCES"] = str(profile)
    try:
        with_extension.install(zip_path)
        missing = uncovered_panels()
        if missing:
            sys.exit(f"panel_pictures: no picture for the Limber panels {missing}; add them to PIPELINES")
        for path in write_all(args.out):
            print(path)
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
