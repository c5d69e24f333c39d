"""External programs some tests need, found or skipped with a reason that names them.

:func:`lammps_executable` (the ``lmp`` fixture of tests/conftest.py): the LAMMPS cross-checks
run wherever ``lmp`` is on PATH.  Without it they skip, saying what is missing and how to get
it -- unless ``GRANFLOW_REQUIRE_LAMMPS=1`` (set by ``.ci/run``, which installs LAMMPS first),
where a missing ``lmp`` fails them instead, so CI can never pass by skipping them.
"""

from __future__ import annotations

import os
import shutil

import pytest

LAMMPS_MISSING = ("needs LAMMPS: no `lmp` executable on PATH (Debian/Ubuntu: apt-get install "
                  "lammps; .ci/run installs it)")


def lammps_executable() -> str:
    """The path of ``lmp``; else skip (fail where GRANFLOW_REQUIRE_LAMMPS=1)."""
    exe = shutil.which("lmp")
    if exe:
        return exe
    if os.environ.get("GRANFLOW_REQUIRE_LAMMPS") == "1":
        pytest.fail(f"{LAMMPS_MISSING}; GRANFLOW_REQUIRE_LAMMPS=1 (CI) does not let the LAMMPS "
                    f"tests skip", pytrace=False)
    pytest.skip(LAMMPS_MISSING)
