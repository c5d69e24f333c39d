"""`granflow bench` runs from the command line; the packing generator is reproducible and sound.

One small packing (N = 300) is prepared by the CLI into a private cache; the packing tests
reuse that file and regenerate it in-process to check reproducibility.  (No timing
assertions: the machine may be shared.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from granflow.scenes import Packing, PackingParams, planar_packing

ROOT = Path(__file__).resolve().parents[1]
N = 300


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    cache = tmp_path_factory.mktemp("granflow-cache")
    env = dict(os.environ, GRANFLOW_CACHE=str(cache))
    r = subprocess.run([sys.executable, "-m", "granflow.cli", "bench", "--grains", str(N),
                        "--steps", "200", "--json"], capture_output=True, text=True, env=env,
                       cwd=ROOT, timeout=600)
    return r, cache


@pytest.fixture(scope="module")
def cached_packing(cli_run):
    _, cache = cli_run
    files = sorted((cache / "packings").glob(f"planar-N{N}-s0-*.npz"))
    assert len(files) == 1, files
    return Packing.load(files[0])


def test_bench_cli_json(cli_run):
    r, _ = cli_run
    assert r.returncode == 0, r.stderr[-3000:]
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    res = json.loads(lines[-1])
    for key in ("grains", "steps", "seconds", "grain_steps_per_s", "steps_per_s",
                "contacts_per_grain"):
        assert key in res, key
        assert res[key] > 0, (key, res[key])
    assert res["grains"] == N and res["steps"] == 200
    assert res["grain_steps_per_s"] == pytest.approx(N * 200 / res["seconds"])
    assert res["rebuilds"] >= 0 and res["precision"] == "float64"


def test_packing_reproducible(cached_packing):
    fresh = planar_packing(N, 0, cache=False)
    assert fresh.params == cached_packing.params
    for k in ("x", "radius", "kind", "v", "omega"):
        np.testing.assert_array_equal(getattr(fresh, k), getattr(cached_packing, k), err_msg=k)
    assert fresh.y_top == cached_packing.y_top and fresh.L == cached_packing.L


def test_packing_dense_and_sound(cached_packing):
    pk = cached_packing
    assert 0.78 <= pk.phi <= 0.86
    n_free = pk.n_free
    assert n_free == N and np.all(pk.kind[:n_free] == 0)
    assert np.all(np.diff(pk.kind) >= 0)  # free, bottom wall, top wall
    d = 2 * pk.radius[:n_free]
    assert d.min() >= 0.8 - 1e-12 and d.max() <= 1.2 + 1e-12
    # walls: L touching grains of the grains' polydispersity tiling the periodic length
    for w in (1, 2):
        sel = pk.kind == w
        r = pk.radius[sel]
        assert sel.sum() == pk.L and np.isclose(2 * r.sum(), pk.L)
        assert 0.35 < r.min() and r.max() < 0.65 and r.std() > 0.02   # rough, not equal
        order = np.argsort(pk.x[sel, 0])
        gaps = np.diff(pk.x[sel, 0][order]) - (r[order][1:] + r[order][:-1])
        assert np.allclose(gaps, 0.0, atol=1e-9)                       # touching
    (xlo, xhi), (ylo, yhi) = pk.bounds()
    assert np.all((pk.x[:, 0] >= xlo) & (pk.x[:, 0] < xhi))
    assert np.all((pk.x[:, 1] > ylo) & (pk.x[:, 1] < yhi))
    # no overlap beyond a small tolerance (k_n / P = 1e4: overlaps ~ 1e-4 d)
    tree = cKDTree(np.c_[pk.x[:, 0] % pk.L, pk.x[:, 1] - ylo], boxsize=[pk.L, 1e9])
    pairs = tree.query_pairs(1.2, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    dx = pk.x[j] - pk.x[i]
    dx[:, 0] -= pk.L * np.round(dx[:, 0] / pk.L)
    overlap = pk.radius[i] + pk.radius[j] - np.hypot(dx[:, 0], dx[:, 1])
    both_wall = (pk.kind[i] > 0) & (pk.kind[j] > 0)
    assert overlap[~both_wall].max() < 5e-3
    assert (overlap[~both_wall] > 0).sum() > N  # it is a contact network, not a gas
    # relaxed: at the servo pressure, nearly at rest
    assert abs(pk.info["wall_pressure"] - 1.0) < 0.05
    assert pk.info["ke_per_grain"] < 1e-5


def test_tiled_packing(cached_packing):
    pk = cached_packing
    t = pk.tiled_x(3)
    assert t.n_total == 3 * pk.n_total and t.L == 3 * pk.L and t.n_free == 3 * pk.n_free
    assert np.all(np.diff(t.kind) >= 0)
    assert t.phi == pytest.approx(pk.phi, rel=1e-12)


def test_params_key_changes_with_parameters():
    a = PackingParams(n_grains=300)
    assert a.key() == PackingParams(n_grains=300).key()
    assert a.key() != PackingParams(n_grains=300, seed=1).key()
    assert a.key() != PackingParams(n_grains=300, kn=1e5).key()


def test_bench_parallel_loop_on_two_threads_follows_the_serial_run(cli_run):
    """`granflow bench --loop parallel --threads 2` (the GPU design, its loops split between
    two CPU threads) reports its loop and measures the same scene: the same trajectory to
    round-off, so the same wall pressure and kinetic energy as the serial run."""
    r, cache = cli_run
    env = dict(os.environ, GRANFLOW_CACHE=str(cache))
    p = subprocess.run([sys.executable, "-m", "granflow.cli", "bench", "--grains", str(N),
                        "--steps", "200", "--json", "--loop", "parallel", "--threads", "2"],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    par = json.loads([ln for ln in p.stdout.splitlines() if ln.strip()][-1])
    ser = json.loads([ln for ln in r.stdout.splitlines() if ln.strip()][-1])
    assert (par["loop"], par["threads"], ser["loop"]) == ("parallel", 2, "serial")
    assert par["rebuilds_all"] == ser["rebuilds_all"]
    for key in ("wall_pressure", "kinetic_energy_per_grain"):
        assert par[key] == pytest.approx(ser[key], rel=1e-8), key
