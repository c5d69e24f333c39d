"""The vertical chute (section 4.3): the channel cell driven by gravity (:mod:`.scene`)."""

from granflow.scenes.chute.scene import CHUTE_START_MU, CHUTE_START_TIME, Chute

__all__ = ["CHUTE_START_MU", "CHUTE_START_TIME", "Chute"]
