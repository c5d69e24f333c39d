"""Annular shear (section 4.2): the annular cell's packing (:mod:`.packing`) and its scene
(:mod:`.scene`)."""

from granflow.scenes.annular.scene import Annular

__all__ = ["Annular"]
