"""The README and `limber <command> --help` agree (issue 12 item 5): every
command line the README shows in a code span (`limber rig IN.glb -o ...`)
names a real command, and each of its options appears in that command's
--help. Options the README mentions in prose next to a command (such as
--segment on the rig paragraph) are checked through the spans they sit in
when they are written as `limber ...` spans; the rest are listed in
PROSE_OPTIONS below with the command they belong to."""

import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
LIMBER = ROOT / "target" / "release" / "limber"
README = (ROOT / "README.md").read_text(encoding="utf-8")

# Commands with subcommands: the first word after them is a subcommand.
GROUPS = {"batch"}
# Options the README gives in prose, outside a `limber ...` span.
PROSE_OPTIONS = {
    ("rig",): ["--segment", "--camera", "--video", "--allow-external-uris"],
    ("sheet",): ["--layers", "--allow-external-uris"],
    ("info",): ["--allow-external-uris"],
    ("convert",): ["--allow-external-uris"],
}


def documented_lines():
    """Each `limber ...` code span as (command path, options)."""
    out = []
    for span in re.findall(r"`(limber [^`]+)`", README):
        words = span.split()[1:]
        if not words or words[0].startswith("-") or words[0] in ("COMMAND", "help"):
            continue
        path = [words[0]]
        if words[0] in GROUPS and len(words) > 1 and not words[1].startswith("-"):
            path.append(words[1])
        options = sorted(set(re.findall(r"(--[a-z][a-z-]*|(?<![\w-])-[a-z](?![\w-]))", span)))
        out.append((tuple(path), options))
    return out


def help_text(path):
    r = subprocess.run([LIMBER, *path, "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"`limber {' '.join(path)} --help` failed: {r.stderr}"
    return r.stdout


def test_the_readme_shows_command_lines():
    paths = {p for p, _ in documented_lines()}
    assert {("rig",), ("sheet",), ("batch", "rig")} <= paths, paths


@pytest.mark.parametrize("path, options", documented_lines() + sorted(PROSE_OPTIONS.items()))
def test_each_documented_option_exists(path, options):
    text = help_text(path)
    missing = [o for o in options if not re.search(rf"(^|[\s,\[]){re.escape(o)}([\s=,\]<]|$)", text, re.M)]
    assert not missing, f"README documents {missing} for `limber {' '.join(path)}`, which its --help does not have"


def test_the_checker_catches_an_invented_option():
    assert not re.search(r"(^|[\s,\[])--frobnicate([\s=,\]<]|$)", help_text(("rig",)), re.M)
