"""A configuration is one unit: a class registered in the scene table
(granflow.scenes.registry).  A toy configuration defined here, outside the package, joins the
table with one call, and from then on a spec with ``experiment.config = "<its name>"``
validates, plans and runs through granflow.api like the paper's own -- no granflow file
edited."""

from __future__ import annotations

import math

import pytest

import granflow.api as gf
from granflow import units
from granflow.scenes import configuration, names, register, unregister
from granflow.scenes.base import WALL_SPEED_KEYS
from granflow.scenes.channel.scene import CHANNEL_KEYS, CHANNEL_WALLS, ChannelScene
from granflow.scenes.protocol import Labels, SpecTraits
from granflow.spec import SpecError, load_spec


class CouetteToy(ChannelScene):
    """The channel cell swept in the wall speed itself (in sqrt(P_wall / m)) rather than in
    v_tilde: a configuration the package does not have."""

    name = "couette_toy"
    spec = SpecTraits(
        size="wall gap H/d", sweep="v_tilde", mode="wall_speed",
        keys=CHANNEL_KEYS | WALL_SPEED_KEYS | {"sweep.v_tilde"},
        defaults={"geometry.wall": "row", "run.steady_displacement_over_d": 20.0,
                  "run.average_displacement_over_d": 20.0, "run.snapshots": 10},
        walls=CHANNEL_WALLS)
    labels = Labels(name=name, title="Couette toy", size=r"$H/d$", size_name="H/d")
    mu_I = False

    def drive(self, value: float):
        """The top wall at v_wall = value sqrt(P_wall / m)."""
        return self.top_drive(value * math.sqrt(self.p_wall / units.GRAIN_MASS))


@pytest.fixture
def toy():
    register(CouetteToy)
    try:
        yield CouetteToy
    finally:
        unregister(CouetteToy.name)


def _toy_spec(tmp_path, **extra):
    text = "\n".join([
        "[experiment]", 'config = "couette_toy"', "",
        "[geometry]", "sizes = [8.0]", "length_over_d = 8.0", "",
        "[sweep]", "v_tilde = [0.5]", "",
        "[run]", "dt_over_tau_c = 0.05"] + [f"{k} = {v}" for k, v in extra.items()]) + "\n"
    path = tmp_path / "couette_toy.toml"
    path.write_text(text)
    return load_spec(path)


def test_a_registered_configuration_validates_and_takes_its_own_keys(toy, tmp_path):
    assert "couette_toy" in names() and configuration("couette_toy") is CouetteToy
    spec = _toy_spec(tmp_path)
    assert spec.geometry.wall == "row"                      # its own default
    assert spec.run.snapshots == 10
    assert spec.sweep.mode == "wall_speed"
    assert spec.geometry.outer_radius_over_R is None       # a key it does not take
    bad = tmp_path / "bad.toml"
    bad.write_text((tmp_path / "couette_toy.toml").read_text().replace(
        "length_over_d = 8.0", 'length_over_d = 8.0\nwall = "ring"'))
    with pytest.raises(SpecError, match="geometry.wall"):
        load_spec(bad)


def test_an_unregistered_configuration_is_refused(tmp_path):
    assert "couette_toy" not in names()
    with pytest.raises(SpecError, match="couette_toy"):
        _toy_spec(tmp_path)


def test_a_toy_configuration_runs_a_point_through_the_api(toy, tmp_path):
    spec = _toy_spec(tmp_path)
    point = gf.run_point(spec, size=0, value=0.5)
    r = point.result
    assert r["config"] == "couette_toy"
    assert r["v_wall"] == pytest.approx(0.5 * math.sqrt(1.0 / units.GRAIN_MASS))
    assert r["steps"] > 0 and math.isfinite(r["mu_wall"]) and r["P_meas"] > 0
    assert "v_tilde" in r and "walls" in r                 # the channel cell's read-out
    assert point.series.sizes["t"] >= 10 and "z" in point.profiles.coords


def test_a_configuration_without_a_drive_is_refused_at_registration():
    class Undriven(CouetteToy):
        name = "undriven_toy"
        drive = None

    with pytest.raises(TypeError, match=r"configuration 'undriven_toy' \(Undriven\) defines no "
                                        r"drive\(value\)"):
        register(Undriven)
    assert "undriven_toy" not in names()
