"""Figures that compare like with like and say so (issue 17, item 4): ramps' arrested steps as
bounds, legends outside the data and only for what is drawn, colour legends, locus axes over
data and model, robust snapshot colour scales, and `granflow render` on a store whose first
point is a stress ramp."""

import subprocess
import sys
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parents[1]


def _step(mu, flowing, travel, v):
    return {"mu_applied": mu, "flowing": flowing, "travel": travel, "v_tilde": v,
            "mu_meas": mu, "mu_meas_err": 0.01, "P_meas": 1.0, "ekin": 1e-3}


#: the quick annulus's R/d = 6 ramps (results.json "ramps"): the down ramp creeps at 0.42
#: (the wall 0.19 d in the second half, v_tilde 5.6e-4), the up ramp is static below 0.48
RAMPS = [{"size": 6.0, "direction": "down", "steps_held": [
             _step(0.6, True, 40.6, 0.12), _step(0.54, True, 22.6, 0.0667),
             _step(0.48, True, 14.7, 0.0435), _step(0.42, False, 0.188, 5.56e-4)]},
         {"size": 6.0, "direction": "up", "steps_held": [
             _step(0.3, False, 2.3e-8, 6.8e-11), _step(0.36, False, 3.6e-5, 1.1e-7),
             _step(0.42, False, 7.1e-7, 2.1e-9), _step(0.48, True, 9.47, 0.028)]}]
SUMMARY = [{"size": 6.0, "cessation": [0.42, 0.48], "startup": [0.42, 0.48],
            "rate_plateau": 0.419}]
CURVES = [{"size": 6.0, "v_tilde": [1e-3, 3e-3, 1e-2], "mu_wall": [0.425, 0.42, 0.459],
           "mu_wall_err": [0.009, 0.015, 0.016]}]


def _extent(artist, fig):
    return artist.get_window_extent(fig.canvas.get_renderer())


def test_ramp_steps_are_drawn_as_what_they_are():
    from granflow.plots.stress import step_kind, stress_ramps_figure

    kinds = [step_kind(h) for r in RAMPS for h in r["steps_held"]]
    assert kinds == ["flowing"] * 3 + ["creeping"] + ["arrested"] * 3 + ["flowing"]
    fig = stress_ramps_figure("annular", RAMPS, SUMMARY, CURVES)
    try:
        ax, strip = fig.axes[0], fig.axes[1]
        lo, _ = ax.get_ylim()
        assert lo <= 5.56e-4 / 2                        # the creeping step is on the axis
        pts = [(x, y, ln) for ln in ax.lines if ln.get_transform() == ax.transData
               for x, y in zip(*ln.get_data())]
        # nothing drawn at a made-up speed: every point on the speed axis is a measured one
        assert all(y >= lo for _, y, _ in pts if np.isfinite(y))
        creep = [ln for x, y, ln in pts if x == 0.42 and y == 5.56e-4]
        assert creep and creep[0].get_linestyle() == "None" and creep[0].get_mfc() == "w"
        # the lines join flowing steps only
        for ln in ax.lines:
            if ln.get_linestyle() not in ("None", ":") and ln.get_label().startswith("ramp"):
                assert all(y > 1e-2 for y in ln.get_ydata())
        # the arrested steps are bounds, in the strip under the panel
        xs = sorted(x for ln in strip.lines for x in np.atleast_1d(ln.get_xdata())
                    if ln.get_marker() == "^")
        assert xs == [0.3, 0.36, 0.42] and strip.get_ylabel() == "arrested"
        # one legend, outside every panel, with the brackets in it
        (leg,) = fig.legends
        labels = [t.get_text() for t in leg.get_texts()]
        assert "cessation bracket (down)" in labels and "start-up bracket (up)" in labels
        assert any("creeping" in t for t in labels) and any("arrested" in t for t in labels)
        box = _extent(leg, fig)
        assert not any(box.overlaps(_extent(a, fig)) for a in fig.axes)
        assert all("$" in a.get_xlabel() for a in (strip,)) and "$" in ax.get_ylabel()
    finally:
        plt.close(fig)


def _fields(g_loc_zero=True):
    x = np.linspace(1.0, 11.0, 6)
    pts = []
    for k, v in enumerate((0.001, 0.01)):
        g = 10 ** (-2 + k) * np.exp(-x / 5)
        pts.append({"id": f"s0-{v:g}", "index": 0, "size": 11.75, "value": v, "v_tilde": v,
                    "x": x.tolist(), "g_tilde": g.tolist(), "g_kin_tilde": (1.2 * g).tolist(),
                    "g_loc_tilde": (np.zeros(6) if g_loc_zero else g).tolist(),
                    "ngf_x": x.tolist(), "ngf_g_tilde": (0.9 * g).tolist(),
                    "I": np.linspace(0.001, 0.02 * (k + 1), 6).tolist(),
                    "mu": np.linspace(0.28, 0.35, 6).tolist(),
                    "phi": np.linspace(0.78, 0.82, 6).tolist(), "F": np.ones(6).tolist()})
    return {"points": pts, "F_phi": {}}


def test_fluidity_legends_name_only_what_is_drawn():
    from granflow.plots.fields import fluidity_figure

    for zero in (True, False):
        fig = fluidity_figure("planar_gravity", _fields(g_loc_zero=zero))
        try:
            (ax,) = fig.axes
            assert "DEM" not in ax.get_title() and "NGF" not in ax.get_title()
            labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
            assert any("NGF (2)-(3)" in t for t in labels)
            assert any(r"\tilde v$ = 0.001" in t for t in labels)
            assert any("g_{\\rm loc}" in t for t in labels) == (not zero)
            for leg in fig.legends:
                assert not _extent(leg, fig).overlaps(_extent(ax, fig))
        finally:
            plt.close(fig)


def test_local_mu_I_has_a_colour_legend():
    from granflow.plots.fields import local_mu_I_figure

    fig = local_mu_I_figure(_fields(), 0.272, 1.168, config="planar_gravity")
    try:
        ax, cbar = fig.axes
        assert "tilde v" in cbar.get_ylabel()
        lo, hi = cbar.get_ylim()
        assert lo < 0.001 and hi > 0.01                       # it spans the points' speeds
        assert "$I" in ax.get_xlabel() and "$\\mu" in ax.get_ylabel()
    finally:
        plt.close(fig)


def test_locus_axes_span_data_and_model():
    from granflow.plots.dem import dem_locus_figure

    locus = [{"size": s, "mu_wall": 0.272 + 0.9 / s} for s in np.geomspace(5, 200, 40)]
    ngf = {"locus": locus, "mu_s": 0.272}
    thr = [{"size": 6.0, "mu_wall": 0.413, "mu_wall_err": 0.016, "ngf_mu_wall_cell": 0.5},
           {"size": 11.0, "mu_wall": 0.389, "mu_wall_err": 0.009, "ngf_mu_wall_cell": 0.42}]
    fig = dem_locus_figure("annular", thr, ngf)
    try:
        (ax,) = fig.axes
        y0, y1 = ax.get_ylim()
        x0, x1 = ax.get_xlim()
        assert y0 < 5 and y1 > 200                            # the whole model curve
        assert x0 < 0.272 and x1 > 0.272 + 0.9 / 5
        assert all(x0 < t["mu_wall"] - t["mu_wall_err"] for t in thr)
        assert "R/d" in ax.get_ylabel() and "mu" in ax.get_xlabel()
    finally:
        plt.close(fig)


def test_snapshot_colour_scale_ignores_one_rattler():
    from granflow.plots.snapshot import render_snapshot

    i, j = np.meshgrid(np.arange(20), np.arange(12))
    x = np.c_[i.ravel() + 0.5 * (j.ravel() % 2), j.ravel() * 0.87].astype(float)
    kind = np.where(j.ravel() == 0, 1, 0)
    v = np.c_[x[:, 1] / x[:, 1].max(), np.zeros(len(x))]        # a shear gradient, 0 .. 1
    v[100] = (3.0, 0.0)                                          # one rattler at 3 v_wall
    fig = render_snapshot(x, 0.5, kind, v)
    cbar = fig.axes[1]
    lo, hi = cbar.get_ylim()
    flowing = np.hypot(*v[kind == 0].T)
    assert hi == np.percentile(flowing, 98) <= 1.0             # not the rattler's 3.0
    assert lo == np.percentile(flowing, 2)
    (cb,) = [c.colorbar for c in fig.axes[0].collections if c.colorbar is not None]
    assert cb.extend in ("max", "both")              # the arrow: some grains are faster


def _store_with_a_ramp_first(path):
    from granflow.store import RunStore

    st = RunStore.create(str(path), {"experiment": {"name": "t"}}, {})
    ramp = st.point("ramp-s0-down", attrs={"index": 0, "direction": "down"})
    ramp.write_series("series", {"t": np.arange(3.0), "mu_applied": np.full(3, 0.5)})
    pt = st.point("s0-0.1", attrs={"index": 0, "value": 0.1})
    x = np.c_[np.arange(6.0), np.zeros(6) + 1.0]
    pt.write_grains(np.full(6, 0.5), np.array([0, 0, 0, 0, 1, 1]))
    pt.write_field("box", np.array([[0.0, 6.0], [0.0, 2.0]]), dims=("axis", "bound"))
    pt.write_field("periodic", np.array([1, 0], np.int8), dims=("axis",))
    for k in range(2):
        pt.append_snapshot({"x": x, "v": np.c_[np.arange(6.0) * (k + 1), np.zeros(6)],
                            "t": np.float64(k)})
    st.point("s1-0.1", attrs={"index": 1, "value": 0.1})       # no snapshots yet


def _granflow(*args):
    return subprocess.run([sys.executable, "-m", "granflow.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_render_picks_a_point_with_snapshots_and_explains_a_ramp(tmp_path):
    store = tmp_path / "store.zarr"
    _store_with_a_ramp_first(store)
    p = _granflow("render", store)
    assert p.returncode == 0, p.stderr
    assert "rendering point s0-0.1, the first with snapshots" in p.stderr
    assert Path(p.stdout.strip()) == tmp_path / "s0-0.1-frame1.png"
    assert (tmp_path / "s0-0.1-frame1.png").stat().st_size > 0
    p = _granflow("render", store, "--point", "ramp-s0-down", "--movie")
    assert p.returncode == 2
    assert "'ramp-s0-down' is a stress ramp: it holds the series of its held steps" in p.stderr
    assert "points with snapshots: s0-0.1" in p.stderr and "Traceback" not in p.stderr
    p = _granflow("render", store, "--point", "s1-0.1")
    assert p.returncode == 2 and "has no snapshots yet" in p.stderr


def test_the_ngf_and_dem_loci_of_a_run_share_one_axis_scale():
    """ngf_locus.png and dem_locus.png of one run read on the same kind of size axis (both log
    over the model's decades), and each NGF line of ngf_flowcurves.png says what it is."""
    from granflow.plots.dem import dem_locus_figure
    from granflow.plots.ngf import ngf_locus_figure, plot_flowcurves

    locus = [{"size": s, "mu_wall": 0.272 + 0.9 / s} for s in np.geomspace(5, 200, 40)]
    thr = [{"size": 26.0, "mu_wall": 0.36, "mu_wall_err": 0.004, "ngf_mu_wall_cell": 0.351},
           {"size": 51.0, "mu_wall": 0.323, "mu_wall_err": 0.002, "ngf_mu_wall_cell": 0.321}]
    ngf = {"config": "annular", "locus": locus, "mu_s": 0.272,
           "thresholds": [{"size": 26.0, "mu_wall": 0.351}, {"size": 51.0, "mu_wall": 0.321}]}
    figs = [ngf_locus_figure(ngf), dem_locus_figure("annular", thr, ngf)]
    try:
        scales = [f.axes[0].get_yscale() for f in figs]
        assert scales == ["log", "log"], scales
        lims = [f.axes[0].get_ylim() for f in figs]
        assert all(lo < 5 and hi > 200 for lo, hi in lims), lims
    finally:
        for f in figs:
            plt.close(f)

    captured = {}
    import granflow.plots.ngf as ngf_plots

    def keep(fig, path):
        captured["labels"] = fig.axes[0].get_legend_handles_labels()[1]
        plt.close(fig)

    curve = {"size": 26.0, "mu_wall_cell_threshold": 0.35,
             "points": [{"v_tilde": v, "mu_wall": 0.35 + v} for v in (1e-3, 1e-2, 1e-1)]}
    orig = ngf_plots.save_figure
    ngf_plots.save_figure = keep
    try:
        plot_flowcurves({"config": "annular", "flow_curves": [curve],
                         "thresholds": [{"size": 26.0, "mu_wall": 0.351}]}, "unused.png")
    finally:
        ngf_plots.save_figure = orig
    labels = captured["labels"]
    assert any("in the paper's cell" in s for s in labels), labels
    assert any("semi-infinite" in s for s in labels), labels
    assert any("threshold of the cell" in s for s in labels), labels
