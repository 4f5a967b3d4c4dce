"""Mesh attributes: colour attributes (vertex colours, FLOAT_COLOR on POINT
or CORNER, linear) and integer attributes (POINT, FACE or CORNER)."""

import numpy as np

from .checks import PayloadError, as_array, check_name, domain_size


def check_attributes(items, mesh, kind):
    checked = []
    taken = set(a.name for a in mesh.attributes)
    for position, item in enumerate(items):
        what = f"{kind}[{position}]"
        name = check_name(item.get("name"), f"{what}.name")
        if name in taken:
            raise PayloadError(f"{what}: the mesh already has an attribute '{name}'")
        taken.add(name)
        domain = item.get("domain", "POINT")
        allowed = {"POINT", "CORNER"} if kind == "colors" else {"POINT", "FACE", "CORNER"}
        if domain not in allowed:
            raise PayloadError(f"{what}.domain: {domain!r}; use one of {sorted(allowed)}")
        size = domain_size(mesh, domain, what)
        if kind == "colors":
            data = as_array(item["data"], np.float32, (size, 4), f"{what}.data")
        else:
            raw = np.asarray(item["data"])
            if raw.dtype.kind not in "iu" or (
                raw.size and (raw.min() < np.iinfo(np.int32).min or raw.max() > np.iinfo(np.int32).max)
            ):
                raise PayloadError(f"{what}.data: needs integers that fit int32, got {raw.dtype}")
            data = as_array(raw, np.int32, (size,), f"{what}.data")
        checked.append({"name": name, "domain": domain, "data": data})
    return checked


def write_attributes(target_obj, items, kind, rollback):
    mesh = target_obj.data
    created = []

    def remove_attributes():
        for name in reversed(created):
            attribute = mesh.attributes.get(name)
            if attribute is not None:
                mesh.attributes.remove(attribute)

    rollback.add(f"remove {kind}", remove_attributes)
    for item in items:
        if kind == "colors":
            attribute = mesh.color_attributes.new(item["name"], "FLOAT_COLOR", item["domain"])
            created.append(attribute.name)
            attribute.data.foreach_set("color", item["data"].reshape(-1))
        else:
            attribute = mesh.attributes.new(item["name"], "INT", item["domain"])
            created.append(attribute.name)
            attribute.data.foreach_set("value", item["data"])
    return created
