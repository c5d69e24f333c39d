"""Scenes by configuration name for the tests: the scene table's ``make`` (no spec)."""

from granflow.scenes import configuration
from granflow.scenes.annular import Annular
from granflow.scenes.inclined import Inclined


def channel_scene(config: str, size: float, **kw):
    """A scene of a channel configuration (planar_shear, planar_gravity, chute)."""
    return configuration(config).make(size, **kw)


inclined_scene = Inclined.make
annular_scene = Annular.make
