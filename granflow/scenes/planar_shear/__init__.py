"""Planar shear (section 2.2): the channel cell sheared by its top wall (:mod:`.scene`)."""

from granflow.scenes.planar_shear.scene import PlanarShear

__all__ = ["PlanarShear"]
