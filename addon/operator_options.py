"""What the pipeline operators share about their options and their poll.

Every pipeline operator keeps its options in the Limber tab (a scene
property group) and has operator properties of the same names as
overrides for scripts: an option given to the call
(``self.properties.is_property_set``) wins, every other one is the tab's
setting (`resolve`). Each also takes an "Advanced Config" JSON object
(`advanced_config`) and runs on an active mesh in Object Mode
(`poll_active_mesh`).
"""

import json

from . import native


def poll_active_mesh(cls, context, select_message, label):
    """The poll of an operator that runs on the active mesh: the native
    module loads, a mesh is active, Object Mode. Sets the poll message."""
    problem = native.problem()
    if problem:
        cls.poll_message_set(problem)
        return False
    obj = context.active_object
    if obj is None or obj.type != "MESH":
        cls.poll_message_set(select_message)
        return False
    if context.mode != "OBJECT":
        cls.poll_message_set(f"{label} runs in Object Mode")
        return False
    return True


def resolve(operator, settings, names):
    """{name: value} of `names`: the operator's own property where the call
    gave it (or where the tab's `settings` are not registered), else the
    tab's."""
    given = operator.properties.is_property_set

    def pick(name):
        if given(name) or settings is None:
            return getattr(operator, name)
        return getattr(settings, name)

    return {name: pick(name) for name in names}


def advanced_config(text, label="Advanced Config"):
    """The JSON object in `text` as a dict ({} for blank text); ValueError
    naming `label` for invalid JSON or a value that is not an object."""
    if not text.strip():
        return {}
    try:
        extra = json.loads(text)
    except ValueError as error:
        raise ValueError(f"{label} is not valid JSON: {error}") from error
    if not isinstance(extra, dict):
        raise ValueError(f"{label} must be a JSON object")
    return extra
