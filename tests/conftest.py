"""Session set-up shared by every test.

**The packing cache.**  The tests never read or write the user's packing cache
(``~/.cache/granflow``, which the user's runs use): for the whole session ``$GRANFLOW_CACHE``
points to ``granflow-cache`` under pytest's temporary directory, set in ``os.environ`` so
that the subprocesses the tests start (``granflow run``, Dask workers, spawned pool workers)
use it too.  It starts empty, as on CI, and each packing is prepared once per session (also
under pytest-xdist, whose workers share it).  (Set
``GRANFLOW_TEST_CACHE=DIR`` to keep the tests' packings in DIR between sessions; the cache keys
hash the preparation and engine sources, so a kept packing is the one a fresh session would
prepare.  DIR may not be the user's cache.)

**External programs.**  The ``lmp`` fixture is LAMMPS's executable: a test that takes it is
skipped, with the reason, where LAMMPS is not installed, and fails there under
``GRANFLOW_REQUIRE_LAMMPS=1`` (CI: ``.ci/run`` installs LAMMPS and sets it).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from _requirements import lammps_executable

#: the user's cache, which the tests must not use
USER_CACHE = Path.home() / ".cache" / "granflow"


def _session_cache(tmp_path_factory) -> Path:
    keep = os.environ.get("GRANFLOW_TEST_CACHE")
    if keep:
        d = Path(keep).expanduser().resolve()
        user = {USER_CACHE.resolve()}
        if os.environ.get("GRANFLOW_CACHE"):
            user.add(Path(os.environ["GRANFLOW_CACHE"]).expanduser().resolve())
        if d in user:
            raise pytest.UsageError(f"GRANFLOW_TEST_CACHE={keep} is the user's packing cache; "
                                    f"give the tests a directory of their own")
        d.mkdir(parents=True, exist_ok=True)
        return d
    if os.environ.get("PYTEST_XDIST_WORKER"):
        # pytest-xdist (`make test` runs two workers): one cache for all workers, under the
        # session's shared temporary directory; a packing two workers need at once is
        # prepared by one of them under the cache's file lock, the other waits and loads it
        d = tmp_path_factory.getbasetemp().parent / "granflow-cache"
        d.mkdir(exist_ok=True)
        return d
    return tmp_path_factory.mktemp("granflow-cache", numbered=False)


@pytest.fixture(scope="session", autouse=True)
def granflow_cache(tmp_path_factory):
    """The session's packing cache (``$GRANFLOW_CACHE`` for this process and its children)."""
    d = _session_cache(tmp_path_factory)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GRANFLOW_CACHE", str(d))
        yield d


@pytest.fixture(autouse=True)
def _environment_per_test():
    """Each test gets the session's environment back: a test that runs ``granflow run --quiet``
    in-process must not make the subprocesses of a later test (here or in the same xdist
    worker) quiet -- a leaked GRANFLOW_QUIET once hid the progress lines test_stop reads."""
    saved = dict(os.environ)
    yield
    if os.environ != saved:
        os.environ.clear()
        os.environ.update(saved)


@pytest.fixture
def lmp() -> str:
    """The path of LAMMPS's ``lmp`` (skip, or fail under GRANFLOW_REQUIRE_LAMMPS=1, without)."""
    return lammps_executable()
