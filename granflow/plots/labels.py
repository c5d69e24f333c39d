"""How the figures name a configuration: its :class:`~granflow.scenes.protocol.Labels` in the
scene table, looked up by the name a results dict carries."""

from __future__ import annotations

from granflow.scenes import configuration


def labels(config):
    """The labels of a registered configuration (None: not registered)."""
    try:
        return configuration(config).labels
    except ValueError:
        return None


class LabelMap:
    """One field of every configuration's labels, read like a dict keyed by name
    (``SIZE_LABEL["annular"]``, ``SIZE_LABEL.get(config, "size")``); an empty field counts as
    missing."""

    def __init__(self, field: str):
        self.field = field

    def get(self, config, default=None):
        lab = labels(config)
        value = getattr(lab, self.field, "") if lab is not None else ""
        return value if value else default

    def __getitem__(self, config):
        value = self.get(config)
        if value is None:
            raise KeyError(config)
        return value


def is_gravity_driven(config) -> bool:
    """Its points flow or arrest under gravity (the chute, the inclined plane)."""
    try:
        return bool(configuration(config).gravity_driven)
    except ValueError:
        return False
