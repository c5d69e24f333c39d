"""The channel cell of planar shear, planar shear with gravity and the vertical chute: its
packing (:mod:`.packing`) and the scene the three configurations share (:mod:`.scene`)."""
