"""Export a run-store point (or a live engine) to LAMMPS, a LAMMPS dump or extended XYZ.

    export_point("runs/planar_shear-quick", "s0-0.1", "lammps", out="lmp/")   # last frame
    export_point("runs/planar_shear-quick", "s0-0.1", "dump", all_frames=True, out="ovito/")

The files are written under temporary names and renamed into place only when all of them
are complete, so an error (a bad frame, a full disk, Ctrl-C) leaves nothing half-written.

What a stored point provides: its snapshots (every grain's x and v at each averaging sample,
the radii and kinds, the box), the spec of the run (``spec.resolved.toml`` of the run folder,
else the store's own copy) and the point's size index and sweep value, from which the scene
is rebuilt (:func:`granflow.scenes.build_scene`) for the LAMMPS deck's parameters.
Snapshots hold no spins: a LAMMPS data file of a stored frame gets the spins of the point's
checkpoint when that checkpoint is of the same step, else zero (they relax within a few
collision times); the contact histories start at zero in LAMMPS either way.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from granflow.interop.state import GrainState, params_from_scene

FORMATS = ("lammps", "dump", "xyz")
SUFFIX = {"dump": ".lammpstrj", "xyz": ".xyz"}


class ExportError(ValueError):
    """Bad input to an export (unknown point, frame out of range, ...): one clear line."""


# ---------------------------------------------------------------------- atomic files
def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


class _Files:
    """Open output files under temporary names; rename them all at the end, or remove
    them all if anything failed."""

    def __init__(self):
        self._open: list[tuple[Path, Path, object]] = []

    def open(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
        os.chmod(tmp, 0o666 & ~_umask())   # (mkstemp makes it private; a plain file is not)
        fh = os.fdopen(fd, "w")
        self._open.append((path, Path(tmp), fh))
        return fh

    def commit(self) -> list[Path]:
        for _, _, fh in self._open:
            fh.close()
        for path, tmp, _ in self._open:
            os.replace(tmp, path)
        return [p for p, _, _ in self._open]

    def abort(self) -> None:
        for _, tmp, fh in self._open:
            fh.close()
            tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_outputs():
    """``with atomic_outputs() as files: fh = files.open(path); ...``; ``files.written``
    lists the paths once the block has completed."""
    f = _Files()
    try:
        yield f
    except BaseException:
        f.abort()
        raise
    f.written = f.commit()


# ---------------------------------------------------------------------- stored points
def open_point(run_dir, point_id: str):
    """(run folder, RunStore, PointStore) of a run folder (or its ``store.zarr``)."""
    from granflow.store import RunStore

    run_dir = Path(run_dir)
    store_path = run_dir / "store.zarr" if (run_dir / "store.zarr").is_dir() else run_dir
    try:
        store = RunStore.open(store_path)
    except (FileNotFoundError, ValueError) as exc:
        raise ExportError(f"{run_dir}: not a granflow run folder or run store ({exc})") from None
    points = store.point_dirs()
    if point_id not in points:
        raise ExportError(f"no point {point_id!r} in {store_path}; it has: "
                          f"{', '.join(points) or '(none)'}")
    folder = store_path.parent if store_path.name == "store.zarr" else store_path
    point = store.point(point_id) if store.has_point(point_id) else None
    # what an export reads (snapshots, box, a checkpoint's spins), read back whole first, so
    # that a damaged store is named, not exported wrong or failed with a traceback
    probs = point.problems(series=False) if point is not None else \
        [(f"points/{point_id}/zarr.json", "missing")]
    if probs:
        from granflow.store import StoreDamaged

        raise ExportError(f"{StoreDamaged.from_problems(store_path, probs)}; `granflow run SPEC "
                          f"--out RUN --resume` computes the damaged points again (and keeps "
                          f"the others)")
    # and as written: an export hands the data on to other tools, so a finished point's
    # snapshots and fields that no longer match their digests are not exported
    # (the checkpoint whose spins it may read: problems() above checked its digests)
    from granflow.store.digests import check_point

    bad = check_point(point, result=False, under=("snapshots", "fields"))
    if bad:
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise ExportError(f"{store_path}: {bad[0].line()}{more}; nothing was exported "
                          f"(`granflow info --verify {folder}` lists every change)")
    return folder, store, point


def run_spec(folder: Path, store):
    """The run's resolved spec: ``spec.resolved.toml`` of the run folder, else the copy the
    store holds (written when the run started)."""
    from granflow.spec import load_spec
    from granflow.spec.toml_writer import format_key, format_value

    path = folder / "spec.resolved.toml"
    if path.is_file():
        return load_spec(path)
    lines = []
    for sec, table in store.spec.items():
        lines.append(f"[{sec}]")
        lines += [f"{format_key(k)} = {format_value(v)}" for k, v in table.items()
                  if v is not None]
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "spec.toml"
        p.write_text("\n".join(lines) + "\n")
        return load_spec(p)


def frame_index(point, frame: int | None) -> int:
    """The snapshot index ``frame`` (None: the last) checked against the point's range."""
    n = point.n_snapshots
    if n == 0:
        raise ExportError(f"point {point.id!r} has no snapshots yet")
    k = n - 1 if frame is None else int(frame)
    if not -n <= k < n:
        raise ExportError(f"--frame {k} out of range: point {point.id!r} has {n} snapshots "
                          f"(0..{n - 1}, or -{n}..-1 counting from the end)")
    return k % n


def stored_state(point, k: int, dt: float | None = None) -> GrainState:
    """Snapshot ``k`` of a stored point as a GrainState (spins from a checkpoint of the same
    step, if there is one)."""
    f = point.read_snapshot(k)
    t = float(np.asarray(f.get("t", f.get("time", 0.0))))
    step = int(round(t / dt)) if dt else None
    box = tuple(map(tuple, point.read_field("box")))
    periodic = tuple(bool(p) for p in point.read_field("periodic"))
    extra = {"stress": f["stress"]} if "stress" in f else {}
    return GrainState(x=f["x"], v=f["v"], radius=f["radius"], kind=f["kind"], box=box,
                      periodic=periodic, time=t, step=step,
                      omega=_checkpoint_spins(point, step, f["x"].shape[0]), extra=extra,
                      title=f"granflow point {point.id} frame {k}")


def _checkpoint_spins(point, step, n):
    info = point.checkpoint_info()
    if step is None or info is None or info.get("step") != step:
        return None
    state, _ = point.read_checkpoint()
    om = state.get("engine--om")
    return None if om is None or np.shape(om) != (n,) else np.asarray(om, dtype=float)


# ---------------------------------------------------------------------- writers
def write_snapshots(files, path: Path, states, fmt: str, wall_names=()) -> None:
    """Frames ``states`` into one dump or XYZ file opened through ``files``."""
    from granflow.interop.dump import write_dump_frame
    from granflow.interop.xyz import write_xyz_frame

    fh = files.open(path)
    for k, st in enumerate(states):
        if fmt == "dump":
            write_dump_frame(fh, st, step=k)
        else:
            write_xyz_frame(fh, st, step=k, wall_names=wall_names)


def write_lammps_inputs(files, out: Path, stem: str, state: GrainState, params, *,
                        pair: str = "hooke", nsteps: int = 10000, every: int = 1000) -> dict:
    """``<stem>.data`` and ``<stem>.in`` (its deck, writing ``<stem>.walls.txt``) under
    ``out``; returns their paths."""
    from granflow.interop.lammps import deck_text, write_data

    paths = {"data": out / f"{stem}.data", "deck": out / f"{stem}.in",
             "walls": out / f"{stem}.walls.txt"}
    deck = deck_text(params, paths["data"].name, pair=pair, nsteps=nsteps, every=every,
                     walls_file=paths["walls"].name, dump_file=f"{stem}.lammpstrj")
    write_data(files.open(paths["data"]), state)
    files.open(paths["deck"]).write(deck)
    return paths


def export_point(run_dir, point_id: str, fmt: str, *, frame: int | None = None,
                 all_frames: bool = False, out=".", pair: str = "hooke") -> list[Path]:
    """Write point ``point_id`` of the run ``run_dir`` as ``fmt`` into the folder ``out``.

    dump / xyz: frame ``frame`` (default the last) as ``<id>-frame<k>.<ext>``, or with
    ``all_frames`` every snapshot in ``<id>.<ext>``.  lammps: ``<id>-frame<k>.data`` and the
    deck ``<id>-frame<k>.in`` (parameters of the point's scene at its sweep value; run
    length and block size those of the point's averaging phase).  Returns the paths.
    """
    if fmt not in FORMATS:
        raise ExportError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if all_frames and frame is not None:
        raise ExportError("give --frame K or --all, not both")
    if all_frames and fmt == "lammps":
        raise ExportError("--all is for the snapshot formats (dump, xyz); a LAMMPS data file "
                          "holds one state: pick it with --frame K")
    folder, store, point = open_point(run_dir, point_id)
    ks = list(range(frame_index(point, 0), point.n_snapshots)) if all_frames else \
        [frame_index(point, frame)]
    spec = run_spec(folder, store)
    from granflow.scenes.base import spec_dt

    dt = spec_dt(spec)
    out = Path(out)
    with atomic_outputs() as files:
        if fmt == "lammps":
            from granflow.interop.lammps import PAIR_STYLES

            if pair not in PAIR_STYLES:
                raise ExportError(f"--pair must be one of {', '.join(PAIR_STYLES)}, got {pair!r}")
            scene, value, (_, n_average, every) = point_scene(spec, point)
            params = params_from_scene(scene, value, label=f"point {point_id} of {folder} "
                                       f"({scene.config}, value {value:g}), frame {ks[0]}")
            write_lammps_inputs(files, out, f"{point_id}-frame{ks[0]}",
                                stored_state(point, ks[0], dt), params, pair=pair,
                                nsteps=n_average, every=every)
        else:
            name = point_id if all_frames else f"{point_id}-frame{ks[0]}"
            write_snapshots(files, out / (name + SUFFIX[fmt]),
                            (stored_state(point, k, dt) for k in ks), fmt)
    return files.written


def point_scene(spec, point):
    """(scene, sweep value, (steady, averaging, interval) steps) of a stored point, rebuilt
    from the spec (:func:`granflow.scenes.base.sampling`)."""
    from granflow.scenes import build_scene
    from granflow.scenes.base import sampling

    attrs = point.attrs
    if "index" not in attrs or "value" not in attrs:
        raise ExportError(f"point {point.id!r} has no size index / sweep value in its "
                          f"attributes (got {sorted(attrs)})")
    scene = build_scene(spec, int(attrs["index"]))
    value = float(attrs["value"])
    return scene, value, sampling(scene, spec.run, value)


def export_engine(eng, fmt: str, out, stem: str, *, scene=None, value: float | None = None,
                  pair: str = "hooke", nsteps: int = 10000, every: int = 1000) -> list[Path]:
    """Write the current state of a live engine as ``fmt`` (``<stem>.<ext>``, or for lammps
    ``<stem>.data`` + ``<stem>.in``).  The deck's parameters: those of ``scene`` at sweep
    ``value`` when given (:func:`params_from_scene`, the steady-state drive), else the
    engine's current ones (:func:`params_from_engine`)."""
    from granflow.interop.state import params_from_engine, state_from_engine

    if fmt not in FORMATS:
        raise ExportError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    state = state_from_engine(eng, title=f"granflow {stem}")
    out = Path(out)
    with atomic_outputs() as files:
        if fmt == "lammps":
            params = (params_from_scene(scene, value, label=stem) if scene is not None
                      else params_from_engine(eng, label=stem))
            write_lammps_inputs(files, out, stem, state, params, pair=pair, nsteps=nsteps,
                                every=every)
        else:
            write_snapshots(files, out / (stem + SUFFIX[fmt]), [state], fmt,
                            wall_names=[w.name for w in eng.effects.walls])
    return files.written
