"""A run store anyone can open (issue 17, item 6): a real store written by a tiny run opens
with zarr and xarray alone -- in a process that cannot import granflow and whose zarr knows
no granflow codec -- with consolidated metadata, coordinates, units, and its run-length
encoded snapshots readable from their plain pairs; a store of another format is refused."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"
TINY = {"geometry.sizes": [10.0], "geometry.length_over_d": 10.0, "sweep.v_tilde": [0.2],
        "run.dt_over_tau_c": 0.05, "run.steady_displacement_over_d": 10.0,
        "run.average_displacement_over_d": 10.0, "run.snapshots": 4}

# Run in a fresh interpreter: every granflow import fails, and zarr's codec entry points
# leave granflow's out, so the store must be readable by zarr, xarray and numpy alone.
WITHOUT_GRANFLOW = textwrap.dedent('''
    import importlib.metadata as md
    import sys

    class NoGranflow:
        def find_spec(self, name, path=None, target=None):
            if name == "granflow" or name.startswith("granflow."):
                raise ImportError(f"granflow is not installed here ({name})")
            return None

    sys.meta_path.insert(0, NoGranflow())
    _entry_points = md.entry_points

    def entry_points(**kw):
        eps = _entry_points(**kw)
        if isinstance(eps, dict):       # (Python < 3.12, no arguments: grouped)
            eps = [e for group in eps.values() for e in group]
        return md.EntryPoints(e for e in eps if not e.value.startswith("granflow"))

    md.entry_points = entry_points

    import json, warnings
    import numpy as np, xarray as xr, zarr

    store, pid, mode = sys.argv[1:4]
    warnings.simplefilter("error")      # a plain open_zarr must not warn
    out = {}
    for g in ("series", "fields", "snapshots"):
        ds = xr.open_zarr(store, group=f"points/{pid}/{g}")
        out[g] = {"coords": sorted(ds.coords), "dims": dict(ds.sizes),
                  "attrs": {k: {a: str(v.attrs.get(a)) for a in ("units", "long_name")}
                            for k, v in ds.variables.items()}}
    snaps = xr.open_zarr(store, group=f"points/{pid}/snapshots")
    # the layout of docs/store.md: the array is its run values repeated by its run lengths
    kind = np.repeat(snaps["kind_run_values"].values, snaps["kind_run_lengths"].values)
    out["kind"] = kind.reshape(snaps["kind_run_values"].attrs["rle"]["shape"]).tolist()
    out["x_last"] = snaps["x"].isel(frame=-1).values.tolist()
    out["mu_wall"] = xr.open_zarr(store, group=f"points/{pid}/series")["mu_wall"].values.tolist()
    root = zarr.open_group(store, mode="r")
    out["units"] = {p: a.attrs.get("units") for p, a in root.arrays()} | {
        p: a.attrs.get("units") for p, a in root.members(max_depth=None) if isinstance(a, zarr.Array)}
    out["groups"] = sorted(p for p, n in root.members(max_depth=None) if isinstance(n, zarr.Group))
    out["granflow_imported"] = any(m.split(".")[0] == "granflow" for m in sys.modules)
    print(json.dumps(out))
''')


def _tiny_run(folder: Path):
    from granflow.runner.sweep import plan, run_task
    from granflow.spec import load_spec
    from granflow.store import RunStore

    folder.mkdir(parents=True)
    spec = load_spec(SHEAR, overrides=TINY)
    store = folder / "store.zarr"
    RunStore.create(str(store), spec.to_dict(), {})
    (task,) = plan(spec, {"path": str(SHEAR), "profile": None, "overrides": TINY}, str(store))
    run_task(task)
    return store, task["id"]


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    base = tmp_path_factory.mktemp("open")
    return {"new": _tiny_run(base / "new")}


def _without_granflow(store, pid, mode="read"):
    out = subprocess.run([sys.executable, "-I", "-c", WITHOUT_GRANFLOW, str(store), pid, mode],
                         capture_output=True, text=True, timeout=300, cwd="/")
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_store_opens_with_zarr_and_xarray_alone(stores):
    from granflow.store import RunStore

    store, pid = stores["new"]
    got = _without_granflow(store, pid)
    assert not got["granflow_imported"]
    pt = RunStore.open(store).point(pid)
    # the categorical array from its plain pair equals granflow's own reader
    assert np.array_equal(np.asarray(got["kind"]), pt.read_snapshot(-1)["kind"])
    assert np.array_equal(np.asarray(got["x_last"]), pt.read_snapshot(-1)["x"])
    assert np.array_equal(np.asarray(got["mu_wall"]), pt.read_series("series")["mu_wall"])
    # t and the profile position are coordinates; every variable has units and a long name
    assert "t" in got["series"]["coords"] and "step" in got["series"]["coords"]
    assert got["fields"]["coords"] == ["z"] and "line" not in got["fields"]["dims"]
    assert "t" in got["snapshots"]["coords"]
    for g in ("series", "fields", "snapshots"):
        for name, attrs in got[g]["attrs"].items():
            assert attrs["units"] != "None" and attrs["long_name"] != "None", (g, name)
    assert got["series"]["attrs"]["t"]["units"] == "d sqrt(rho_s/P_wall)"
    assert got["fields"]["attrs"]["z"]["units"] == "d"
    # every array of the store has units; no group is doubled (series/series)
    assert got["units"] and all(u for u in got["units"].values()), got["units"]
    assert not [g for g in got["groups"] if "series/series" in g]
    assert f"points/{pid}/series" in got["groups"]


@pytest.mark.parametrize("found", [{"format": 1}, {"format": 2}, {"format": 3, "chunks": "all"}])
def test_a_store_of_another_format_is_refused(tmp_path, found):
    """Only the layout written is read: another one is refused in one line that names the
    file, the format found and the one read, also by the command line (no traceback)."""
    from granflow.store import RunStore

    run = RunStore.create(tmp_path / "r.zarr", {"experiment": {"config": "annular"}})
    meta = run.path / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["attributes"]["granflow_store"] = found
    meta.write_text(json.dumps(doc))
    with pytest.raises(ValueError) as exc:
        RunStore.open(run.path)
    text = str(exc.value)
    assert str(meta) in text and json.dumps(found) in text
    assert '{"format": 2, "chunks": "all"}' in text
    cli = subprocess.run([sys.executable, "-m", "granflow.cli", "info", str(run.path)],
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 2 and "Traceback" not in cli.stderr
    assert cli.stderr.strip().splitlines() == [f"granflow: error: {text}"]


def test_plain_open_does_not_warn_and_finished_point_keeps_one_checkpoint(tmp_path):
    xr = pytest.importorskip("xarray")
    from granflow.store import RunStore

    run = RunStore.create(tmp_path / "r.zarr", {"experiment": {"config": "annular"}})
    pt = run.point("p")
    for k in range(3):
        pt.append_series("s", {"t": float(k), "E": 1.0})
        pt.write_checkpoint({"x": np.full(4, float(k))}, {"step": k})
    assert len(pt.checkpoint_names()) == 2            # while it runs: KEEP_CHECKPOINTS
    pt.write_field("v", np.zeros(5), ("r",), {"r": np.arange(5.0)})   # the writer names it
    pt.mark_done({"ok": True})
    assert pt.checkpoint_names() == ["c00000002"] and pt.read_checkpoint()[1] == {"step": 2}
    assert pt.problems(checkpoints="all") == []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_zarr(run.path, group="points/p/fields")   # consolidated: no warning
        assert list(ds.coords) == ["r"] and ds["v"].dims == ("r",)
        assert xr.open_zarr(run.path, group="points/p/s").sizes["t"] == 3
    assert np.array_equal(pt.read_field("line"), np.arange(5.0))


@pytest.fixture(scope="module")
def plain_python(tmp_path_factory):
    """The Python of a new virtual environment with only zarr and xarray installed (and what
    pip installs for them: numpy, pandas, ...), as a colleague without granflow has it."""
    env = tmp_path_factory.mktemp("plain-env")
    subprocess.run([sys.executable, "-m", "venv", str(env)], check=True, timeout=300)
    py = env / "bin" / "python"
    r = subprocess.run([str(py), "-m", "pip", "install", "--quiet", "zarr>=3", "xarray"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"pip could not install zarr and xarray: {r.stderr[-2000:]}"
    return py


def test_store_opens_in_an_environment_with_only_zarr_and_xarray(stores, plain_python):
    from granflow.store import RunStore

    # (isolated, -I: no PYTHONPATH nor user site, which could put a granflow checkout on the path)
    r = subprocess.run([str(plain_python), "-I", "-c", "import importlib.util as u, json; print("
                        "json.dumps([u.find_spec(m) is not None for m in ('granflow', 'taichi')]))"],
                       capture_output=True, text=True, timeout=120, cwd="/")
    assert json.loads(r.stdout) == [False, False], r.stdout + r.stderr
    store, pid = stores["new"]
    out = subprocess.run([str(plain_python), "-I", "-c", WITHOUT_GRANFLOW, str(store), pid,
                          "read"], capture_output=True, text=True, timeout=300, cwd="/")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    pt = RunStore.open(store).point(pid)
    assert np.array_equal(np.asarray(got["kind"]), pt.read_snapshot(-1)["kind"])
    assert np.array_equal(np.asarray(got["x_last"]), pt.read_snapshot(-1)["x"])
    assert np.array_equal(np.asarray(got["mu_wall"]), pt.read_series("series")["mu_wall"])
    assert got["fields"]["coords"] == ["z"] and "t" in got["series"]["coords"]
