"""The payload's error type and the checks every data kind shares (numpy only).

Each data kind's module checks its own part of a payload with these before
anything is created; no bpy here.
"""

import numpy as np

MAX_NAME_BYTES = 63  # Blender truncates longer ID / bone / attribute names


class PayloadError(ValueError):
    """A write-back payload that cannot be written; the message says how to fix it."""


def check_name(value, what):
    if not isinstance(value, str) or not value:
        raise PayloadError(f"{what}: expected a non-empty string, got {value!r}")
    if len(value.encode("utf-8")) > MAX_NAME_BYTES:
        raise PayloadError(
            f"{what}: '{value}' is longer than {MAX_NAME_BYTES} bytes; Blender would truncate it"
        )
    return value


def as_array(value, dtype, shape, what):
    """`value` as a C-contiguous array of `dtype`; `shape` entries None match any size."""
    try:
        array = np.ascontiguousarray(np.asarray(value), dtype=dtype)
    except (TypeError, ValueError) as error:
        raise PayloadError(f"{what}: cannot convert to {np.dtype(dtype).name}: {error}") from error
    if array.ndim != len(shape) or any(
        want is not None and have != want for have, want in zip(array.shape, shape)
    ):
        wanted = "x".join("N" if s is None else str(s) for s in shape)
        raise PayloadError(f"{what}: expected shape [{wanted}], got {list(array.shape)}")
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        bad = int(np.argmax(~np.isfinite(array.reshape(-1))))
        raise PayloadError(f"{what}: contains NaN or infinity (first at flat index {bad})")
    return array


def check_unique(names, what):
    seen = set()
    for name in names:
        if name in seen:
            raise PayloadError(f"{what}: name '{name}' appears twice; names must be unique")
        seen.add(name)


def domain_size(mesh, domain, what):
    sizes = {
        "POINT": len(mesh.vertices),
        "CORNER": len(mesh.loops),
        "FACE": len(mesh.polygons),
        "EDGE": len(mesh.edges),
    }
    if domain not in sizes:
        raise PayloadError(f"{what}: unknown domain {domain!r}; use one of {sorted(sizes)}")
    return sizes[domain]
