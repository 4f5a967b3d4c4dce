"""The README's pictures of the Limber tab (issue 12 item 5) are current:
``.ci/panel_pictures.py`` draws each pipeline's panel from its layout (its
``draw`` with a recording layout, the installed extension's own code), and
what it draws now must be what ``docs/panels/`` holds, so a panel changed
without its picture fails here. Each picture shows its pipeline's button,
every Limber panel is pictured or left out on purpose, and the README shows
every picture."""

import difflib
import pathlib
import xml.etree.ElementTree as ET

import bpy
import pytest

import panel_pictures  # .ci/panel_pictures.py (conftest puts .ci on sys.path)

ROOT = pathlib.Path(__file__).resolve().parent.parent
PICTURES = ROOT / "docs" / "panels"
README = (ROOT / "README.md").read_text(encoding="utf-8")
REGENERATE = ("regenerate them with `make pictures` (or `make extension` then "
              "`.venv/bin/python .ci/panel_pictures.py`) and commit docs/panels/")

# Each picture's pipeline button (the panel's main operator).
BUTTONS = {
    "rig_from_motion": "limber.rig_from_motion",
    "animate_from_video": "limber.animate_from_video",
    "motion_transfer": "limber.transfer_motion_from_video",
    "model_sheet": "limber.reconstruct_from_model_sheet",
}
SVG = "{http://www.w3.org/2000/svg}"


def test_the_committed_pictures_are_what_the_panels_draw(addon, tmp_path):
    written = {p.name: p.read_text(encoding="utf-8") for p in panel_pictures.write_all(tmp_path)}
    committed = {p.name: p.read_text(encoding="utf-8") for p in PICTURES.glob("*.svg")}
    assert sorted(committed) == sorted(written), (
        f"docs/panels/ holds {sorted(committed)}, the panels draw {sorted(written)}: {REGENERATE}")
    stale = [name for name in written if written[name] != committed[name]]
    if stale:
        diff = difflib.unified_diff(committed[stale[0]].splitlines(), written[stale[0]].splitlines(),
                                    f"docs/panels/{stale[0]}", "drawn now", lineterm="", n=1)
        excerpt = "\n".join(list(diff)[:20])
        pytest.fail(f"the pictures {stale} are out of date with the panels' code; {REGENERATE}\n{excerpt}")


def test_the_pictures_cover_every_limber_panel(addon):
    assert set(BUTTONS) == set(panel_pictures.PIPELINES)
    missing = panel_pictures.uncovered_panels()
    assert not missing, (f"the Limber panels {missing} have no picture: add them to PIPELINES "
                         f"(or NOT_PICTURED) in .ci/panel_pictures.py, then {REGENERATE}")


@pytest.mark.parametrize("pipeline", sorted(BUTTONS))
def test_each_picture_names_its_operator_button(addon, pipeline):
    idname = BUTTONS[pipeline]
    category, name = idname.split(".")
    label = getattr(getattr(bpy.ops, category), name).get_rna_type().name
    root = ET.parse(PICTURES / f"{pipeline}.svg").getroot()
    buttons = [g for g in root.iter(f"{SVG}g") if g.get("data-operator") == idname]
    assert buttons, f"docs/panels/{pipeline}.svg has no {idname} button"
    texts = ["".join(t.itertext()) for t in buttons[0].iter(f"{SVG}text")]
    assert texts == [label], (pipeline, texts, label)
    panel, _ = panel_pictures.PIPELINES[pipeline]
    assert root.find(f".//{SVG}g[@data-panel='{panel}']") is not None, (pipeline, panel)


@pytest.mark.parametrize("pipeline", sorted(BUTTONS))
def test_the_readme_shows_each_picture(pipeline):
    assert f"](docs/panels/{pipeline}.svg)" in README, f"README.md does not show docs/panels/{pipeline}.svg"


def test_the_layout_stand_in_names_a_call_it_does_not_know():
    layout = panel_pictures._Layout("column")
    with pytest.raises(AttributeError, match=r"layout\.template_ID.*panel_pictures\.py"):
        layout.template_ID
