"""A run store damaged on purpose (a chunk file cut short or deleted, a checkpoint array
deleted, metadata cut short): found, named, and resumed from the previous good checkpoint.

The end-to-end cases (`granflow run --resume`, `info`, `render`, `export` on a damaged DEM
run) are in tests/test_resume.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from granflow.store import RunStore, StoreDamaged


def _store(tmp_path) -> RunStore:
    return RunStore.create(tmp_path / "run.zarr", {"scene": "test"}, {})


def _chunk_files(path: Path) -> list[Path]:
    return sorted(f for f in path.rglob("*") if f.is_file() and f.name != "zarr.json")


def _cut(f: Path, keep: float = 0.5) -> None:
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * keep)])


def _point_with_checkpoints(tmp_path, n=3):
    """A point with snapshots and ``n`` checkpoints written (two are kept)."""
    pt = _store(tmp_path).point("p")
    pt.write_grains(np.full(50, 0.5), np.zeros(50, np.int8))
    for k in range(n):
        for _ in range(2):
            pt.append_snapshot({"x": np.random.default_rng(k).standard_normal((50, 2)),
                                "t": np.float64(k)})
        pt.write_checkpoint({"x": np.full((50, 2), float(k)), "step": np.int64(100 * k)},
                            {"step": 100 * k, "k": k})
    return pt


def test_two_checkpoints_are_kept_with_digests(tmp_path):
    pt = _point_with_checkpoints(tmp_path)
    assert pt.checkpoint_names() == ["c00000002", "c00000001"]
    info = pt.checkpoint_info()
    assert info["name"] == "c00000002" and set(info["digests"]) == {"x", "step"}
    assert pt.problems(checkpoints="all") == []


def test_truncated_checkpoint_chunk_falls_back_to_the_previous_one(tmp_path):
    pt = _point_with_checkpoints(tmp_path)
    base = tmp_path / "run.zarr" / "points" / "p" / "checkpoints"
    (chunk,) = _chunk_files(base / "c00000002" / "x")
    _cut(chunk)
    bad = pt.checkpoint_problem("c00000002")
    assert bad is not None and bad[0] == "points/p/checkpoints/c00000002/x"
    with pytest.raises(StoreDamaged, match=r"points/p/checkpoints/c00000002/x: unreadable"):
        pt.read_checkpoint()
    skipped = []
    state, extra = pt.resume(lambda *a: skipped.append(a))   # what a resumed point does
    assert [s[0] for s in skipped] == ["c00000002"]
    assert extra["k"] == 1 and np.all(state["x"] == 1.0) and state["step"] == 100
    # the damaged one is gone, the pointer is on the good one, rows cut back to its lengths
    assert pt.checkpoint_names() == ["c00000001"] and pt.checkpoint_info()["name"] == "c00000001"
    assert pt.n_snapshots == 4


def test_a_deleted_chunk_file_is_not_read_back_as_nan(tmp_path):
    """zarr reads a missing chunk as the fill value (NaN): the digest catches it."""
    pt = _point_with_checkpoints(tmp_path)
    base = tmp_path / "run.zarr" / "points" / "p" / "checkpoints" / "c00000002" / "x"
    for f in _chunk_files(base):
        f.unlink()
    assert pt.checkpoint_problem("c00000002") == (
        "points/p/checkpoints/c00000002/x", "its content does not match the digest written with it")
    state, extra = pt.latest_good_checkpoint()
    assert extra["k"] == 1


def test_a_deleted_checkpoint_array_in_both_checkpoints_leaves_none(tmp_path):
    pt = _point_with_checkpoints(tmp_path)
    import shutil

    for name in ("c00000002", "c00000001"):
        shutil.rmtree(tmp_path / "run.zarr" / "points" / "p" / "checkpoints" / name / "step")
    assert pt.checkpoint_problem("c00000001") == ("points/p/checkpoints/c00000001/step", "missing")
    skipped = []
    assert pt.resume(lambda *a: skipped.append(a[0])) is None      # start again
    assert skipped == ["c00000002", "c00000001"]
    assert pt.checkpoint_names() == [] and pt.n_snapshots == 0


def test_checkpoint_whose_kept_rows_are_damaged_is_skipped(tmp_path):
    """c2 keeps 6 snapshot frames, c1 keeps 4: a cut chunk holding frames 4-5 only spoils c2.
    (Snapshot chunks are 16 frames, so here frames 0..15 share one chunk: both spoil.)"""
    pt = _point_with_checkpoints(tmp_path)
    (chunk,) = _chunk_files(tmp_path / "run.zarr" / "points" / "p" / "snapshots" / "x")
    _cut(chunk, 0.3)
    assert pt.rows_problem(pt.checkpoint_info("c00000001")["lengths"])[0] == \
        "points/p/snapshots/x"
    assert pt.latest_good_checkpoint() is None


@pytest.mark.parametrize("damage", ["cut", "delete"])
def test_problems_name_a_damaged_snapshot_or_series_array(tmp_path, damage):
    st = _store(tmp_path)
    pt = st.point("p")
    pt.write_grains(np.full(10, 0.5), np.zeros(10, np.int8))
    for k in range(40):      # 3 chunks of 16 frames
        pt.append_snapshot({"x": np.full((10, 2), float(k)), "t": np.float64(k)})
    pt.write_series("series", {"t": np.arange(5000.0), "mu": np.ones(5000)})
    pt.mark_done({"mu_wall": 0.3})
    assert st.problems() == []
    files = _chunk_files(tmp_path / "run.zarr" / "points" / "p" / "snapshots" / "x")
    assert len(files) == 3
    if damage == "cut":
        _cut(files[1])
        expect = "unreadable"
    else:
        files[1].unlink()
        expect = "chunk c/1/0/0 is missing"
    (where, what), = st.problems()
    assert where == "points/p/snapshots/x" and expect in what
    with pytest.raises(StoreDamaged, match=r"points/p/snapshots/x"):
        pt.check()
    f = _chunk_files(tmp_path / "run.zarr" / "points" / "p" / "series" / "mu")[0]
    _cut(f)
    assert [w for w, _ in st.problems()] == ["points/p/series/mu", "points/p/snapshots/x"]


def test_cut_metadata_is_named(tmp_path):
    st = _store(tmp_path)
    st.point("a").write_series("s", {"t": np.arange(3.0)})
    st.point("b").mark_done({"x": 1})
    _cut(tmp_path / "run.zarr" / "points" / "a" / "zarr.json")
    assert st.point_dirs() == ["a", "b"]
    (where, what), = st.problems()
    assert where == "points/a/zarr.json" and "unreadable" in what
