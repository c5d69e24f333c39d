"""Grain-level pictures (granflow.plots.snapshot): PNG and GIF files read back and checked
pixel by pixel at known grain centres, on a small synthetic hex packing."""

from __future__ import annotations

import math

import matplotlib
import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from granflow.plots import snapshot
from granflow.plots.snapshot import periodic_images, render_movie, render_snapshot

R = 0.5  # grain radius (d = 1)


def hex_packing(nx: int = 12, nz: int = 8):
    """A hex lattice of touching disks, its bottom and top rows wall grains (kinds 1 and 2).

    Returns x (N, 2), kind (N,), the periodic box ((0, nx), (0, H)) and the row index per grain.
    """
    i, j = np.meshgrid(np.arange(nx), np.arange(nz))
    i, j = i.ravel(), j.ravel()
    x = np.c_[i + 0.25 + 0.5 * (j % 2), 0.5 + j * math.sqrt(3) / 2]
    kind = np.where(j == 0, 1, np.where(j == nz - 1, 2, 0))
    box = ((0.0, float(nx)), (0.0, float(x[:, 1].max() + 0.5)))
    return x, kind, box, j


def shear_velocity(x, kind):
    """v_x growing linearly with z (zero on the bottom wall row), v_z = 0."""
    z = x[:, 1] - x[:, 1].min()
    return np.c_[z / z.max(), np.zeros(len(x))]


def pixels(fig, path, pts, dpi):
    """RGB of the saved image at data points pts (the saved dpi may differ from fig.dpi)."""
    img = mpimg.imread(path)[..., :3]
    ax = fig.axes[0]
    disp = ax.transData.transform(np.asarray(pts, dtype=float)) * (dpi / fig.dpi)
    cols = np.clip(np.round(disp[:, 0]).astype(int), 0, img.shape[1] - 1)
    rows = np.clip(np.round(img.shape[0] - disp[:, 1]).astype(int), 0, img.shape[0] - 1)
    return img[rows, cols]


def test_png_written_with_expected_size_and_no_temp_left(tmp_path):
    x, kind, box, _ = hex_packing()
    out = tmp_path / "sub" / "snap.png"
    fig = render_snapshot(x, R, kind, shear_velocity(x, kind), box=box, periodic=(True, False),
                          title="synthetic", path=out, dpi=80)
    assert isinstance(fig, Figure)
    img = mpimg.imread(out)
    w, h = fig.get_size_inches() * 80
    assert img.shape[:2] == (int(h + 1e-6), int(w + 1e-6))  # Agg truncates to whole pixels
    assert sorted(p.name for p in out.parent.iterdir()) == ["snap.png"]
    ax = fig.axes[0]
    assert ax.get_xlabel() == "$x/d$" and ax.get_ylabel() == "$z/d$"
    assert ax.get_aspect() == 1.0
    assert ax.get_xlim() == box[0]  # the periodic axis shows exactly the box
    assert "P_{\\rm wall}" in fig.axes[1].get_ylabel()  # the colourbar's units


def test_walls_dark_flowing_grains_coloured_or_grey(tmp_path):
    x, kind, box, _ = hex_packing()
    dpi = 100
    out = tmp_path / "c.png"
    fig = render_snapshot(x, R, kind, shear_velocity(x, kind), box=box, path=out, dpi=dpi)
    wall = pixels(fig, out, x[kind > 0], dpi)
    flow = pixels(fig, out, x[kind == 0], dpi)
    assert wall.max() < 0.2  # near black
    assert np.all(flow.max(axis=1) - flow.min(axis=1) > 0.3)  # saturated colours, not grey

    out = tmp_path / "g.png"
    fig = render_snapshot(x, R, kind, None, box=box, path=out, dpi=dpi)
    assert len(fig.axes) == 1  # no colourbar without velocities
    wall = pixels(fig, out, x[kind > 0], dpi)
    flow = pixels(fig, out, x[kind == 0], dpi)
    assert wall.max() < 0.2
    assert np.all(np.ptp(flow, axis=1) < 0.02)  # grey ...
    assert np.all((flow > 0.4) & (flow < 0.85))  # ... neither black nor white


def test_speed_colouring_follows_the_colormap(tmp_path):
    x, kind, box, _ = hex_packing()
    v = shear_velocity(x, kind)
    speed = np.hypot(v[:, 0], v[:, 1])
    vmax = 1.0
    out = tmp_path / "s.png"
    fig = render_snapshot(x, R, kind, v, box=box, vmax=vmax, path=out, dpi=100)
    free = kind == 0
    rgb = pixels(fig, out, x[free], 100)
    lut = matplotlib.colormaps[snapshot.DEFAULT_CMAP](np.linspace(0, 1, 256))[:, :3]
    u = np.argmin(((rgb[:, None, :] - lut[None]) ** 2).sum(-1), axis=1) / 255
    assert np.max(np.abs(u - speed[free] / vmax)) < 0.03  # the colour encodes the speed
    order = np.argsort(speed[free], kind="stable")
    assert np.all(np.diff(u[order]) >= -0.01)  # monotone in speed
    slow, fast = np.argmin(speed[free]), np.argmax(speed[free])
    assert np.abs(rgb[fast] - rgb[slow]).max() > 0.5


def test_periodic_image_of_a_grain_crossing_x_equals_L(tmp_path):
    L, H = 10.0, 4.0
    x = np.array([[L - 0.2, 2.0], [5.0, 0.5]])  # grain 0 crosses x = L by 0.3 d
    kind = np.array([0, 1])
    probe = [[0.12, 2.0]]  # inside grain 0's image (centre at -0.2), 0.32 d from its centre
    for periodic, expect_image in (((True, False), True), ((False, False), False)):
        out = tmp_path / f"p{periodic[0]}.png"
        fig = render_snapshot(x, R, kind, None, box=((0.0, L), (0.0, H)), periodic=periodic,
                              path=out, dpi=100, edge_width=0)
        (rgb,) = pixels(fig, out, probe, 100)
        if expect_image:
            assert np.allclose(rgb, snapshot.FLOW_GREY[:3], atol=0.02)
        else:
            assert rgb.min() > 0.95  # background: nothing drawn there

    # the helper itself: positions wrap into the box, a corner grain gets all three images
    xy, idx = periodic_images(np.array([[0.2, 0.3], [5.0, 2.0], [L + 3.0, 2.0]]),
                              np.full(3, R), ((0.0, L), (0.0, H)), (True, True))
    assert sorted(idx.tolist()) == [0, 0, 0, 0, 1, 2]
    assert {tuple(np.round(p, 6)) for p in xy[idx == 0]} == {
        (0.2, 0.3), (L + 0.2, 0.3), (0.2, H + 0.3), (L + 0.2, H + 0.3)}
    assert np.allclose(xy[idx == 2], [[3.0, 2.0]])


def test_gif_has_one_frame_per_state_and_reports_progress(tmp_path):
    x, kind, box, _ = hex_packing(8, 6)
    v = shear_velocity(x, kind)
    frames = [dict(x=x + 0.3 * k * v, v=v, t=0.5 * k) for k in range(5)]  # sheared states
    calls = []
    out = render_movie(frames, tmp_path / "m.gif", fps=5, dpi=40, radius=R, kind=kind,
                       box=box, periodic=(True, False), figsize=(3.0, 2.4),
                       progress=lambda i, n: calls.append((i, n)))
    with Image.open(out) as im:
        assert im.n_frames == 5
        assert im.size == (120, 96)
    assert calls == [(i, 5) for i in range(1, 6)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.gif"]

    # an iterator works too (n unknown to the progress callback)
    calls.clear()
    render_movie((f for f in frames[:3]), tmp_path / "g.gif", dpi=30, radius=R, kind=kind,
                 box=box, periodic=(True, False), figsize=(3.0, 2.4),
                 progress=lambda i, n: calls.append((i, n)))
    with Image.open(tmp_path / "g.gif") as im:
        assert im.n_frames == 3
    assert calls == [(1, None), (2, None), (3, None)]


def test_bad_movie_suffix_and_missing_ffmpeg_raise(tmp_path, monkeypatch):
    x, kind, _, _ = hex_packing(4, 3)
    frames = [dict(x=x)]
    with pytest.raises(ValueError, match=r"'\.avi'.*'\.gif'.*'\.mp4'"):
        render_movie(frames, tmp_path / "m.avi", radius=R, kind=kind)
    with pytest.raises(ValueError, match="none"):
        render_movie(frames, tmp_path / "m", radius=R, kind=kind)
    from matplotlib import animation

    monkeypatch.setattr(animation.FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    with pytest.raises(ValueError, match="ffmpeg"):
        render_movie(frames, tmp_path / "m.mp4", radius=R, kind=kind)
    assert list(tmp_path.iterdir()) == []


def test_failed_movie_keeps_the_old_file(tmp_path):
    x, kind, box, _ = hex_packing(4, 3)
    out = tmp_path / "m.gif"
    out.write_bytes(b"old")
    frames = [dict(x=x), dict(x=x[:-1])]  # second frame has the wrong grain count
    with pytest.raises(ValueError, match="grains"):
        render_movie(frames, out, dpi=20, radius=R, kind=kind, box=box, figsize=(2, 2))
    assert out.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["m.gif"]


def test_draws_into_a_given_axes():
    x, kind, box, _ = hex_packing(4, 3)
    fig = Figure()
    ax = fig.add_subplot()
    assert render_snapshot(x, R, kind, box=box, ax=ax) is fig
    assert len(ax.collections) == 2  # wall grains and flowing grains
    assert sum(len(c.get_offsets()) for c in ax.collections) == len(x)
