"""The command line's paths and pipes: an --out that cannot be written is named before any
work, in one line; every --json output is one JSON document on stdout, nothing else."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from granflow.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
SHEAR = ROOT / "experiments" / "planar_shear.toml"


def gf(*args, **kw):
    return subprocess.run([sys.executable, "-m", "granflow.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, timeout=300, **kw)


def _commands(tmp_path, out):
    """Every command with a folder --out, with arguments that are otherwise fine."""
    run_dir = tmp_path / "some-run"
    run_dir.mkdir(exist_ok=True)
    return {
        "run": ("run", SHEAR, "--profile", "quick", "--out", out),
        "export": ("export", run_dir, "--point", "s0-0.1", "--format", "xyz", "--out", out),
        "fit": ("fit", run_dir, "--out", out),
        "accuracy": ("accuracy", ROOT / "experiments" / "accuracy_planar.toml", "--out", out),
        "ngf plot": ("ngf", "plot", "--out", out),
    }


def _one_line_error(r, needle):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("granflow: error: "), lines
    assert needle in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("cmd", ["run", "export", "fit", "accuracy", "ngf plot"])
def test_out_that_is_an_existing_file_is_named_before_any_work(tmp_path, cmd):
    out = tmp_path / "results.txt"
    out.write_text("keep me\n")
    t0 = time.monotonic()
    r = gf(*_commands(tmp_path, out)[cmd])
    line = _one_line_error(r, f"--out {out}: exists and is not a folder")
    assert time.monotonic() - t0 < 30                 # no work (run: no NGF, no DEM)
    assert out.read_text() == "keep me\n" and sorted(p.name for p in tmp_path.iterdir()) == \
        ["results.txt", "some-run"]
    assert "[granflow" not in r.stderr and line


def _unwritable(tmp_path) -> Path:
    """A folder this process cannot create anything in.  As root, permission bits do not
    stop writes, but /proc takes no new files from anybody."""
    if os.geteuid() == 0:
        return Path("/proc") / "granflow-test-out"
    ro = tmp_path / "read-only"
    ro.mkdir()
    ro.chmod(0o500)
    return ro / "out"


@pytest.mark.parametrize("cmd", ["run", "export", "fit", "accuracy", "ngf plot"])
def test_out_that_cannot_be_written_is_named_before_any_work(tmp_path, cmd):
    out = _unwritable(tmp_path)
    try:
        r = gf(*_commands(tmp_path, out)[cmd])
        _one_line_error(r, f"--out {out}: cannot write in {out.parent}")
        assert not out.exists()
    finally:
        if out.parent != Path("/proc"):
            out.parent.chmod(0o700)


def test_out_below_a_file_is_named(tmp_path):
    f = tmp_path / "a-file"
    f.write_text("")
    r = gf("run", SHEAR, "--profile", "quick", "--out", f / "run")
    _one_line_error(r, f"--out {f / 'run'}: {f} is a file")


def test_render_out_that_is_a_folder_is_named(tmp_path):
    from granflow.store import RunStore

    RunStore.create(tmp_path / "store.zarr", {"x": 1}, {}).point("p")
    r = gf("render", tmp_path / "store.zarr", "--out", tmp_path)
    _one_line_error(r, f"--out {tmp_path}: is a folder; give a file name")


# ----------------------------------------------------------------------------- --json
def _json_commands() -> set[str]:
    """Every (sub)command of the parser that has a --json flag."""
    found = set()

    def walk(parser, prefix):
        for action in parser._actions:
            if "--json" in getattr(action, "option_strings", ()):
                found.add(prefix.strip())
            choices = getattr(action, "choices", None)
            if isinstance(choices, dict):
                for name, sub in choices.items():
                    walk(sub, f"{prefix} {name}")

    walk(build_parser(), "")
    return found


JSON_RUNS = {
    "bench": ("bench", "--grains", 100, "--steps", 20, "--repeats", 1, "--warmup", 10, "--json"),
    "ngf threshold": ("ngf", "threshold", "annular", "--size", 11, 26, "--json"),
    "ngf flowcurve": ("ngf", "flowcurve", "planar_gravity", "--size", 23.5, "--mu-wall", 0.45,
                      "--max-points", 20, "--json"),
}


def test_every_json_command_is_covered():
    assert _json_commands() == set(JSON_RUNS)


@pytest.mark.parametrize("cmd", sorted(JSON_RUNS))
def test_json_output_is_one_document_on_stdout(cmd):
    """Parsed whole: a banner line ("[Taichi] version ...", "[Taichi] Starting on arch=...")
    or a progress line on stdout would break `| jq` and json.load."""
    env = dict(os.environ)
    env.pop("ENABLE_TAICHI_HEADER_PRINT", None)       # as on a user's machine
    r = gf(*JSON_RUNS[cmd], env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert isinstance(doc, dict) and doc
    assert r.stdout.count("\n") == 1 and r.stdout.endswith("}\n")
    if cmd == "bench":
        assert doc["grains"] >= 100
    assert "[Taichi]" not in r.stdout + r.stderr       # no banner, no "Starting on arch"
