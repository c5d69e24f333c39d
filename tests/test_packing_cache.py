"""The packing cache (granflow.scenes.cache.cached_packing and the four kinds of prepared
packing): the tests' cache is private to the session, the keys hash the code that makes a
packing, and a packing that several processes need at once is prepared once, under a lock.

No DEM runs here: the preparations are replaced by stand-ins that return small fake packings.
"""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import granflow.scenes.annular.packing as annulus
import granflow.scenes.cache as cache
import granflow.scenes.channel.packing as packing
import granflow.scenes.inclined.packing as inclined
import granflow.scenes.planar_gravity.packing as channel
from granflow.scenes.annular.packing import AnnularPacking, AnnularParams
from granflow.scenes.channel.packing import Packing, PackingParams

ROOT = Path(__file__).resolve().parents[1]
MATERIAL = SimpleNamespace(kn=1e4, e=0.1, mu_surf=0.4, kt_over_kn=0.5)


def fake_planar(p: PackingParams, tag: str = "fake") -> Packing:
    n = p.n_grains
    kind = np.r_[np.zeros(n, np.int32), np.ones(6, np.int32), np.full(6, 2, np.int32)]
    return Packing(x=np.zeros((kind.size, 2)), radius=np.full(kind.size, 0.5), kind=kind,
                   v=np.zeros((kind.size, 2)), omega=np.zeros(kind.size), L=6.0, y_top=5.0,
                   params=p, info={"made_by": tag})


def fake_annular(p: AnnularParams, tag: str = "fake") -> AnnularPacking:
    kind = np.r_[np.zeros(20, np.int32), np.ones(5, np.int32), np.full(5, 2, np.int32)]
    return AnnularPacking(x=np.zeros((kind.size, 2)), radius=np.full(kind.size, 0.5),
                          kind=kind, v=np.zeros((kind.size, 2)), omega=np.zeros(kind.size),
                          R=p.R, R_o=p.R * p.outer_ratio, params=p, info={"made_by": tag})


# ---------------------------------------------------------------------- the session's cache
def test_the_tests_use_a_private_cache_and_so_do_their_subprocesses(granflow_cache,
                                                                    tmp_path_factory):
    user = (Path.home() / ".cache" / "granflow").resolve()
    here = cache.cache_dir().resolve()
    assert here == Path(granflow_cache).resolve() != user
    if not os.environ.get("GRANFLOW_TEST_CACHE"):
        # under pytest-xdist the workers share one cache beside their own temporary dirs
        base = tmp_path_factory.getbasetemp().resolve()
        shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
        assert shared in here.parents
    out = subprocess.run([sys.executable, "-c", "from granflow.scenes.cache import cache_dir;"
                          " print(cache_dir())"], capture_output=True, text=True, check=True)
    assert Path(out.stdout.strip()).resolve() == here
    pk = packing.planar_cache_path(PackingParams(n_grains=100))
    assert here in pk.parents


# ---------------------------------------------------------------------- the keys
def _paths():
    """The cache paths of one packing of each kind (gravity and inclined derived from the
    planar one, as the scenes derive them)."""
    p = PackingParams(n_grains=100, length=10)
    pk = fake_planar(p)
    return {"planar": packing.planar_cache_path(p),
            "annular": annulus.annular_cache_path(AnnularParams(R=11.0, outer_ratio=2.0)),
            "gravity": channel.gravity_cache_path(pk, 0.01, MATERIAL),
            "inclined": inclined.layer_cache_name(pk, 0.02, MATERIAL, 0.1, 1e-7)}


def _edited(monkeypatch, name: str, edit):
    """The cache paths with the bytes of package file ``name`` replaced by ``edit(bytes)``."""
    real = cache._read_source
    target = (cache._package_root() / name).resolve()

    def read(path):
        data = real(path)
        return edit(data) if Path(path).resolve() == target else data

    monkeypatch.setattr(cache, "_read_source", read)
    monkeypatch.setattr(cache, "_SOURCE_HASHES", {})
    try:
        return _paths()
    finally:
        monkeypatch.setattr(cache, "_read_source", real)
        monkeypatch.setattr(cache, "_SOURCE_HASHES", {})


def _append_comment(data: bytes) -> bytes:
    return data + b"\n# an edit\n"


def _in_function(name: str):
    """Insert a statement at the start of the body of top-level function ``name``."""
    def edit(data: bytes) -> bytes:
        text = data.decode()
        head = text.index(f"\ndef {name}(")
        doc = text.index('"""', text.index('"""', head) + 3) + 3
        return (text[:doc] + "\n    _edited = 1" + text[doc:]).encode()
    return edit


@pytest.mark.parametrize("name, edit, changed", [
    ("dem/engine.py", _append_comment, {"planar", "annular", "gravity", "inclined"}),
    ("dem/contacts.py", _append_comment, {"planar", "annular", "gravity", "inclined"}),
    ("units.py", _append_comment, {"planar", "annular", "gravity", "inclined"}),
    ("scenes/channel/packing.py", _append_comment, {"planar", "gravity", "inclined"}),
    ("scenes/annular/packing.py", _append_comment, {"annular"}),
    ("scenes/inclined/packing.py", _append_comment, {"inclined"}),
    ("scenes/preparation.py", _append_comment, {"planar", "annular", "gravity", "inclined"}),
    ("scenes/planar_gravity/packing.py", _in_function("settle_under_gravity"), {"gravity"}),
    ("scenes/planar_gravity/packing.py", _in_function("_settle_under_gravity"), {"gravity"}),
    # the scenes make no packing: an edit of one keeps every key
    ("scenes/channel/scene.py", _in_function("channel_grains"), set()),
    ("scenes/channel/scene.py", _append_comment, set()),
    ("scenes/planar_gravity/scene.py", _append_comment, set()),
])
def test_cache_keys_hash_the_code_that_makes_the_packing(monkeypatch, name, edit, changed):
    # (the hashes are computed once per process: start from the sources as they are now, in
    # case one was edited since this session first hashed it)
    monkeypatch.setattr(cache, "_SOURCE_HASHES", {})
    before = _paths()
    assert before == _paths()                       # a key is a function of its inputs
    after = _edited(monkeypatch, name, edit)
    assert {k for k in before if before[k] != after[k]} == changed
    assert _paths() == before                       # back to the real sources


def test_every_hashed_source_exists():
    for parts in (packing.PACKING_SOURCES, annulus.ANNULUS_SOURCES, channel.GRAVITY_SOURCES,
                  inclined.LAYER_SOURCES):
        assert len(cache.source_hash(*parts)) == 16
    with pytest.raises(FileNotFoundError):
        cache.source_hash("scenes/nope.py")
    with pytest.raises(ValueError, match="no function"):
        cache.source_hash("scenes/channel/packing.py::nope")


# ---------------------------------------------------------------------- the lock
def _kinds(monkeypatch, built: list):
    """For each kind: (the call that returns its cached packing, its cache path, a packing
    to store there); the preparations replaced by stand-ins that record their calls."""
    p = PackingParams(n_grains=100, length=10)
    ap = AnnularParams(R=11.0, outer_ratio=2.0)
    pk = fake_planar(p)

    def record(kind, result):
        def prepare(*a, **kw):
            built.append(kind)
            return result
        return prepare

    monkeypatch.setattr(packing, "prepare_planar_packing", record("planar", fake_planar(p)))
    monkeypatch.setattr(annulus, "prepare_annular_packing", record("annular", fake_annular(ap)))
    monkeypatch.setattr(channel, "_settle_under_gravity", record("gravity", fake_planar(p)))
    monkeypatch.setattr(inclined, "_settle_layer", record("inclined", fake_planar(p)))
    keep = pk.kind != 2
    G_n = inclined.normal_gravity(pk.L, float(np.sum(np.pi * pk.radius[keep][
        pk.kind[keep] == 0] ** 2)), 1.0)
    return {
        "planar": (lambda say: packing.planar_packing(100, 0, length=10, progress=say),
                   packing.planar_cache_path(p), fake_planar(p, "other")),
        "annular": (lambda say: annulus.annular_packing(11.0, 2.0, progress=say),
                    annulus.annular_cache_path(ap), fake_annular(ap, "other")),
        "gravity": (lambda say: channel.settle_under_gravity(pk, 0.01, MATERIAL, progress=say),
                    channel.gravity_cache_path(pk, 0.01, MATERIAL), fake_planar(p, "other")),
        "inclined": (lambda say: inclined.settle_layer(pk, MATERIAL, progress=say),
                     cache.cache_dir() / "packings" / inclined.layer_cache_name(
                         pk, G_n, MATERIAL, 0.1, 1e-7), fake_planar(p, "other")),
    }


@pytest.mark.parametrize("kind", ["planar", "annular", "gravity", "inclined"])
def test_a_packing_being_prepared_elsewhere_is_waited_for_and_loaded(monkeypatch, tmp_path,
                                                                    kind):
    """While another process holds the lock next to the cache file (it is preparing the
    packing), a caller waits, says so, and then loads the file that process wrote instead of
    preparing its own."""
    monkeypatch.setenv("GRANFLOW_CACHE", str(tmp_path))
    built: list = []
    call, path, theirs = _kinds(monkeypatch, built)[kind]
    path.parent.mkdir(parents=True, exist_ok=True)
    said: list = []
    got: dict = {}
    with open(path.with_name(path.name + ".lock"), "a+b") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)      # "another process" prepares it
        th = threading.Thread(target=lambda: got.update(pk=call(said.append)), daemon=True)
        th.start()
        time.sleep(0.5)
        assert th.is_alive() and not built             # waiting, not preparing
        assert any("waiting for another process" in m and path.name in m for m in said)
        theirs.save(path)
        fcntl.flock(lock.fileno(), fcntl.LOCK_UN)
        th.join(10)
    assert not th.is_alive() and built == []
    assert got["pk"].info == {"made_by": "other"}
    # without a competitor: prepared once, then loaded
    path.unlink()
    assert call(None).info == {"made_by": "fake"} and built == [kind]
    assert call(None).info == {"made_by": "fake"} and built == [kind]
    # cache=False: neither read nor written
    if kind in ("planar", "annular"):
        path.unlink()
        fn = packing.planar_packing if kind == "planar" else annulus.annular_packing
        args = (100, 0) if kind == "planar" else (11.0, 2.0)
        kw = {"length": 10} if kind == "planar" else {}
        fn(*args, cache=False, **kw)
        assert not path.exists() and built == [kind, kind]


_RACE = r"""
import json, sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[3])
import granflow.scenes.channel.packing as P
from test_packing_cache import fake_planar
ready, me = Path(sys.argv[1]), sys.argv[2]
calls = []
def prepare(p, progress=None):
    calls.append(me)
    time.sleep(1.0)          # long enough for the other process to want it too
    return fake_planar(p, me)
P.prepare_planar_packing = prepare
(ready / me).touch()
deadline = time.monotonic() + 60
while len(list(ready.iterdir())) < 2 and time.monotonic() < deadline:
    time.sleep(0.005)
pk = P.planar_packing(100, 0, length=10)
print(json.dumps({"prepared": len(calls), "made_by": pk.info["made_by"]}))
"""


def test_two_processes_that_need_one_packing_prepare_it_once(tmp_path):
    """Two worker processes ask for the same packing at the same moment (as the workers of
    `granflow run --workers 2` do): one prepares it, the other waits and loads it."""
    ready = tmp_path / "ready"
    ready.mkdir()
    env = dict(os.environ, GRANFLOW_CACHE=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-c", _RACE, str(ready), f"w{i}",
                               str(Path(__file__).parent)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err[-2000:]
        outs.append(json.loads(out.strip().splitlines()[-1]))
    assert sum(o["prepared"] for o in outs) == 1
    assert outs[0]["made_by"] == outs[1]["made_by"]
    files = list((tmp_path / "cache" / "packings").glob("planar-*.npz"))
    assert len(files) == 1
