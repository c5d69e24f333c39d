"""The Python API: what ``granflow run`` does, from a script or a notebook.

    import granflow.api as gf

    spec = gf.load("experiments/planar_shear.toml", profile="quick",
                   overrides={"sweep.v_tilde": [0.1]})
    point = gf.run_point(spec, size=0, value=0.1)       # one point, in memory
    point.result["mu_wall"], point.series, point.profiles  # dict, xarray Datasets
    run = gf.run(spec, "runs/my-sweep", workers=2)        # the whole sweep, stored
    run.results["mu_I"], run.point("s0-0.1").series      # results.json, stored data
    ramp = gf.run_ramp(spec, size=0, direction="up", mu_applied=[0.2, 0.3, 0.4])
    ramp.result["bound_lo"], ramp.result["steps_held"]   # stress-controlled ramp
    gf.export_point("runs/my-sweep", "s0-0.1", "lammps", out="lmp/")   # docs/interop.md

Datasets carry the paper's names: series over ``t`` (mu_wall, tau_wall, P_meas, ekin, gap),
profiles over ``z`` (channel scenes) or ``r`` (annulus) with error bars as ``<name>_err``.
Everything here calls the same code as the CLI (spec loader, scenes, runner, store).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def load(path, profile: str | None = None, overrides: dict | None = None):
    """A validated spec (``granflow.spec.load_spec``); ``overrides`` as {"run.snapshots": 50}."""
    from granflow.spec import load_spec

    spec = load_spec(path, profile=profile, overrides=overrides)
    # (the spec is frozen; the reference is what worker processes reload the spec from)
    object.__setattr__(spec, "_api_ref", {"path": str(Path(path).resolve()), "profile": profile,
                                          "overrides": dict(overrides or {})})
    return spec


def _var(dim: str, name: str, values):
    """An xarray variable with the store's ``long_name`` and ``units`` (granflow.store.names)."""
    from granflow.store.names import array_attrs

    return (dim, np.asarray(values), array_attrs(name))


def _series_dataset(series: dict):
    import xarray as xr

    return xr.Dataset({k: _var("t", k, v) for k, v in series.items() if k != "t"},
                      coords={"t": _var("t", "t", series["t"])})


def _profiles_dataset(prof: dict, radial: bool):
    import xarray as xr

    dim = "r" if radial else "z"
    data = {k: _var(dim, k, v) for k, v in prof.items()
            if k not in ("coord", "frames") and np.ndim(v) == 1}
    return xr.Dataset(data, coords={dim: _var(dim, dim, prof["coord"])},
                      attrs={"frames": int(prof.get("frames", 0))})


@dataclass
class PointResult:
    """One point: the result dict (as in results.json), its series and profiles."""

    result: dict
    series: object        # xarray.Dataset over t
    profiles: object      # xarray.Dataset over z or r


def _check_size(spec, size: int) -> None:
    if not 0 <= size < len(spec.geometry.sizes):
        raise ValueError(f"size index {size} out of range: geometry.sizes has "
                         f"{len(spec.geometry.sizes)} entries")


def run_point(spec, size: int = 0, value: float | None = None, *, progress=None) -> PointResult:
    """Run one point of ``spec`` (size index, sweep value; default: the first) in memory."""
    from granflow.runner.run import run_point as _run_point

    pr = _run_point(spec, size, value, progress=progress)
    res = pr.result()
    prof = pr.sampler.averages()
    return PointResult(res, _series_dataset(pr.series()),
                       _profiles_dataset(prof, pr.scene.polar))


def run_ramp(spec, size: int = 0, direction: str = "down", mu_applied=None, *,
             progress=None) -> PointResult:
    """One stress-controlled ramp (:mod:`granflow.runner.ramp`) of ``spec`` in memory:
    ``direction`` "down" (cessation) or "up" (start-up), over ``mu_applied`` (default the
    spec's ``stress.mu_applied``).  The result's ``steps_held`` lists each held value."""
    from granflow.runner.ramp import ramp_for
    from granflow.scenes import build_scene

    if spec.stress.mu_applied is None:
        raise ValueError(f"{spec.experiment.config} has no stress-controlled wall")
    values = spec.stress.mu_applied if mu_applied is None else [float(m) for m in mu_applied]
    if not len(values):
        raise ValueError("no applied stress ratios: give mu_applied or set stress.mu_applied")
    _check_size(spec, size)
    rr = ramp_for(build_scene(spec, size), spec, direction, values)
    while not rr.finished:
        rr.advance(max_chunks=10)
        if progress is not None:
            progress(rr.fraction)
    return PointResult(rr.result(), _series_dataset(rr.series()), None)


class StoredPoint:
    def __init__(self, store, pid: str):
        self._pt = store.point(pid)
        self.id = pid

    @property
    def result(self) -> dict | None:
        return self._pt.result

    @property
    def series(self):
        return _series_dataset(self._pt.read_series("series"))

    @property
    def profiles(self):
        import xarray as xr

        names = [n for n in self._pt.field_names() if n not in ("box", "periodic")]
        dim = self._pt.profile_dim()                # z or r
        if dim is None:
            raise LookupError(f"point {self.id!r} has no profiles stored (it has not finished "
                              f"its averaging window)")
        coord = self._pt.read_field("line")
        return xr.Dataset({n: _var(dim, n, self._pt.read_field(n)) for n in names},
                          coords={dim: _var(dim, dim, coord)})

    def snapshot(self, k: int = -1) -> dict:
        return self._pt.read_snapshot(k)


@dataclass
class Run:
    """A run folder: results.json and the store's points."""

    path: Path

    @property
    def results(self) -> dict:
        return json.loads((self.path / "results.json").read_text())

    def _store(self):
        from granflow.store import RunStore

        return RunStore.open(str(self.path / "store.zarr"))

    def points(self) -> list[str]:
        return self._store().points()

    def point(self, pid: str) -> StoredPoint:
        st = self._store()
        if pid not in st.points():
            raise KeyError(f"no point {pid!r}; the run has {', '.join(st.points())}")
        return StoredPoint(st, pid)


def open_run(path) -> Run:
    """A finished run folder (results.json, store.zarr), as :func:`run` returns it."""
    path = Path(path)
    if not (path / "results.json").exists():
        raise FileNotFoundError(f"{path} is not a finished run folder (no results.json)")
    return Run(path)


def run(spec, out, *, workers: int = 1, scheduler: str | None = None, resume: bool = False,
        overwrite: bool = False, say=None) -> Run:
    """The whole sweep of ``spec`` into the run folder ``out`` (as ``granflow run``): a folder
    that holds a run is refused (ValueError) unless ``resume`` or ``overwrite``."""
    from granflow.runner.run import run_spec

    ref = getattr(spec, "_api_ref", None)
    if ref is None:
        raise ValueError("run() needs a spec from granflow.api.load (it records the file the "
                         "workers reload)")
    run_spec(spec, ref, Path(out), resume=resume, workers=workers, scheduler=scheduler,
             ngf_only=False, say=say or (lambda m: None), overwrite=overwrite)
    return Run(Path(out))


def export_point(run_dir, point: str, fmt: str = "dump", *, frame: int | None = None,
                 all_frames: bool = False, out=".", pair: str = "hooke") -> list[Path]:
    """Write a stored point as ``fmt`` ("lammps": data file + input deck; "dump", "xyz":
    snapshots for OVITO) into the folder ``out``, as ``granflow export``; returns the paths
    (:func:`granflow.interop.export_point`, docs/interop.md)."""
    from granflow.interop import export_point as _export

    return _export(run_dir, point, fmt, frame=frame, all_frames=all_frames, out=out, pair=pair)
