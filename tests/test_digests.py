"""Finished data cannot change unnoticed: digests of each finished point's arrays and result
and of results.json (granflow.store.digests, docs/store.md).

One tiny planar-shear run (module fixture, ~20 s) is copied for each test and doctored on
disk: a byte flipped in a snapshot chunk (one flip that still decodes, to other numbers; one
that blosc refuses), a number edited in the point's stored result, in results.json, in a kept
final checkpoint.  ``granflow info --verify`` names each in one line (exit status 2),
``--resume`` refuses a changed result or final checkpoint (exit 2, nothing written),
``export`` refuses and ``render`` warns; an untouched copy verifies clean, and a copy with
the digests taken out (a store written before them) still verifies, renders, exports and
resumes.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from granflow.cli import main
from granflow.store import RunStore

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"
POINT = "s0-0.2"
TINY = {"geometry.sizes": "[10.0]", "geometry.length_over_d": "10.0", "sweep.v_tilde": "[0.2]",
        "run.dt_over_tau_c": "0.05", "run.steady_displacement_over_d": "10.0",
        "run.average_displacement_over_d": "10.0", "run.snapshots": "4",
        "output.figures": "false"}
SETS = [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]


def run(out: Path, *more: str) -> int:
    return main(["run", str(SHEAR), *SETS, "--out", str(out), "--workers", "1", *more])


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("digests") / "run"
    assert run(out) == 0
    return out


@pytest.fixture
def out(finished, tmp_path):
    """A copy of the finished run to doctor."""
    dst = tmp_path / "run"
    shutil.copytree(finished, dst)
    return dst


def tree(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def cli(capsys, *args) -> tuple[int, str, list[str]]:
    """(exit status, stdout, the non-empty stderr lines) of one granflow command."""
    capsys.readouterr()
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, [ln for ln in cap.err.splitlines() if ln.strip()]


def flip(array_dir: Path, decodes: bool) -> None:
    """Flip one byte of the array's (first) chunk file: one after which the chunk still
    decodes, to other values (``decodes``), or one after which it does not decode."""
    chunk = sorted(p for p in array_dir.rglob("*") if p.is_file() and p.name != "zarr.json")[0]
    data = chunk.read_bytes()
    before = np.asarray(zarr.open_array(str(array_dir), mode="r")[...])
    # (in the compressed stream most flips decode, to other numbers; most of blosc's
    # 16-byte header makes a chunk blosc refuses)
    for off in range(len(data) // 2, len(data)) if decodes else range(len(data)):
        b = bytearray(data)
        b[off] ^= 0x10
        chunk.write_bytes(bytes(b))
        try:
            after = np.asarray(zarr.open_array(str(array_dir), mode="r")[...])
        except Exception:          # (blosc: "error during blosc decompression")
            if not decodes:
                return
        else:
            if decodes and not np.array_equal(after, before, equal_nan=True):
                return
    raise AssertionError(f"no byte of {chunk} flips as wanted")


def point_meta(out: Path) -> Path:
    return out / "store.zarr" / "points" / POINT / "zarr.json"


def edit_json(path: Path, edit) -> None:
    obj = json.loads(path.read_text())
    edit(obj)
    path.write_text(json.dumps(obj, indent=2))


# ----------------------------------------------------------------------------- clean
def test_an_untouched_run_verifies_clean(out, capsys):
    attrs = RunStore.open(out / "store.zarr").point(POINT)._group().attrs.asdict()
    names = set(attrs["digests"]["arrays"])
    assert {"series/mu_wall", "fields/phi", "snapshots/x", "snapshots/kind_run_values"} <= names
    assert "digest" in json.loads((out / "results.json").read_text())
    for target in (out, out / "store.zarr"):      # the run folder, or its store
        rc, text, err = cli(capsys, "info", "--verify", target)
        assert rc == 0 and err == [], err
        assert f"{len(names)} arrays and 1 result" in text and "everything matches" in text
        assert f"{out / 'results.json'}: checked against its digest" in text


# ------------------------------------------------------------------- a flipped byte
def test_a_flipped_byte_that_still_decodes_is_named(out, capsys, tmp_path):
    flip(out / "store.zarr" / "points" / POINT / "snapshots" / "x", decodes=True)
    line = f"point {POINT}: snapshots/x: changed since it was written"
    rc, _, err = cli(capsys, "info", "--verify", out)
    assert rc == 2 and len(err) == 1 and line in err[0], err
    # without --verify, info is as before: the chunk reads back, nothing to say
    assert cli(capsys, "info", out / "store.zarr")[0] == 0
    # export refuses, one line, nothing written
    rc, _, err = cli(capsys, "export", out, "--point", POINT, "--format", "xyz",
                     "--out", tmp_path / "x")
    assert rc == 2 and len(err) == 1 and line in err[0], err
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())
    # render warns in one line and draws it all the same
    png = tmp_path / "f.png"
    rc, text, err = cli(capsys, "render", out / "store.zarr", "--point", POINT, "--out", png)
    assert rc == 0 and png.is_file(), err
    assert len(err) == 1 and err[0].startswith("granflow: warning:") and line in err[0], err


def test_a_flipped_byte_that_no_longer_decodes_is_damaged(out, capsys):
    flip(out / "store.zarr" / "points" / POINT / "snapshots" / "x", decodes=False)
    rc, _, err = cli(capsys, "info", "--verify", out)
    assert rc == 2 and len(err) == 1, err
    assert f"point {POINT}: snapshots/x: damaged (unreadable" in err[0], err


# ------------------------------------------------------------- an edited summary
def test_an_edited_result_is_named_and_refuses_the_resume(out, capsys):
    def edit(obj):
        res = obj["attributes"]["result"]
        res["mu_wall"] = res["mu_wall"] + 0.01
    edit_json(point_meta(out), edit)
    rc, _, err = cli(capsys, "info", "--verify", out)
    assert rc == 2 and err == [f"granflow: point {POINT}: result: changed since it was written "
                               f"(its content no longer matches the digest recorded then)"], err
    before = tree(out)
    rc, _, err = cli(capsys, "run", SHEAR, *SETS, "--out", out, "--workers", "1", "--resume")
    assert rc == 2 and len(err) == 1, err
    assert "--resume refused" in err[0] and f"point {POINT}: result: changed" in err[0], err
    assert "nothing was written" in err[0]
    assert tree(out) == before


def test_an_edited_number_in_results_json_is_named(out, capsys):
    results = out / "results.json"
    edit_json(results, lambda obj: obj["points"][0].update(mu_wall=obj["points"][0]["mu_wall"] * 2))
    rc, _, err = cli(capsys, "info", "--verify", out / "store.zarr")
    assert rc == 2 and err == [f"granflow: {results}: changed since it was written (its content "
                               f"no longer matches the digest recorded then)"], err


def test_a_changed_final_checkpoint_refuses_the_resume(out, capsys):
    """A warm-start chain continues from a finished point's final checkpoint: a resume
    checks it against its digests (here a final checkpoint is added to the tiny point, as a
    chain's point keeps one, and then a byte of it is flipped)."""
    pt = RunStore.open(out / "store.zarr", "a").point(POINT)
    name = pt.write_checkpoint({"engine--x": np.linspace(0.0, 1.0, 256)},
                               {"final": True, "step": 1})
    flip(out / "store.zarr" / "points" / POINT / "checkpoints" / name / "engine--x", decodes=True)
    before = tree(out)
    rc, _, err = cli(capsys, "run", SHEAR, *SETS, "--out", out, "--workers", "1", "--resume")
    assert rc == 2 and len(err) == 1, err
    assert f"point {POINT}: checkpoints/{name}/engine--x: changed" in err[0], err
    assert tree(out) == before
    rc, _, err = cli(capsys, "info", "--verify", out)
    assert rc == 2 and len(err) == 1 and f"checkpoints/{name}/engine--x: changed" in err[0], err


# ---------------------------------------------------------------- written before
def test_a_run_written_before_digests_still_works(out, capsys, tmp_path):
    edit_json(point_meta(out), lambda obj: obj["attributes"].pop("digests"))
    edit_json(out / "results.json", lambda obj: obj.pop("digest"))
    rc, text, err = cli(capsys, "info", "--verify", out)
    assert rc == 0 and err == [], err
    assert f"no digests (written before granflow recorded them): 1 point ({POINT})" in text
    assert f"{out / 'results.json'}: no digests (written before" in text
    rc, _, err = cli(capsys, "render", out / "store.zarr", "--point", POINT,
                     "--out", tmp_path / "f.png")
    assert rc == 0 and err == [], err
    rc, _, err = cli(capsys, "export", out, "--point", POINT, "--format", "xyz",
                     "--out", tmp_path / "x")
    assert rc == 0 and list((tmp_path / "x").glob("*.xyz")), err
    assert run(out, "--resume") == 0
    # the rewritten results.json has its digest now (the old point keeps having none)
    assert "digest" in json.loads((out / "results.json").read_text())
