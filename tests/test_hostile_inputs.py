"""Bad input and hostile conditions get one clear line, a non-zero exit and nothing written:
a size whose engine cannot fit in memory (refused from an estimate, before anything is
prepared), a packing cache that cannot be written, an --out under a file, a truncated packing
file in the cache (rebuilt), and a full disk while a checkpoint is written (the previous
checkpoint survives)."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import granflow.api as gf
from granflow.runner.advice import BYTES_PER_GRAIN, memory_refusal, physical_memory
from granflow.scenes import cache
from granflow.store import RunStore, checkpoints

ROOT = Path(__file__).resolve().parents[1]


def _granflow(*args, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "granflow.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env={**os.environ, **(env or {})})


def _one_line_error(p):
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("granflow: error: "), p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    return lines[0]


def test_a_size_that_cannot_fit_in_memory_is_refused_before_anything_is_prepared(tmp_path):
    # the 2e4 d annulus: ~4e9 grains and 3e9 neighbour cells (it used to prepare for a minute
    # and then fail allocating ~29 GiB)
    out = tmp_path / "huge"
    t0 = time.monotonic()
    p = _granflow("run", ROOT / "experiments" / "annular.toml", "--set",
                  "geometry.sizes=[20000.0]", "--set", "geometry.outer_radius_over_R=[2.0]",
                  "--yes", "--out", out)
    line = _one_line_error(p)
    assert time.monotonic() - t0 < 120                  # (Python and the imports only)
    assert "geometry.sizes = 20000" in line and "GiB" in line
    assert not out.exists()


def test_the_memory_estimate_refuses_by_the_machines_memory():
    spec = gf.load(ROOT / "experiments" / "planar_shear.toml", profile="quick")
    mem = physical_memory()
    assert mem and mem > 2**30
    assert memory_refusal(spec) is None                 # a quick cell fits anywhere
    # the same spec on a machine of 64 KiB: refused, naming the key and the value
    msg = memory_refusal(spec, available=2**16)
    assert msg and msg.startswith(f"geometry.sizes = {spec.geometry.sizes[0]:g}:")
    # and the estimate is at least the grains' fields: a budget of 10 grains refuses it
    assert memory_refusal(spec, available=10 * BYTES_PER_GRAIN) is not None


def test_a_packing_cache_that_cannot_be_written_is_refused_before_the_run_folder(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out = tmp_path / "run"
    p = _granflow("run", ROOT / "experiments" / "planar_shear.toml", "--profile", "quick",
                  "--out", out, env={"GRANFLOW_CACHE": str(blocker / "cache")})
    line = _one_line_error(p)
    assert "GRANFLOW_CACHE" in line and str(blocker) in line
    assert not out.exists()


def test_an_out_folder_under_a_file_is_refused(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    p = _granflow("run", ROOT / "experiments" / "planar_shear.toml", "--profile", "quick",
                  "--out", blocker / "run")
    line = _one_line_error(p)
    assert "--out" in line and "is a file" in line


def test_a_truncated_packing_file_is_rebuilt(granflow_cache):
    from granflow.scenes import build_scene

    spec = gf.load(ROOT / "experiments" / "planar_shear.toml", profile="quick",
                   overrides={"geometry.sizes": [8.0], "geometry.length_over_d": 8.0})
    first = build_scene(spec, 0).packing
    files = sorted((cache.cache_dir() / "packings").rglob("*.npz"),
                   key=lambda f: f.stat().st_mtime)
    assert files
    f = files[-1]
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])              # a copy cut short (a full disk, a kill)
    again = build_scene(spec, 0).packing
    assert np.array_equal(again.x, first.x) and np.array_equal(again.radius, first.radius)
    with np.load(f) as z:                               # the rebuilt file replaced it
        assert np.array_equal(z["x"], first.x)


def test_a_full_disk_during_a_checkpoint_keeps_the_previous_one(tmp_path, monkeypatch):
    pt = RunStore.create(tmp_path / "run.zarr", {"scene": "test"}, {}).point("p")
    pt.write_checkpoint({"a": np.zeros(10), "seq": 0}, {"seq": 0})

    def full(stage):
        if stage == "arrays-written":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(checkpoints, "_crash_hook", full)
    with pytest.raises(OSError) as err:
        pt.write_checkpoint({"a": np.ones(10), "seq": 1}, {"seq": 1})
    assert err.value.errno == errno.ENOSPC
    monkeypatch.setattr(checkpoints, "_crash_hook", None)
    state, extra = RunStore.open(tmp_path / "run.zarr").point("p").read_checkpoint()
    assert extra["seq"] == 0 and np.all(state["a"] == 0)
    pt.write_checkpoint({"a": np.full(10, 2.0), "seq": 2}, {"seq": 2})   # space again
    assert pt.read_checkpoint()[1]["seq"] == 2


def test_run_lengths_that_do_not_add_up_are_named_damaged():
    from granflow.store import rle_decode, rle_encode

    kind = np.r_[np.zeros(150, np.int8), np.ones(6, np.int8)]
    values, lengths = rle_encode(kind)
    assert np.array_equal(rle_decode(values, lengths, kind.shape), kind)
    edited = lengths.copy()
    edited[-1] += 1                                      # one grain too many
    with pytest.raises(ValueError, match=r"add up to 157 elements.*\(156,\) has 156"):
        rle_decode(values, edited, kind.shape)
