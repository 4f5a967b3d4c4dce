"""All or nothing: each creation registers how to undo itself (no bpy here;
the steps it runs are the writers' own)."""


class Rollback:
    """Undo actions registered as data is created, run newest first on failure."""

    def __init__(self):
        self._steps = []

    def add(self, description, undo):
        self._steps.append((description, undo))

    def remove_id(self, collection, datablock):
        pointer = datablock.as_pointer()

        def undo():
            # Look the datablock up again: removing an owner may have freed it.
            for candidate in collection:
                if candidate.as_pointer() == pointer:
                    collection.remove(candidate)
                    return

        self.add(f"remove {datablock.name}", undo)

    def run(self):
        failures = []
        for description, undo in reversed(self._steps):
            try:
                undo()
            except Exception as error:  # keep undoing the rest
                failures.append(f"{description}: {error}")
        self._steps.clear()
        return failures
