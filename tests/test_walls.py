"""Wall constructions (docs/walls.md): the frozen layer is made without disturbing the packing,
keeps the flowing grains' count, and moves as one body with its wall."""

import math

import numpy as np
import pytest

from granflow.scenes.annular.packing import annular_packing, ring_surface
from granflow.scenes.channel.packing import wall_surface
from granflow.scenes.channel.scene import channel_grains
from scene_helpers import channel_scene

#: the frozen layer of the "layer" walls, d
LAYER = 1.5


def test_surface_of_a_row_and_of_a_ring():
    L = 12
    x = np.stack([np.arange(L) + 0.5, np.zeros(L)], axis=1)
    assert wall_surface(x, np.full(L, 0.5), L, +1) == pytest.approx(0.5)
    assert wall_surface(x + [0.0, 7.0], np.full(L, 0.5), L, -1) == pytest.approx(6.5)
    n, rc, rw = 40, 9.0, 1.0
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([rc * np.cos(a), rc * np.sin(a)], axis=1)
    assert ring_surface(ring, np.full(n, rw)) == pytest.approx(rc + rw, abs=1e-12)


@pytest.fixture(scope="module")
def layer_scene():
    return channel_scene("planar_shear", 12.0, length=12.0, dt_over_tauc=0.05, wall="layer",
                         wall_layer=LAYER)


def test_layer_walls_keep_the_flowing_grains_and_sit_inside_the_rows(layer_scene):
    pk = layer_scene.packing
    assert pk.n_free == channel_grains(12, 12.0)
    n_layer = pk.info["wall_layer_grains"]
    assert n_layer > 0
    assert np.sum(pk.kind == 1) == 12 + n_layer and np.sum(pk.kind == 2) == 12 + n_layer
    lo, hi = pk.surfaces
    # a surface lies inside its layer above the row: beyond half the layer, and not beyond
    # the layer's outermost grains (a grain radius past the layer)
    row_top, layer, radius = 1.0, LAYER, 0.5      # row grains' tops at 1 d from its base
    inside = (row_top + 0.5 * layer, row_top + layer + radius)
    for depth in (lo, pk.y_top - hi):             # each surface from its wall's base
        assert inside[0] < depth < inside[1], (depth, inside)
    free = pk.kind == 0
    # every flowing grain is between the surfaces (up to its radius: it sits in the pockets)
    assert np.all(pk.x[free, 1] > lo - 0.6) and np.all(pk.x[free, 1] < hi + 0.6)
    assert pk.flow_gap == pytest.approx(12.0, rel=0.12)


def test_freezing_the_layer_does_not_disturb_the_packing(layer_scene):
    """The packing was static when the layer was frozen: a few hundred steps later, with the
    walls at rest, it still is."""
    eng = layer_scene.engine(0.0, linear_profile=False)
    eng.set_wall_velocity(1, (0.0, 0.0))
    eng.run(400)
    assert float(eng.kinetic_energy().mean()) < 1e-5


def test_layer_moves_with_its_wall(layer_scene):
    """The top wall with its layer translates rigidly: every top-wall grain is displaced by
    the same vector."""
    eng = layer_scene.engine(0.3)
    x0 = eng.s.x.to_numpy()[layer_scene.packing.kind == 2].copy()
    eng.run(500)
    d = eng.s.x.to_numpy()[layer_scene.packing.kind == 2] - x0
    d[:, 0] -= layer_scene.L * np.round((d[:, 0] - d[0, 0]) / layer_scene.L)
    assert np.ptp(d[:, 0]) < 1e-9 and np.ptp(d[:, 1]) < 1e-9
    assert d[0, 0] > 0.1                 # it moved along x


def test_annulus_inner_layer():
    pk = annular_packing(6.0, 2.0, 0, inner_wall="layer", wall_layer=1.5)
    ref = annular_packing(6.0, 2.0, 0)
    assert pk.n_free == ref.n_free                       # the same flowing grains' count
    assert pk.info["inner_layer_grains"] > 0
    assert abs(pk.R - 6.0) < 0.3                         # the layer fills the ring out to R
    inner = pk.kind == 1
    r = np.hypot(pk.x[inner, 0], pk.x[inner, 1])
    assert r.min() == pytest.approx(6.0 - 1.5 - 1.0, abs=1e-9)   # the set-back ring's centres
    free = pk.kind == 0
    assert np.hypot(pk.x[free, 0], pk.x[free, 1]).min() > pk.R - 1.0
