"""One writer per run store: the lock a ``granflow run`` driver holds while it runs.

The lock is the file ``<store>.lock`` beside the store (``runs/<name>/store.zarr.lock``; not
inside it, where zarr would take it for a damaged node), created exclusively, holding JSON::

    {"pid": 4242, "host": "node07", "token": "<random>", "since": "2026-12-17T12:00:00+00:00",
     "started": <the pid's start time, Linux>, "command": "granflow run ..."}

* :func:`acquire` creates it, or stops with :class:`StoreLocked` naming the holder -- a live
  process on this host, or any process on another host (whose liveness cannot be checked
  from here).  The lock of a process that no longer runs on this host (a driver killed with
  SIGKILL, a crash) is stale: it is taken over (by one of several drivers starting at once,
  :func:`_take_over`), and the caller is told so.
* The workers of the run get the token with their task and check :func:`holds` before they
  write (:func:`granflow.runner.task.check_lock`): a worker whose driver is gone (its lock
  released, or taken over by another driver) stops without writing.
* :meth:`RunLock.release` removes the file if it still holds this token.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import socket
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RunLock", "StoreLocked", "acquire", "check_free", "holds", "holder", "lock_path"]


class StoreLocked(ValueError):
    """Another ``granflow run`` holds the store."""


def lock_path(store) -> Path:
    store = Path(store)
    return store.with_name(store.name + ".lock")


def _host() -> str:
    return socket.gethostname()


def _start_time(pid: int):
    """The start time of process ``pid`` (clock ticks since boot, Linux), or None."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return int(fh.read().rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int, started) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass                                   # someone else's process: it exists
    if started is not None:
        now = _start_time(int(pid))
        if now is not None and now != started:
            return False                       # the pid was reused by another process
    return True


def holder(store) -> dict | None:
    """The lock's content (None if there is no lock); ``{"unreadable": True}`` if it cannot
    be parsed (a lock being written)."""
    try:
        return json.loads(lock_path(store).read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {"unreadable": True}


def holds(store, token: str) -> bool:
    """Whether the lock of ``store`` holds ``token`` (is still the driver's that gave it)."""
    h = holder(store)
    return bool(h) and h.get("token") == token


def _describe(h: dict) -> str:
    since = f", since {h['since']}" if h.get("since") else ""
    return f"pid {h.get('pid')} on host {h.get('host')}{since}"


@dataclass
class RunLock:
    store: Path
    token: str
    taken_over: dict | None = None     # the stale lock that was replaced, if any

    @property
    def path(self) -> Path:
        return lock_path(self.store)

    def release(self) -> None:
        if holds(self.store, self.token):
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass


def _refuse(store: Path, h: dict, flag: str) -> None:
    """Raise StoreLocked if the holder ``h`` of the lock may still be running."""
    path = lock_path(store)
    if h.get("unreadable"):
        raise StoreLocked(f"{flag} {store.parent}: the store lock {path} cannot be read; "
                          f"if no granflow run uses this folder, delete that file")
    if h.get("host") == _host() and not _alive(h.get("pid", -1), h.get("started")):
        return                                 # stale: the caller may take it over
    if h.get("host") == _host():
        how = f"wait for it to end or stop it (kill {h.get('pid')})"
    else:
        how = f"wait for it to end; if it no longer runs (its host crashed), delete {path}"
    raise StoreLocked(f"{flag} {store.parent}: its run store is in use by another granflow "
                      f"run ({_describe(h)}); {how}, or use another {flag}")


def _settled_holder(store) -> dict | None:
    """:func:`holder`, waiting up to half a second while the lock cannot be read (a lock
    being written by a granflow older than the atomic :func:`_create`, or by another host
    on a shared file system)."""
    h = holder(store)
    for _ in range(10):
        if not (h and h.get("unreadable")):
            break
        time.sleep(0.05)
        h = holder(store)
    return h


def check_free(store, *, flag: str = "--out") -> dict | None:
    """Raise StoreLocked if another live process holds the lock of ``store`` (reads only);
    returns the content of a stale lock (one :func:`acquire` would take over), else None."""
    store = Path(store)
    h = _settled_holder(store)
    if h is None:
        return None
    _refuse(store, h, flag)
    return h


def _create(path: Path, text: str, token: str) -> bool:
    """Create the lock file ``path`` holding ``text`` if there is none (False if there is).

    Written into a file of its own first and then hard-linked into place, so that the lock
    appears with its content: a driver starting at the same moment never reads an empty lock
    (it used to, between the exclusive create and the write, and refused with "cannot be
    read ... delete that file" -- advice that would break the lock of a live run).  Where
    hard links are not supported, an exclusive create and a write."""
    tmp = path.with_name(f"{path.name}.{token}.new")
    try:
        tmp.write_text(text)
        try:
            os.link(tmp, path)
            return True
        except FileExistsError:
            return False
        except OSError:
            pass                               # no hard links here: the exclusive create
    finally:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    return True


#: a takeover mark older than this is left by a taker that died inside its takeover
BREAK_STALE_S = 10.0


def _take_over(store: Path, stale: dict, text: str, token: str) -> bool:
    """Replace the stale lock ``stale`` at ``path`` by ``text``; False if another taker did.

    Takers serialize on an exclusive mark ``<lock>.break``: under it a taker checks that the
    lock is still the stale one it judged (same token) and replaces it atomically (never
    removed first: a driver's plain exclusive create would slip into the gap).  A
    replace-then-check without the mark let two takers both win when one was delayed between
    reading the stale lock and replacing it (tests/test_lock_takeover.py)."""
    path = lock_path(store)
    mark = path.with_name(path.name + ".break")
    if not _create(mark, token, token):
        try:
            if time.time() - mark.stat().st_mtime > BREAK_STALE_S:
                mark.unlink()                  # its taker died mid-takeover
        except FileNotFoundError:
            pass
        return False
    try:
        now = holder(store)
        if not now or now.get("token") != stale.get("token"):
            return False                       # taken over (or released) meanwhile
        tmp = path.with_name(f"{path.name}.{token}")
        tmp.write_text(text)
        os.replace(tmp, path)
        return True
    finally:
        try:
            mark.unlink()
        except FileNotFoundError:
            pass


def acquire(store, *, flag: str = "--out") -> RunLock:
    """Take the lock of ``store`` for this process (see the module docstring)."""
    store = Path(store)
    path = lock_path(store)
    me = {"pid": os.getpid(), "host": _host(), "token": uuid.uuid4().hex,
          "since": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
          "started": _start_time(os.getpid()), "command": " ".join(sys.argv)[:500]}
    text = json.dumps(me)
    path.parent.mkdir(parents=True, exist_ok=True)
    for attempt in range(20):
        if _create(path, text, me["token"]):
            return RunLock(store, me["token"])
        h = holder(store)
        if h is None:
            continue                           # released meanwhile: try again
        if h.get("unreadable") and attempt < 10:
            time.sleep(0.05)                   # being written right now
            continue
        _refuse(store, h, flag)
        taken = _take_over(store, h, text, me["token"])
        if taken:
            return RunLock(store, me["token"], taken_over=h)
        time.sleep(0.02)                       # another taker is at it: look again
    raise StoreLocked(f"{flag} {store.parent}: could not take the store lock {path} "
                      f"(another granflow run is starting on it)")
