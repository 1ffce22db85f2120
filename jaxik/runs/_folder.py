"""The output folder's guarantees: a safe name, a usable path, jaxik's marker and one writer.

A run folder holds, besides the products the runner writes:

- ``.jaxik-run``: the marker. ``--force`` replaces only a folder that holds it, so a
  folder jaxik did not write is never changed (not even by a lock file);
- ``.jaxik.lock``: the lock file. An exclusive ``flock`` on it is held for the whole run
  and released by the kernel when the process ends, however it ends (``kill -9``
  included), so a killed run can be resumed at once. The file itself stays: deleting it
  would let a second writer lock a new inode while the first still holds the old one;
- ``parts/``: the parts and their manifest (:mod:`jaxik.runs._parts`).

The run's size is checked before the folder is touched (:mod:`jaxik.runs._size`). Every
refusal is a :class:`FolderError` (a ``ValueError``) whose message names the key or flag
and the value; the CLI prints it and exits 2. This module imports nothing of jaxik (a
test's lock holder loads it alone, by its file path, without JAX).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
from collections.abc import Iterator
from pathlib import Path

MARKER = ".jaxik-run"
LOCK = ".jaxik.lock"
PARTS = "parts"
_MARKER_FORMAT = "jaxik run folder"

# A name becomes one folder under runs/. 100 characters leave room under the 255-byte
# NAME_MAX of common file systems for a timestamp suffix and UTF-8's up to 4 bytes per
# character are checked separately; longer names are unreadable in a listing anyway.
NAME_MAX_CHARS = 100
NAME_MAX_BYTES = 200
# Characters that are path separators or reserved on some file system (Windows, SMB
# shares): a name that holds them would mean something else there, or nothing.
_RESERVED = set('/\\:*?"<>|')
# Trees a run must never write into, whatever the permissions say (root may write /proc).
_SYSTEM_ROOTS = ("/proc", "/sys", "/dev")


class FolderError(ValueError):
    """An output folder (or name, or size) that cannot be used; the message says why."""


class LockedError(FolderError):
    """The folder is being written by another process."""


def atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that no reader ever sees it half-written (temporary
    file, fsync, rename)."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


# ---------------------------------------------------------------- names and paths
def check_name(name, key: str = "name") -> str:
    """``name`` if it is a safe single path component, else :class:`FolderError`."""
    if not isinstance(name, str):
        raise FolderError(f"{key} = {name!r}: must be a string")
    why = None
    if not name:
        why = "must not be empty"
    elif name in (".", ".."):
        why = "must not be '.' or '..'"
    elif any(c in _RESERVED for c in name):
        bad = next(c for c in name if c in _RESERVED)
        why = f"must be a single folder name, without {bad!r} (no / \\ : * ? \" < > |)"
    elif not name.isprintable():
        bad = next(c for c in name if not c.isprintable())
        why = f"must hold only printable characters, found {bad!r}"
    elif len(name) > NAME_MAX_CHARS:
        why = f"must be at most {NAME_MAX_CHARS} characters, got {len(name)}"
    elif name[0] in ".-":
        why = "must not start with '.' (a hidden folder) or '-' (read as an option)"
    elif name != name.strip() or name.endswith("."):
        why = "must not start or end with a space or end with '.'"
    elif len(name.encode("utf-8")) > NAME_MAX_BYTES:  # lone surrogates are not printable: encoding succeeds
        why = f"must be at most {NAME_MAX_BYTES} bytes in UTF-8, got {len(name.encode('utf-8'))}"
    if why:
        raise FolderError(f"{key} = {name!r}: {why}")
    return name


def default_out(name, root="runs", suffix: str = "") -> Path:
    """``root/<name><suffix>``, checked to stay inside ``root`` even through symlinks."""
    check_name(name)
    folder = check_name(f"{name}{suffix}", "name + suffix")
    root = Path(root)
    out = root / folder
    top = root.resolve()
    if out.resolve().parent != top:
        raise FolderError(f"name = {name!r}: {out} resolves to {out.resolve()}, outside {top}")
    return out


def _is_under(path: Path, top: str) -> bool:
    return path == Path(top) or Path(top) in path.parents


def check_out(path, flag: str = "--out") -> Path:
    """The absolute output folder ``path`` if a run can write there, else :class:`FolderError`.

    Refused: an existing file (or anything not a folder), a path under a file, the
    system trees ``/proc``, ``/sys``, ``/dev``, a read-only file system and a folder
    the user may not write.
    """
    if not isinstance(path, (str, os.PathLike)) or not str(path) or "\0" in str(path):
        raise FolderError(f"{flag} {path!r}: must be a non-empty path without NUL bytes")
    p = Path(os.path.abspath(os.fspath(path)))
    real = Path(os.path.realpath(p))
    for top in _SYSTEM_ROOTS:
        if _is_under(p, top) or _is_under(real, top):
            raise FolderError(f"{flag} {path}: inside {top}, a system tree jaxik never writes to")
    try:
        if real.exists() and not real.is_dir():
            raise FolderError(f"{flag} {path}: exists and is not a folder")
        probe = real
        while not probe.exists():
            probe = probe.parent
    except OSError as e:  # e.g. a name too long for the file system
        raise FolderError(f"{flag} {path}: cannot be used ({e.strerror or e})") from None
    if not probe.is_dir():
        raise FolderError(f"{flag} {path}: {probe} is a file, so nothing can be created under it")
    try:
        ro = bool(os.statvfs(probe).f_flag & os.ST_RDONLY)
    except OSError:
        ro = False
    if ro or not os.access(probe, os.W_OK | os.X_OK):
        raise FolderError(f"{flag} {path}: {probe} is not writable{' (read-only file system)' if ro else ''}")
    return p


# ---------------------------------------------------------------- marker and force
def is_jaxik_folder(out) -> bool:
    """Whether ``out`` holds jaxik's marker (a readable one, with jaxik's format)."""
    try:
        meta = json.loads((Path(out) / MARKER).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("format") == _MARKER_FORMAT


def write_marker(out) -> None:
    """Mark ``out`` as written by jaxik (atomically: a half-written marker never exists)."""
    atomic_write(Path(out) / MARKER, json.dumps({"format": _MARKER_FORMAT, "version": 1}) + "\n")


def check_reuse(out, *, force: bool = False, resume: bool = False) -> str:
    """What a run may do with folder ``out``: ``"new"``, ``"replace"`` or ``"resume"``.

    Nothing is changed here. A missing or empty folder is ``"new"``; ``--resume`` and
    ``--force`` need jaxik's marker; any other non-empty folder is refused.
    """
    out = Path(out)
    flag = "--resume" if resume else "--out"
    if force and resume:
        raise FolderError("--force and --resume exclude each other")
    try:
        exists = out.is_dir()
        # A lock file alone is what a run leaves when it dies right after taking the lock.
        empty = not exists or all(p.name == LOCK for p in out.iterdir())
    except OSError as e:
        raise FolderError(f"{flag} {out}: cannot be read ({e.strerror or e})") from None
    if resume:
        if not exists:
            raise FolderError(f"--resume {out}: no such folder")
        if not is_jaxik_folder(out):
            raise FolderError(f"--resume {out}: no {MARKER} marker, not a folder written by jaxik; nothing was changed")
        return "resume"
    if empty:
        return "new"
    if not force:
        raise FolderError(f"{flag} {out}: the folder exists and is not empty; pass --force to replace a jaxik "
                          f"run or --resume {out} to complete it")
    if not is_jaxik_folder(out):
        raise FolderError(f"--force {out}: the folder was not written by jaxik (no {MARKER} marker); "
                          "refusing to replace anything in it, nothing was changed")
    return "replace"


# ---------------------------------------------------------------- the lock
@contextlib.contextmanager
def lock_folder(out) -> Iterator[Path]:
    """Hold an exclusive OS lock on run folder ``out`` (created if needed) for the block.

    A second writer, in this process or another, gets :class:`LockedError` naming the
    folder and the holder's pid. The kernel drops the lock when the holder exits, even
    by ``kill -9``.
    """
    out = Path(out)
    path = out / LOCK
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
    except OSError as e:
        raise FolderError(f"{out}: cannot create the lock file {path} ({e.strerror or e})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FolderError(f"{out}: cannot lock {path} ({e.strerror})") from None
            holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip()
            who = f"pid {holder}" if holder.isdigit() else "a process whose pid is not recorded yet"
            raise LockedError(f"{out}: another jaxik run ({who}) is writing this folder; wait for it to "
                              "finish, or stop it and pass --resume; nothing was changed") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield out
    finally:
        os.close(fd)  # closing the last descriptor releases the flock


@contextlib.contextmanager
def claim_folder(out, *, force: bool = False, resume: bool = False, flag: str = "--out") -> Iterator[str]:
    """The whole claim on a run folder, for the block: checks, lock, marker.

    In order: :func:`check_out` (a usable path), :func:`check_reuse` (before anything is
    created, so a foreign folder is left exactly as it was), :func:`lock_folder`, the
    same check again under the lock (another run may have finished in between), and
    the marker for a new or replaced folder. Yields ``"new"``, ``"replace"`` or
    ``"resume"``; the caller then clears its own outputs (``"replace"``) and writes.
    """
    out = check_out(out, "--resume" if resume else flag)
    check_reuse(out, force=force, resume=resume)
    with lock_folder(out):
        mode = check_reuse(out, force=force, resume=resume)
        if mode != "resume":
            write_marker(out)
        yield mode
