"""The clips that animate a selection, each played alone and sampled, as
``limber rig`` takes a glTF file's clips (one example motion each).

A clip is an action found on the data blocks that move the meshes (their
"holders": the armature deforming or carrying a mesh, its shape keys, the
object itself; `motion_holders`): each holder's active action and the
action of every strip in its NLA tracks, muted or not, in the order the
NLA editor lists them (the active action first, then the tracks from the
top down; for Blender's glTF importer that is the file's animation order).
One action holding several slots (the importer gives a glTF animation one
action with a slot for the armature and one for the shape keys) is one clip
that plays on all of them.

Split clips: exporters such as COLLADA2GLTF write one clip as one unnamed
animation per joint, which Blender's importer names ``Anim_<n>`` and turns
into one action each (CesiumMan: 19). As ``limber rig`` reads them
(consecutive unnamed animations on disjoint channels are one clip), such
actions, consecutive and animating disjoint channels, are one clip, played
together and named ``Animation`` (``Animation_<k>`` when there are
several), the CLI's names. Named actions are never merged.

Playing a clip (`playing`): every NLA track of every holder is muted and
the clip's action is each holder's active action (with its slot; none
where the clip does not animate that holder), sampled over the action's
frame range. A split clip plays through the NLA tracks holding its actions
instead (unmuted, no active action), over its strips' frames, so its parts
stay in step however the importer placed the strips. The holders' active actions and slots,
their tracks' mute and solo flags, NLA use and the scene's frame are put
back afterwards, whatever happens.

Frames (`allot`, `clip_frames`): as ``limber rig``'s budget, at most 60 of
one clip and 120 in all, each clip keeping at least 2, evenly spaced over
the clip's frame range (the action's ``frame_range``; fractional frames are
sampled as subframes, so the spacing is exact).
"""

import math
import re

import bpy

# As `limber rig` (rustlib/cli/src/rig.rs RIG_FRAMES): the fit's cost per
# step grows with the frames it holds, so many clips give fewer of each.
PER_CLIP_FRAMES = 60
TOTAL_FRAMES = 120

# The name Blender's glTF importer gives an unnamed animation.
_UNNAMED = re.compile(r"^Anim_\d+$")


def motion_holders(obj):
    """The data blocks whose animation moves `obj`: armatures deforming it
    (modifier or parent), its shape keys, the object itself."""
    holders = [m.object for m in obj.modifiers if m.type == "ARMATURE" and m.object is not None]
    if obj.parent is not None and obj.parent.type == "ARMATURE":
        holders.append(obj.parent)
    if obj.data.shape_keys is not None:
        holders.append(obj.data.shape_keys)
    holders.append(obj)
    return holders


def holders_of(objects):
    """`motion_holders` of every object, each once, in order, keeping those
    with animation data."""
    seen, out = set(), []
    for obj in objects:
        for holder in motion_holders(obj):
            key = holder.as_pointer()
            if key in seen or getattr(holder, "animation_data", None) is None:
                continue
            seen.add(key)
            out.append(holder)
    return out


def _label(holder):
    return f"{holder.user.name} shape keys" if isinstance(holder, bpy.types.Key) else holder.name


def _channels(action):
    """{(slot identifier, data path, index)} the action's F-curves animate."""
    out = set()
    slots = list(getattr(action, "slots", []))
    for layer in getattr(action, "layers", []):
        for strip in layer.strips:
            if strip.type != "KEYFRAME":
                continue
            for slot in slots:
                bag = strip.channelbag(slot)
                if bag is None:
                    continue
                out.update((slot.identifier, c.data_path, c.array_index) for c in bag.fcurves)
    return out


def find_clips(objects):
    """The clips animating `objects` (see the module docstring), in order:
    a list of {"name": the output action's name, "actions": [source action
    names], "entries": [{"holder", "action", "slot" (or None), "strips":
    [(frame_start, frame_end)] of its NLA strips on that holder}],
    "frame_start", "frame_end": the clip's frame range, in scene frames as
    `_play` plays it}. [] when no action moves them
    (a mesh cache, drivers: the timeline is all there is). ValueError for a
    holder in NLA tweak mode (its active action is the tweaked strip's)."""
    holders = holders_of(objects)
    order, uses = [], {}
    for holder in holders:
        data = holder.animation_data
        if data.use_tweak_mode:
            raise ValueError(
                f"'{_label(holder)}' is in NLA tweak mode; leave it (Tab in the NLA editor) "
                "and run again"
            )
        found = []
        if data.action is not None:
            found.append((data.action, getattr(data, "action_slot", None), None))
        for track in reversed(data.nla_tracks):
            for strip in track.strips:
                if getattr(strip, "action", None) is not None:
                    found.append((
                        strip.action,
                        getattr(strip, "action_slot", None),
                        (float(strip.frame_start), float(strip.frame_end)),
                    ))
        for action, slot, strip_range in found:
            key = action.as_pointer()
            if key not in uses:
                uses[key] = {}
                order.append(action)
            entry = uses[key].setdefault(
                holder.as_pointer(),
                {"holder": holder, "action": action, "slot": slot, "strips": []},
            )
            if strip_range is not None:
                entry["strips"].append(strip_range)
    # Split clips: consecutive unnamed actions on disjoint channels.
    groups = []
    for action in order:
        channels = _channels(action)
        last = groups[-1] if groups else None
        if (
            last is not None
            and last["unnamed"]
            and _UNNAMED.match(action.name)
            and not (last["channels"] & channels)
        ):
            last["actions"].append(action)
            last["channels"] |= channels
            continue
        groups.append({
            "actions": [action],
            "channels": channels,
            "unnamed": bool(_UNNAMED.match(action.name)),
        })
    unnamed_total = sum(1 for g in groups if g["unnamed"])
    unnamed_seen = 0
    clips = []
    for group in groups:
        if group["unnamed"]:
            unnamed_seen += 1
            name = "Animation" if unnamed_total == 1 else f"Animation_{unnamed_seen}"
        else:
            name = group["actions"][0].name
        entries = [entry for a in group["actions"] for entry in uses[a.as_pointer()].values()]
        if len(group["actions"]) == 1:
            # Played as the active action: the action's own frames.
            ranges = [tuple(group["actions"][0].frame_range)]
        else:
            # Played through its strips (`_play`): their frames, where it has any.
            ranges = [
                r for e in entries for r in (e["strips"] or [tuple(e["action"].frame_range)])
            ]
        clips.append({
            "name": name,
            "actions": [a.name for a in group["actions"]],
            "entries": entries,
            "frame_start": float(min(r[0] for r in ranges)),
            "frame_end": float(max(r[1] for r in ranges)),
        })
    return clips


def allot(keys, per_clip=PER_CLIP_FRAMES, total=TOTAL_FRAMES):
    """Frames for clips of `keys[c]` keys each (``FrameBudget::allot`` of
    ``limber rig``): at most `per_clip` of one clip and about `total` in
    all, shares filled from the shortest clip up (what a short clip cannot
    use goes to the longer ones), each clip keeping at least 2."""
    order = sorted(range(len(keys)), key=lambda c: (keys[c], c))
    out = [0] * len(keys)
    left = total
    for i, c in enumerate(order):
        share = max(left // (len(keys) - i), 2)
        out[c] = min(keys[c], per_clip, share)
        left = max(left - out[c], 0)
    return out


def clip_keys(clip):
    """The whole frames a clip's range holds (at least 2)."""
    return max(int(math.floor(clip["frame_end"] - clip["frame_start"] + 1e-6)) + 1, 2)


def clip_frames(clip, count):
    """`count` frames evenly spaced over the clip's range, first and last
    included (fractional where the spacing is)."""
    start, end = clip["frame_start"], clip["frame_end"]
    if count < 2:
        return [start]
    step = (end - start) / (count - 1)
    return [start + i * step for i in range(count)]


def _property(holder, data_path):
    """(owner struct, property name) of `data_path` on `holder`, or None
    where it does not resolve (or is a custom property)."""
    if data_path.endswith("]"):
        return None
    owner_path, _, name = data_path.rpartition(".")
    try:
        owner = holder.path_resolve(owner_path) if owner_path else holder
    except ValueError:
        return None
    if owner is None or not hasattr(owner, name):
        return None
    return owner, name


def _clip_channels(clips, holders):
    """[(owner, property name, index, value on entry)] of every channel
    some clip's action animates on one of `holders`."""
    slots = {}
    for clip in clips:
        for entry in clip["entries"]:
            slots.setdefault(entry["holder"].as_pointer(), []).append((entry["action"], entry["slot"]))
    out, seen = [], set()
    for holder in holders:
        for action, slot in slots.get(holder.as_pointer(), []):
            for layer in getattr(action, "layers", []):
                for strip in layer.strips:
                    if strip.type != "KEYFRAME":
                        continue
                    chosen = [slot] if slot is not None else list(action.slots)
                    for one in chosen:
                        bag = strip.channelbag(one)
                        for curve in bag.fcurves if bag is not None else ():
                            key = (holder.as_pointer(), curve.data_path, curve.array_index)
                            if key in seen:
                                continue
                            seen.add(key)
                            found = _property(holder, curve.data_path)
                            if found is None:
                                continue
                            owner, name = found
                            value = getattr(owner, name)
                            index = curve.array_index
                            try:
                                entry = value[index] if hasattr(value, "__len__") else value
                            except (TypeError, IndexError):
                                continue
                            out.append((owner, name, index, entry))
    return out


def _set_channel(owner, name, index, value):
    try:
        current = getattr(owner, name)
        if hasattr(current, "__len__"):
            current[index] = value
        else:
            setattr(owner, name, value)
    except (AttributeError, TypeError, ValueError, IndexError):
        pass  # read-only or gone: nothing of it to put back


def _save(holders, scene):
    state = []
    for holder in holders:
        data = holder.animation_data
        state.append((
            holder,
            data.action,
            getattr(data, "action_slot", None),
            data.use_nla,
            [(track, track.mute, track.is_solo) for track in data.nla_tracks],
        ))
    return state, (scene.frame_current, scene.frame_subframe)


def _restore(saved, scene):
    state, (frame, subframe) = saved
    for holder, action, slot, use_nla, tracks in state:
        data = holder.animation_data
        if data is None:
            continue
        if data.action != action:
            data.action = action
        if slot is not None and hasattr(data, "action_slot") and data.action_slot != slot:
            data.action_slot = slot
        for track, _, _ in tracks:
            track.is_solo = False
        for track, mute, solo in tracks:
            track.mute = mute
            if solo:
                track.is_solo = True
        data.use_nla = use_nla
    scene.frame_set(frame, subframe=subframe)


def _assign(data, action, slot):
    data.action = action
    if action is not None and slot is not None and hasattr(data, "action_slot"):
        data.action_slot = slot


def _play(clip, holders):
    """Every track of every holder muted; a clip of one action is each
    holder's active action (the action's own frames); a split clip plays
    through the tracks holding its actions (the strips' frames, so its
    parts stay in step), an action of it in no track as the active one."""
    by_holder = {}
    for entry in clip["entries"]:
        by_holder.setdefault(entry["holder"].as_pointer(), []).append(entry)
    single = len(clip["actions"]) == 1
    for holder in holders:
        data = holder.animation_data
        for track in data.nla_tracks:
            track.is_solo = False
            track.mute = True
        entries = by_holder.get(holder.as_pointer(), [])
        if single and entries:
            _assign(data, entries[0]["action"], entries[0]["slot"])
            continue
        loose = [e for e in entries if not e["strips"]]
        _assign(data, loose[0]["action"] if loose else None, loose[0]["slot"] if loose else None)
        in_tracks = {e["action"].as_pointer() for e in entries if e["strips"]}
        if in_tracks:
            data.use_nla = True
            for track in data.nla_tracks:
                if any(
                    getattr(s, "action", None) is not None and s.action.as_pointer() in in_tracks
                    for s in track.strips
                ):
                    track.mute = False


class playing:
    """A context manager for playing `clips` one at a time on `objects`'
    holders: ``with playing(objects, clips, scene) as play: play(clip)``.
    Each clip plays alone on the scene as it was: every channel some clip
    animates stands at its value on entry unless the playing clip keys it
    (Blender keeps the last value an action wrote into a channel the next
    action does not key), so one clip's pose never leaks into the next.
    For Blender's glTF importer the values on entry are the file's node
    transforms (as ``limber rig`` leaves a channel its clip does not key)
    but on the channels the active action keys, which hold its pose at the
    current frame. On leaving
    (error, cancel, or not) those channels, every holder's active action and
    slot, its NLA tracks' mute and solo flags and NLA use, and the scene's
    frame are as they were on entering."""

    def __init__(self, objects, clips, scene):
        self.holders = holders_of(objects)
        self.clips = clips
        self.scene = scene
        self.saved = None
        self.channels = []

    def __enter__(self):
        self.saved = _save(self.holders, self.scene)
        self.channels = _clip_channels(self.clips, self.holders)
        return self.play

    def play(self, clip):
        for owner, name, index, entry in self.channels:
            _set_channel(owner, name, index, entry)
        _play(clip, self.holders)

    def __exit__(self, *exc):
        try:
            for owner, name, index, entry in self.channels:
                _set_channel(owner, name, index, entry)
        finally:
            _restore(self.saved, self.scene)
        return False
