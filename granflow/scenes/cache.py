"""The packing cache: prepared packings on disk, keyed by what makes them.

A prepared packing (sedimentation and compression by the servo, minutes for thousands of
grains) is saved as ``.npz`` under ``$GRANFLOW_CACHE`` (default ``~/.cache/granflow``)
``/packings``, under a key that hashes every parameter and the bytes of the code that makes
it (:func:`source_hash` of the packing module, the engine ``granflow/dem/*.py`` and
``granflow/units.py``: :data:`ENGINE_SOURCES`), so that an edit of the preparation or of the
engine never reuses a packing the edited code would not make.  A packing that several
processes need at once is prepared by one of them, under a lock; the others wait for it and
load it (:func:`cached_packing`).
"""

from __future__ import annotations

import ast
import glob
import hashlib
import os
from pathlib import Path

try:
    import fcntl
except ImportError:  # (not POSIX: no lock, each process prepares its own)
    fcntl = None

#: what the engine's trajectories depend on (package-relative paths, globs allowed), in
#: every packing's cache key
ENGINE_SOURCES = ("dem/*.py", "units.py")


def cache_dir() -> Path:
    """``$GRANFLOW_CACHE`` or ``~/.cache/granflow``."""
    root = os.environ.get("GRANFLOW_CACHE") or os.path.join(Path.home(), ".cache", "granflow")
    return Path(root)


def check_cache_usable() -> None:
    """ValueError (one line naming the folder and the way on) unless packings can be written
    under :func:`cache_dir`: checked before a run starts, so that an unusable cache does not
    fail the first point after the run folder was made."""
    root = cache_dir() / "packings"
    probe = root / f".probe-{os.getpid()}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"the packing cache {root} cannot be written ({exc.strerror or exc}); "
                         f"set GRANFLOW_CACHE to a writable folder") from None


# ---------------------------------------------------------------------- the cache
_SOURCE_HASHES: dict = {}


def _package_root() -> Path:
    return Path(__file__).resolve().parents[1]


def _read_source(path: Path) -> bytes:
    """The bytes of one source file (a test hook: a test may substitute edited bytes)."""
    return path.read_bytes()


def _function_source(data: bytes, name: str) -> bytes:
    """The source lines of the top-level function ``name`` (decorators included)."""
    tree = ast.parse(data)
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == name:
            first = min([node.lineno] + [d.lineno for d in node.decorator_list])
            lines = data.splitlines(keepends=True)
            return b"".join(lines[first - 1:node.end_lineno])
    raise ValueError(f"no function {name!r} in the source")


def source_hash(*parts: str) -> str:
    """SHA-256 (16 hex digits) of the names and bytes of package source files.

    ``parts``: paths relative to the ``granflow`` package, globs allowed (``"dem/*.py"``),
    or ``"path.py::function"`` for the source of one top-level function of that file.
    Computed once per process for each combination."""
    if parts in _SOURCE_HASHES:
        return _SOURCE_HASHES[parts]
    root = _package_root()
    h = hashlib.sha256()
    for part in parts:
        rel, _, func = part.partition("::")
        files = sorted(glob.glob(str(root / rel))) if any(c in rel for c in "*?[") \
            else [str(root / rel)]
        if not files:
            raise FileNotFoundError(f"no source file matches granflow/{rel}")
        for f in files:
            data = _read_source(Path(f))
            if func:
                data = _function_source(data, func)
            h.update(Path(f).relative_to(root).as_posix().encode() + b"::" + func.encode()
                     + b"\0" + data + b"\0")
    out = h.hexdigest()[:16]
    _SOURCE_HASHES[parts] = out
    return out


def _try_load(path: Path, load):
    if not path.exists():
        return None
    try:
        return load(path)
    except Exception:  # a damaged cache file: rebuild it
        return None


def cached_packing(path, load, build, *, cache: bool = True, progress=None):
    """The packing cached at ``path``, or ``build()``'s, saved there.

    ``load(path)``: the packing in the file, or None when it is not the one wanted (a damaged
    file counts as missing).  The preparation runs under an exclusive lock (``fcntl.flock`` on
    ``<path>.lock``, next to the file): of several processes that need the same packing at
    once (the workers of ``granflow run --workers N``), one prepares it and the others wait
    for the lock, then load the file it wrote.  ``cache=False``: ``build()``, nothing read or
    written."""
    if not cache:
        return build()
    path = Path(path)
    pk = _try_load(path, load)
    if pk is not None:
        return pk
    if fcntl is None:
        pk = build()
        pk.save(path)
        return pk
    say = progress or (lambda msg: None)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a+b") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            say(f"waiting for another process to prepare the packing {path.name}")
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            pk = _try_load(path, load)         # prepared while this process waited
            if pk is None:
                pk = build()
                pk.save(path)
            return pk
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
