"""The inclined plane (section 3): its settled layer (:mod:`.packing`) and its scene
(:mod:`.scene`)."""

from granflow.scenes.inclined.scene import START_TAN, START_TIME, Inclined

__all__ = ["START_TAN", "START_TIME", "Inclined"]
