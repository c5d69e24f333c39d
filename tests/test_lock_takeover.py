"""The stale lock of a dead driver, taken over by several drivers starting at the same moment:
exactly one gets the lock, the others are refused naming it -- 20 rounds.

Each round writes a lock whose pid has exited, forks four takers that wait on one Barrier and
then call :func:`granflow.store.lock.acquire`; every read of the lock is delayed by a random
0-150 ms (as on a loaded machine or a slow shared file system), which spreads the takers
between reading the stale lock and acting on it.  A taker that got the lock holds it (waits on
a second barrier) until every taker has answered, so a second "winner" cannot hide behind a
release.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import random
import sys
import time

import pytest

from granflow.store import lock as L

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="forks; /proc start times")

TAKERS = 4


def _taker(store, start, answered, conn, seed):
    rnd = random.Random(seed)
    read = L.holder

    def slow_holder(s):                       # a slow read: the takers interleave
        h = read(s)
        time.sleep(rnd.uniform(0.0, 0.15))
        return h

    L.holder = slow_holder
    start.wait()
    try:
        got = L.acquire(store)
        conn.send(("lock", got.token, got.taken_over is not None))
    except L.StoreLocked as exc:
        conn.send(("refused", str(exc), False))
    answered.wait()
    os._exit(0)


def _dead_pid() -> int:
    p = mp.get_context("fork").Process(target=os._exit, args=(0,))
    p.start()
    p.join()
    return p.pid


def test_a_stale_lock_taken_over_by_simultaneous_drivers_has_one_winner(tmp_path):
    ctx = mp.get_context("fork")
    store = tmp_path / "store.zarr"
    for rnd in range(20):
        stale = {"pid": _dead_pid(), "host": L._host(), "token": f"dead{rnd}",
                 "since": "2026-01-01T00:00:00+00:00", "started": None, "command": "killed"}
        L.lock_path(store).write_text(json.dumps(stale))
        start, answered = ctx.Barrier(TAKERS), ctx.Barrier(TAKERS)
        pipes = [ctx.Pipe(duplex=False) for _ in range(TAKERS)]
        procs = [ctx.Process(target=_taker, args=(store, start, answered, w, 1000 * rnd + k))
                 for k, (_, w) in enumerate(pipes)]
        for p in procs:
            p.start()
        got = [r.recv() for r, _ in pipes]
        on_disk = json.loads(L.lock_path(store).read_text())
        for p in procs:
            p.join(10)
            assert p.exitcode == 0
        winners = [g for g in got if g[0] == "lock"]
        assert len(winners) == 1, f"round {rnd}: {len(winners)} takers hold the lock: {got}"
        assert winners[0][2], "the winner is told it took a stale lock over"
        assert on_disk["token"] == winners[0][1], f"round {rnd}: the file holds another token"
        for g in got:
            if g[0] == "refused":
                assert "in use by another granflow run" in g[1] or "could not take" in g[1], g
        L.lock_path(store).unlink()
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "store.zarr.lock"]
    assert leftovers == [], f"takeover left files beside the store: {leftovers}"
