"""Planar shear with gravity (section 4.1): the channel packing re-settled under gravity
(:mod:`.packing`) and its scene (:mod:`.scene`)."""

from granflow.scenes.planar_gravity.scene import PlanarGravity

__all__ = ["PlanarGravity"]
