"""Grain-level pictures of a DEM state in the style of Figs. 1(a), 2(a), 3(a), 4(a) of the paper:
every grain a true-size disk, wall grains (kind > 0) near black, flowing grains (kind == 0)
grey or coloured by their speed.  Inputs are plain numpy arrays (positions, radii, kinds and
optionally velocities, as stored by a run), so nothing here runs physics.

Units are granflow's (``granflow.units``): lengths in d, speeds in sqrt(P_wall / rho_s),
times in sqrt(m / P_wall).

* :func:`render_snapshot` draws one state and optionally saves it (atomically).
* :func:`render_movie` writes a GIF (Pillow) or an MP4 (ffmpeg, only if it is on PATH) of a
  sequence of states, redrawing one figure by updating its collections frame by frame.

Disks are drawn with :class:`matplotlib.collections.EllipseCollection` in data units
(``units='xy'``): one collection per colour class, a single path-collection draw each, which
keeps 1e5 grains at about a second per picture.  Figures are plain
:class:`matplotlib.figure.Figure` objects with an Agg canvas (not registered with pyplot), so
they are freed when dropped and work under any backend.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from granflow.plots.files import atomic_write

#: face colour of wall grains (kind > 0): near black, as in the paper's figures
WALL_COLOR = (0.08, 0.08, 0.08, 1.0)
#: face colour of flowing grains when no velocity is given: grey, as in the paper's figures
FLOW_GREY = (0.62, 0.62, 0.62, 1.0)
#: default colormap of the speed colouring (its slow end is blue, never confused with walls)
DEFAULT_CMAP = "plasma"
SPEED_LABEL = r"$|\mathbf{v}|\;/\;\sqrt{P_{\rm wall}/\rho_s}$"
TIME_LABEL = r"t\,/\sqrt{m/P_{\rm wall}}"  # mathtext, without the dollars

#: movie suffixes and the writer each needs
MOVIE_SUFFIXES = {".gif": "pillow", ".mp4": "ffmpeg"}


# ----------------------------------------------------------------------------- helpers
def _as_xy(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"x must have shape (N, 2), got {x.shape}")
    return x


def _speeds(v, n: int) -> np.ndarray | None:
    """|v| per grain from (N, 2) velocities, or (N,) speeds taken as given (absolute value)."""
    if v is None:
        return None
    v = np.asarray(v, dtype=float)
    if v.shape == (n, 2):
        return np.hypot(v[:, 0], v[:, 1])
    if v.shape == (n,):
        return np.abs(v)
    raise ValueError(f"v must have shape ({n}, 2) or ({n},), got {v.shape}")


def _box(box) -> tuple[tuple[float, float], tuple[float, float]] | None:
    if box is None:
        return None
    (xlo, xhi), (ylo, yhi) = box
    b = ((float(xlo), float(xhi)), (float(ylo), float(yhi)))
    if not (b[0][1] > b[0][0] and b[1][1] > b[1][0]):
        raise ValueError(f"box must be ((xlo, xhi), (ylo, yhi)) with lo < hi, got {box}")
    return b


def periodic_images(x: np.ndarray, radius: np.ndarray, box, periodic=(False, False)):
    """Positions wrapped into the box along periodic axes, plus one image on the far side for
    every grain that crosses a periodic edge (corner grains get their diagonal image too).

    Returns ``(xy, idx)``: the positions to draw and, for each, the index of its grain.
    """
    xy = np.array(x, dtype=float, copy=True)
    idx = np.arange(len(xy))
    if not any(periodic):
        return xy, idx
    if box is None:
        raise ValueError("periodic images need box=((xlo, xhi), (ylo, yhi))")
    for a in (0, 1):
        if not periodic[a]:
            continue
        lo, hi = box[a]
        L = hi - lo
        xy[:, a] = lo + np.mod(xy[:, a] - lo, L)
        r = radius[idx]
        low = xy[:, a] - r < lo  # crosses the low edge: image at +L
        high = xy[:, a] + r > hi  # crosses the high edge: image at -L
        add_lo, add_hi = xy[low].copy(), xy[high].copy()
        add_lo[:, a] += L
        add_hi[:, a] -= L
        xy = np.concatenate([xy, add_lo, add_hi])
        idx = np.concatenate([idx, idx[low], idx[high]])
    return xy, idx


def _auto_figsize(xlim, ylim, colorbar: bool) -> tuple[float, float]:
    aspect = (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
    ax_w, ax_h = 5.5, 5.5 * aspect
    if ax_h > 8.0:
        ax_h, ax_w = 8.0, max(8.0 / aspect, 1.5)
    ax_h = max(ax_h, 1.2)
    return round(ax_w + 1.0 + (1.3 if colorbar else 0.0), 1), round(ax_h + 1.1, 1)


# ----------------------------------------------------------------------------- the scene
class _Scene:
    """One figure with a wall-grain and a flowing-grain collection, updatable per frame."""

    def __init__(self, x, radius, kind, speed, *, box, periodic, title, vmax, extend, ax,
                 cmap, figsize, edge_width, vmin=0.0):
        x = _as_xy(x)
        n = len(x)
        self.n = n
        self.radius = np.broadcast_to(np.asarray(radius, dtype=float), (n,)).copy()
        if np.any(self.radius <= 0):
            raise ValueError("radius must be > 0")
        self.kind = np.broadcast_to(np.asarray(kind), (n,)).copy()
        self.wall = self.kind > 0
        self.box = _box(box)
        self.periodic = (bool(periodic[0]), bool(periodic[1]))
        if any(self.periodic) and self.box is None:
            raise ValueError("periodic=(...) needs box=((xlo, xhi), (ylo, yhi))")
        self.title = title
        self.colored = speed is not None

        xlim, ylim = self._limits(x)
        if ax is None:
            fs = figsize or _auto_figsize(xlim, ylim, self.colored)
            self.fig = Figure(figsize=fs, layout="constrained")
            FigureCanvasAgg(self.fig)
            self.ax = self.fig.add_subplot()
        else:
            self.ax, self.fig = ax, ax.figure
        ax = self.ax
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(r"$x/d$")
        ax.set_ylabel(r"$z/d$")

        if edge_width is None:  # thin outlines only where a grain is big enough on the page
            w_in = self.fig.get_size_inches()[0] * ax.get_position().width
            d_pt = 72.0 * w_in * 2.0 * float(np.median(self.radius)) / (xlim[1] - xlim[0])
            edge_width = 0.0 if d_pt < 4.0 else min(0.5, 0.06 * d_pt)
        self.norm = Normalize(float(vmin or 0.0), 1.0 if vmax is None else float(vmax))
        common = dict(units="xy", offset_transform=ax.transData, linewidths=edge_width)
        self.coll_wall = EllipseCollection([], [], [], offsets=np.empty((0, 2)),
                                           facecolors=[WALL_COLOR], edgecolors=[WALL_COLOR],
                                           **common)
        if self.colored:
            self.coll_flow = EllipseCollection([], [], [], offsets=np.empty((0, 2)),
                                               cmap=cmap, norm=self.norm,
                                               edgecolors=[(0.1, 0.1, 0.1, 0.6)], **common)
            self.coll_flow.set_array(np.empty(0))
        else:
            self.coll_flow = EllipseCollection([], [], [], offsets=np.empty((0, 2)),
                                               facecolors=[FLOW_GREY],
                                               edgecolors=[(0.1, 0.1, 0.1, 0.8)], **common)
        for c in (self.coll_flow, self.coll_wall):
            c.set_in_layout(False)
            ax.add_collection(c, autolim=False)
        if self.colored:
            self.cbar = self.fig.colorbar(self.coll_flow, ax=ax, label=SPEED_LABEL,
                                          extend=extend, shrink=0.9)

    def _limits(self, x):
        """Periodic axes show exactly the box; other axes the box grown to hold every grain."""
        rmax = float(self.radius.max()) if self.n else 0.5
        lims = []
        for a in (0, 1):
            if self.n:
                lo, hi = float(np.min(x[:, a] - self.radius)), float(np.max(x[:, a] + self.radius))
            else:
                lo, hi = 0.0, 1.0
            if self.box is not None:
                blo, bhi = self.box[a]
                if self.periodic[a]:
                    lo, hi = blo, bhi
                else:
                    lo, hi = min(lo, blo), max(hi, bhi)
            elif hi - lo <= 0:
                lo, hi = lo - rmax, hi + rmax
            lims.append((lo, hi))
        return lims

    def update(self, x, speed=None, t=None) -> None:
        x = _as_xy(x)
        if len(x) != self.n:
            raise ValueError(f"frame has {len(x)} grains, the scene {self.n}")
        xy, idx = periodic_images(x, self.radius, self.box, self.periodic)
        wall = self.wall[idx]
        for coll, sel in ((self.coll_wall, wall), (self.coll_flow, ~wall)):
            d = 2.0 * self.radius[idx[sel]]
            coll.set_offsets(xy[sel])
            coll.set_widths(d)
            coll.set_heights(d)
            coll.set_angles(np.zeros(len(d)))
        if self.colored:
            if speed is None:
                raise ValueError("this scene colours by speed: every frame needs v")
            self.coll_flow.set_array(speed[idx[~wall]])
        parts = [self.title] if self.title else []
        if t is not None:
            parts.append(f"${TIME_LABEL} = {float(t):.4g}$")
        self.ax.set_title("    ".join(parts))


#: percentiles of the flowing grains' speeds that set a snapshot's default colour scale: a
#: few rattlers at several v_wall would otherwise set the top of the scale and leave the
#: shear gradient in one colour
ROBUST_PERCENTILES = (2.0, 98.0)


def robust_range(speed: np.ndarray, kind) -> tuple[float, float]:
    """(vmin, vmax): :data:`ROBUST_PERCENTILES` of the flowing grains' speeds (kind == 0)."""
    s = np.asarray(speed, float)[np.broadcast_to(np.asarray(kind), np.shape(speed)) == 0]
    s = s[np.isfinite(s)]
    if not s.size:
        return 0.0, 1.0
    lo, hi = (float(v) for v in np.percentile(s, ROBUST_PERCENTILES))
    if not hi > lo:
        lo, hi = float(s.min()), float(s.max())
    if not hi > lo:
        hi = lo + (abs(lo) or 1.0)
    return lo, hi


def _extend(speed, kind, vmin, vmax) -> str:
    """The colourbar's arrows: which ends of the scale some flowing grain lies beyond."""
    s = np.asarray(speed, float)[np.broadcast_to(np.asarray(kind), np.shape(speed)) == 0]
    below, above = bool(np.any(s < vmin)), bool(np.any(s > vmax))
    return "both" if below and above else "min" if below else "max" if above else "neither"


def _save_figure(fig: Figure, path, dpi) -> Path:
    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=fmt))


# ----------------------------------------------------------------------------- public API
def render_snapshot(x, radius, kind, v=None, *, box=None, periodic=(False, False), title=None,
                    vmax=None, vmin=None, ax=None, path=None, dpi=150, cmap=DEFAULT_CMAP,
                    figsize=None, edge_width=None) -> Figure:
    """Draw one DEM state: every grain a true-size disk.

    x: (N, 2) positions in d; radius: scalar or (N,); kind: (N,) ints, 0 for flowing grains,
    > 0 for wall grains (drawn near black).  v: (N, 2) velocities or (N,) speeds in
    sqrt(P_wall / rho_s); flowing grains are coloured by |v| on ``cmap`` from ``vmin`` to
    ``vmax`` with a colourbar (arrows at an end some grains lie beyond), or grey if v is
    None.  Default scale: the 2nd to 98th percentile of the flowing grains' speeds
    (:data:`ROBUST_PERCENTILES`; one rattler at 3 v_wall does not set it); with ``vmax``
    alone, 0 to ``vmax``.
    box: ((xlo, xhi), (ylo, yhi)); along each axis with ``periodic`` true, positions are
    wrapped into the box and grains crossing its edges are drawn on the other side too.
    Axes are x/d and z/d with equal aspect.  ``ax``: draw into this Axes instead of a new
    figure.  ``path``: save there (format from the suffix, PNG if none) via a temporary file
    and os.replace, at ``dpi``.  ``edge_width``: outline width in points (default: thin
    outlines only when grains are at least 4 pt across).  Returns the Figure.
    """
    x = _as_xy(x)
    speed = _speeds(v, len(x))
    extend = "neither"
    if speed is not None:
        if vmax is None:
            lo, vmax = robust_range(speed, kind)
            vmin = lo if vmin is None else vmin
        vmin = 0.0 if vmin is None else vmin
        extend = _extend(speed, kind, vmin, vmax)
    scene = _Scene(x, radius, kind, speed, box=box, periodic=periodic, title=title, vmax=vmax,
                   vmin=vmin, extend=extend, ax=ax, cmap=cmap, figsize=figsize,
                   edge_width=edge_width)
    scene.update(x, speed)
    if path is not None:
        _save_figure(scene.fig, path, dpi)
    return scene.fig


def _movie_writer(path: Path, fps: float):
    from matplotlib import animation

    suffix = path.suffix.lower()
    allowed = ", ".join(f"'{s}' ({w})" for s, w in MOVIE_SUFFIXES.items())
    if suffix not in MOVIE_SUFFIXES:
        raise ValueError(f"unsupported movie suffix {path.suffix or '(none)'!r} in {str(path)!r}:"
                         f" allowed are {allowed}")
    if suffix == ".gif":
        try:
            import PIL  # noqa: F401  (matplotlib depends on Pillow, but say so clearly)
        except ImportError as exc:  # pragma: no cover
            raise ValueError(f"'.gif' movies need Pillow, which is not installed: {exc}") from exc
        return animation.PillowWriter(fps=fps)
    if not animation.FFMpegWriter.isAvailable():
        raise ValueError(f"'.mp4' movies need ffmpeg on PATH, which was not found; "
                         f"use '.gif' (Pillow) instead (allowed: {allowed})")
    return animation.FFMpegWriter(fps=fps, codec="h264", extra_args=["-pix_fmt", "yuv420p"])


def render_movie(frames: Iterable[dict], path, *, fps: float = 10, dpi: float = 100,
                 progress: Callable[[int, int | None], None] | None = None, **kw) -> Path:
    """Write a movie of DEM states: GIF (Pillow) or MP4 (ffmpeg, only if on PATH), by suffix.

    frames: a sequence or iterable of dicts with ``x`` (N, 2), optional ``v`` ((N, 2) or (N,))
    and optional ``t`` (shown in the title, in sqrt(m / P_wall)).  ``kw`` carries what stays
    constant: ``radius`` and ``kind`` (required) and any of ``box``, ``periodic``, ``title``,
    ``vmax``, ``vmin``, ``cmap``, ``figsize``, ``edge_width`` of :func:`render_snapshot`.
    Without ``vmax`` the colour scale is the 2nd to 98th percentile of the flowing speeds of
    all frames together when ``frames`` is a sequence, else of the first frame (the
    colourbar shows arrows: some grains lie beyond either end).  One figure is reused and only its collections' offsets, sizes and
    colours change per frame; MP4 frames stream to ffmpeg, while GIF frames are held by
    Pillow until the file is written (prefer MP4 for very long movies).
    ``progress(i, n)`` is called after frame i (1-based) of n (None for an iterator).
    The file is written under a temporary name in the same folder, then os.replace'd.
    Returns the path.
    """
    path = Path(path)
    writer = _movie_writer(path, fps)  # fail on a bad suffix before touching any frame
    try:
        radius, kind = kw.pop("radius"), kw.pop("kind")
    except KeyError as exc:
        raise TypeError(f"render_movie needs {exc.args[0]}= (constant over frames)") from None
    allowed = {"box", "periodic", "title", "vmax", "vmin", "cmap", "figsize", "edge_width"}
    if set(kw) - allowed:
        raise TypeError(f"unexpected keyword(s) {sorted(set(kw) - allowed)}; "
                        f"allowed: radius, kind, {', '.join(sorted(allowed))}")

    n_total = len(frames) if isinstance(frames, Sequence) else None
    it = iter(frames)
    try:
        first = next(it)
    except StopIteration:
        raise ValueError("render_movie needs at least one frame") from None
    x0 = _as_xy(first["x"])
    n = len(x0)
    speed0 = _speeds(first.get("v"), n)
    vmax, vmin, extend = kw.pop("vmax", None), kw.pop("vmin", None), "neither"
    if speed0 is not None:
        if vmax is not None:
            extend = "max" if not vmin else "both"
        elif n_total is not None:
            # the robust percentiles of every frame's flowing speeds together
            pooled = np.concatenate([_speeds(f.get("v"), n) for f in frames])
            lo, vmax = robust_range(pooled, np.tile(np.broadcast_to(kind, (n,)), n_total))
            vmin = lo if vmin is None else vmin
            extend = "both"
        else:
            lo, vmax = robust_range(speed0, kind)
            vmin, extend = (lo if vmin is None else vmin), "both"
    scene = _Scene(x0, radius, kind, speed0, box=kw.get("box"),
                   periodic=kw.get("periodic", (False, False)), title=kw.get("title"),
                   vmax=vmax, vmin=vmin, extend=extend, ax=None,
                   cmap=kw.get("cmap", DEFAULT_CMAP), figsize=kw.get("figsize"),
                   edge_width=kw.get("edge_width"))

    def write(tmp: Path) -> None:
        with writer.saving(scene.fig, str(tmp), dpi):
            for i, f in enumerate(itertools.chain([first], it), start=1):
                scene.update(f["x"], _speeds(f.get("v"), n), f.get("t"))
                writer.grab_frame()
                if progress is not None:
                    progress(i, n_total)

    return atomic_write(path, write)
