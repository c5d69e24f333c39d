"""What CI runs: `.ci/run` installs LAMMPS where `lmp` is missing and then runs `make test`
with the LAMMPS tests required; `make test` prints the slowest tests; a test that needs
LAMMPS skips with a reason naming it on a machine without, and fails under CI's flag.

`.ci/run` runs here with stand-ins for `apt-get`, `make` and `id` first on PATH (nothing is
installed); a stand-in `lmp` plays an installed LAMMPS."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from _requirements import LAMMPS_MISSING, lammps_executable

ROOT = Path(__file__).resolve().parents[1]


def _fake_bin(tmp_path: Path, *, root: bool, lmp: bool, apt_installs_lmp: bool = True):
    """A PATH of stand-ins that log their calls to ``calls.log``."""
    b = tmp_path / "bin"
    b.mkdir()
    log = tmp_path / "calls.log"

    def script(name, body):
        (b / name).write_text("#!/bin/sh\n" + body)
        (b / name).chmod(0o755)

    script("id", f'echo {0 if root else 1000}\n')
    install = (f'if [ "$1" = install ]; then printf "#!/bin/sh\\n" > {b}/lmp; '
               f'{shutil.which("chmod")} +x {b}/lmp; fi\n' if apt_installs_lmp else "")
    script("apt-get", f'echo "apt-get $* DEBIAN_FRONTEND=$DEBIAN_FRONTEND" >> {log}\n' + install)
    script("make", f'echo "make $* GRANFLOW_REQUIRE_LAMMPS=$GRANFLOW_REQUIRE_LAMMPS '
                   f'cwd=$(pwd)" >> {log}\n')
    if lmp:
        script("lmp", "exit 0\n")
    for tool in ("dirname",):
        os.symlink(shutil.which(tool), b / tool)
    return b, log


def _ci(tmp_path, **kw):
    b, log = _fake_bin(tmp_path, **kw)
    r = subprocess.run(["/bin/bash", str(ROOT / ".ci" / "run")], env={"PATH": str(b)},
                       capture_output=True, text=True, timeout=60)
    calls = log.read_text().splitlines() if log.exists() else []
    return r, calls


def test_ci_installs_lammps_when_lmp_is_missing_then_runs_make_test(tmp_path):
    r, calls = _ci(tmp_path, root=True, lmp=False)
    assert r.returncode == 0, r.stderr
    assert calls == ["apt-get update DEBIAN_FRONTEND=noninteractive",
                     "apt-get install -y lammps DEBIAN_FRONTEND=noninteractive",
                     f"make test GRANFLOW_REQUIRE_LAMMPS=1 cwd={ROOT}"]
    assert "installing the Debian package lammps" in r.stderr


def test_ci_with_lammps_installed_only_runs_make_test(tmp_path):
    r, calls = _ci(tmp_path, root=True, lmp=True)
    assert r.returncode == 0, r.stderr
    assert calls == [f"make test GRANFLOW_REQUIRE_LAMMPS=1 cwd={ROOT}"]


def test_ci_without_lmp_and_without_root_stops_with_the_reason(tmp_path):
    r, calls = _ci(tmp_path, root=False, lmp=False)
    assert r.returncode == 1 and calls == []
    assert "lmp (LAMMPS) not found" in r.stderr and "apt-get install -y lammps" in r.stderr


def test_ci_stops_when_the_install_gives_no_lmp(tmp_path):
    r, calls = _ci(tmp_path, root=True, lmp=False, apt_installs_lmp=False)
    assert r.returncode == 1 and not any(c.startswith("make") for c in calls)
    assert "still no lmp" in r.stderr


def test_make_test_prints_the_slowest_tests():
    if shutil.which("make") is None:
        pytest.skip("needs make")
    r = subprocess.run(["make", "-n", "test"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    line = [ln for ln in r.stdout.splitlines() if "-m pytest" in ln]
    assert len(line) == 1 and "--durations=25" in line[0].split(), r.stdout
    words = line[0].split()
    assert words[words.index("-n") + 1] == "2", r.stdout     # both of CI's cores


def test_a_lammps_test_skips_with_the_reason_or_fails_under_ci(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))                 # no lmp here
    monkeypatch.delenv("GRANFLOW_REQUIRE_LAMMPS", raising=False)
    with pytest.raises(pytest.skip.Exception, match="no `lmp` executable on PATH") as skip:
        lammps_executable()
    assert str(skip.value) == LAMMPS_MISSING and "apt-get install lammps" in LAMMPS_MISSING
    monkeypatch.setenv("GRANFLOW_REQUIRE_LAMMPS", "1")
    with pytest.raises(pytest.fail.Exception, match="GRANFLOW_REQUIRE_LAMMPS=1"):
        lammps_executable()
    (tmp_path / "lmp").write_text("#!/bin/sh\n")
    (tmp_path / "lmp").chmod(0o755)
    assert lammps_executable() == str(tmp_path / "lmp")
