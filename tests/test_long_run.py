"""A long run says what it is before it starts (granflow.runner.dem_job.long_run_notice), and
on a terminal asks first (``--yes`` skips the question; without a terminal it goes on: the
run folder's test is tests/test_runlog.py's, which runs "long" with a threshold of 0)."""

import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

import granflow.api as gf
from granflow.runner.dem_job import long_run_notice
from granflow.store.lock import acquire

ROOT = Path(__file__).resolve().parents[1]
ANNULAR = ROOT / "experiments" / "annular.toml"


def _notice(path, profile=None, workers=0):
    spec = gf.load(path, profile=profile)
    return long_run_notice(spec, {"path": str(path), "profile": profile}, workers)


def test_the_paper_protocol_says_what_it_is_and_the_faster_ways():
    lines = _notice(ANNULAR, workers=2)
    text = "\n".join(lines)
    assert lines[0].startswith("warning: this run is long: about ")
    assert "with 2 worker processes (6.5 days on one core)" in lines[0]
    assert "the paper's full protocol" in text and "20 DEM points at R/d = 11, 26, 51, 101" in text
    assert "--profile quick   about " in text and "--profile paper1   about " in text
    assert "--scheduler tcp://HOST:8786" in text and "docs/cluster.md" in text
    # the estimate is for the workers at hand: one worker, all of it
    one = _notice(ANNULAR, workers=1)[0]
    assert "with 1 worker process (6.5 days on one core)" in one
    # the quick profile (a minute) and the paper-size check (half an hour) just start
    assert _notice(ANNULAR, "quick") == [] and _notice(ANNULAR, "paper1", workers=2) == []


def _on_a_terminal(args, answer: str | None, timeout: float = 120.0):
    """Run granflow with its stdin on a pseudo-terminal; type ``answer`` once it asks."""
    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-m", "granflow.cli", *map(str, args)],
                         stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    os.close(slave)
    err = ""
    deadline = time.monotonic() + timeout
    try:
        while p.poll() is None and time.monotonic() < deadline:
            r, _, _ = select.select([p.stderr], [], [], 0.2)
            if r:
                chunk = os.read(p.stderr.fileno(), 65536).decode()
                err += chunk
                if answer is not None and "Start it? [y/N]" in err:
                    os.write(master, (answer + "\n").encode())
                    answer = None
        out, rest = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        os.close(master)
        if p.poll() is None:
            p.kill()
    return p.returncode, out, err + rest


def test_on_a_terminal_no_means_nothing_is_done(tmp_path):
    out = tmp_path / "run"
    rc, stdout, stderr = _on_a_terminal(["run", ANNULAR, "--out", out], "n")
    assert rc == 1, stderr[-2000:]
    assert "6.5 days on one core" in stderr and "Start it? [y/N]" in stderr
    assert "not started (nothing was prepared or written)" in stderr
    assert not out.exists()                      # no folder, no store, no lock, no log


def test_on_a_terminal_yes_starts_and_dash_dash_yes_does_not_ask(tmp_path):
    """The answer y (and --yes without a question) go on to the run: here it stops at once
    on the store lock this test holds, before any packing or point."""
    out = tmp_path / "run"
    lock = acquire(out.resolve() / "store.zarr")
    try:
        rc, _, stderr = _on_a_terminal(["run", ANNULAR, "--out", out], "y")
        assert rc == 2 and "Start it? [y/N]" in stderr, stderr[-2000:]
        assert "its run store is in use by another granflow run" in stderr
        rc, _, stderr = _on_a_terminal(["run", ANNULAR, "--out", out, "--yes"], None)
        assert rc == 2 and "Start it?" not in stderr, stderr[-2000:]
        assert "warning: this run is long" in stderr
    finally:
        lock.release()
    assert sorted(p.name for p in out.iterdir()) == []
