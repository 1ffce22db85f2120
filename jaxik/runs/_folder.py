"""The output folder's guarantees: a safe name, a usable path, jaxik's marker and one writer.

A run folder holds, besides the products the runner writes:

- ``.jaxik-run``: the marker. ``--force`` replaces only a folder that holds it, so a
  folder jaxik did not write is never changed (not even by a lock file);
- ``.jaxik.lock``: the lock file. An exclusive ``flock`` on it is held for the whole run
  and released by the kernel when the process ends, however it ends (``kill -9``
  included), so a killed run can be resumed at once. The file itself stays: deleting it
  would let a second writer lock a new inode while the first still holds the old one;
- ``parts/``: the parts and their manifest (:mod:`jaxik.runs._parts`);
- ``inputs/``: a copy of the files a ``file`` family read (``inputs/<k>/<name>`` and the list
  ``inputs/files.json``), so the folder's own ``sweep.toml`` reads the same paths wherever
  the originals go (:func:`input_copies`; docs/paths.md).

jaxik never follows a symbolic link inside a run folder to write or delete: every name
it writes or removes there (:data:`FOLDER_FILES`, the marker, the lock, and everything
under :data:`FOLDERS`) is checked by :func:`check_no_links` before anything is changed,
and the files it writes itself are opened with ``O_NOFOLLOW`` (:func:`write_file`,
:func:`atomic_write`, the lock), so a planted link is refused in one line naming it.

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


# Every file a run may write into its folder besides parts/ (and figures/, which the
# report owns): --force removes exactly these, never anything else a jaxik folder holds
# (the Output contract, jaxik/runs/_outputs.py, re-exports them).
FOLDER_FILES = ("runs.parquet", "runs.parquet.tmp", "summary.csv", "summary.parquet", "recording.rrd",
                "report.html", "report.md", "sweep.toml", "meta.json", "meta.tmp")
# The key of runs.parquet's schema metadata holding its sweep's fingerprint.
FINGERPRINT_KEY = b"jaxik_fingerprint"
# The copies of a file family's path files (:func:`write_inputs`).
INPUTS = "inputs"
_INPUTS_LIST = "files.json"
# The folders jaxik writes in a run folder: the parts, the report's figures, inspect's recordings,
# the path files' copies.
FOLDERS = (PARTS, "figures", "inspect", INPUTS)
_NOFOLLOW = os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
# The longest file name of common file systems (bytes), where pathconf cannot say.
_NAME_MAX = 255


class FolderError(ValueError):
    """An output folder (or name, or size) that cannot be used; the message says why."""


class LockedError(FolderError):
    """The folder is being written by another process."""


def link_error(path: Path) -> FolderError:
    """The refusal of a symbolic link at ``path`` inside a run folder."""
    try:
        target = f" (to {os.readlink(path)})"
    except OSError:
        target = ""
    return FolderError(f"{path}: is a symbolic link{target}; jaxik never writes or deletes through a link inside "
                       "a run folder: remove the link or choose another folder; nothing was changed")


def _open_new(path: Path) -> int:
    """``path`` opened for writing, truncated, never through a link (:func:`link_error`);
    an ``OSError`` names the path."""
    try:
        return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | _NOFOLLOW, 0o644)
    except OSError as e:
        if e.errno == errno.ELOOP and os.path.islink(path):
            raise link_error(path) from None
        raise OSError(e.errno, e.strerror, str(path)) from None


def write_file(path, data: bytes | str, *, sync: bool = False) -> None:
    """Write ``data`` (text as UTF-8) to ``path``: a link there is refused, never followed
    (:func:`link_error`), and an ``OSError`` (a full disk) names the path."""
    path = Path(path)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    fd = _open_new(path)
    try:
        _write_all(fd, raw, sync)
    except OSError as e:
        raise OSError(e.errno, e.strerror, str(path)) from None
    finally:
        os.close(fd)


def _write_all(fd: int, raw: bytes, sync: bool) -> None:
    view = memoryview(raw)
    while view:
        view = view[os.write(fd, view):]
    if sync:
        os.fsync(fd)


def atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that no reader ever sees it half-written (temporary
    file, fsync, rename; neither is written through a link)."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    write_file(tmp, text, sync=True)
    os.replace(tmp, path)  # replaces a link at path itself, never its target


def check_no_links(out, files=None, folders=FOLDERS) -> None:
    """Refuse (:func:`link_error`) a symbolic link at any name jaxik writes or deletes in
    folder ``out``: ``files`` (default :data:`FOLDER_FILES`, the marker and the lock),
    ``folders`` and everything under them. Checked before anything is changed."""
    out = Path(out)
    files = (*FOLDER_FILES, MARKER, LOCK) if files is None else tuple(files)
    try:
        for name in (*files, *folders):
            if os.path.islink(out / name):
                raise link_error(out / name)
        for name in folders:
            if not (out / name).is_dir():
                continue
            for root, dirs, names in os.walk(out / name):  # never follows a link (followlinks=False)
                for n in (*dirs, *names):
                    if os.path.islink(os.path.join(root, n)):
                        raise link_error(Path(root) / n)
    except OSError as e:
        raise FolderError(f"{out}: cannot be read ({e.strerror or e})") from None


# ---------------------------------------------------------------- the path files' copies
def write_inputs(out, files: list[tuple[str, bytes]]) -> None:
    """Copy a file family's path files, ``(name, bytes)`` in the family's order, into
    ``out/inputs/<k>/<name>``, and their list into ``inputs/files.json``; nothing when none."""
    if not files:
        return
    top = Path(out) / INPUTS
    top.mkdir(exist_ok=True)
    names = []
    for k, (name, raw) in enumerate(files):
        (top / str(k)).mkdir(exist_ok=True)
        write_file(top / str(k) / name, raw)
        names.append(f"{k}/{name}")
    write_file(top / _INPUTS_LIST, json.dumps({"files": names}, indent=1))


def input_copies(sweep_file) -> list[str] | None:
    """The copies a run folder holds of its file family's path files (absolute, in order)
    when ``sweep_file`` is a run folder's own ``sweep.toml`` (beside jaxik's marker and an
    ``inputs/files.json``), else None: the folder's sweep then reads the paths it was run on."""
    p = Path(sweep_file)
    listing = p.parent / INPUTS / _INPUTS_LIST
    if p.name != "sweep.toml" or not (p.parent / MARKER).is_file() or not listing.is_file():
        return None
    try:
        names = json.loads(listing.read_text(encoding="utf-8"))["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        return None
    return [str((p.parent / INPUTS / n).absolute()) for n in names]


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
    # The folder no flag named: a refusal says so, and how to choose another (--out).
    check_out(out, "the default output folder")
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
            via = "" if _is_under(p, top) else f"resolves to {real}, "
            raise FolderError(f"{flag} {path}: {via}inside {top}, a system tree jaxik never writes to")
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


def check_out_file(path, flag: str = "--out") -> Path:
    """The absolute path of a new file a command may write (inspect's ``.rrd``), else
    :class:`FolderError`: a folder or a link there, a name longer than the file system
    takes, the system trees, and a parent folder :func:`check_out` refuses. Checked
    before anything is computed."""
    if not isinstance(path, (str, os.PathLike)) or not str(path) or "\0" in str(path):
        raise FolderError(f"{flag} {path!r}: must be a non-empty path without NUL bytes")
    p = Path(os.path.abspath(os.fspath(path)))
    probe = p.parent
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        longest = os.pathconf(probe, "PC_NAME_MAX")
    except (OSError, ValueError):
        longest = _NAME_MAX
    for part in p.parts[1:]:
        if len(os.fsencode(part)) > longest:
            raise FolderError(f"{flag} {path}: the name {part[:40]!r}... is {len(os.fsencode(part))} bytes, more than "
                              f"the {longest} a file name may have here")
    check_out(p.parent, flag)  # the system trees, a file in the way, a read-only or foreign folder
    real = Path(os.path.realpath(p))
    for top in _SYSTEM_ROOTS:
        if _is_under(real, top):
            raise FolderError(f"{flag} {path}: resolves to {real}, inside {top}, a system tree jaxik never writes to")
    if os.path.islink(p):
        raise FolderError(f"{flag} {path}: is a symbolic link (to {os.readlink(p)}); jaxik never writes through a "
                          "link: remove it or choose another file")
    if p.is_dir():
        raise FolderError(f"{flag} {path}: is a folder; give the file to write (e.g. {p / 'row.rrd'})")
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


def is_resumable(out) -> bool:
    """Whether jaxik folder ``out`` got as far as computing: its ``meta.json`` and ``parts/``
    (a run that died before them left only its marker and lock: start it again)."""
    return (Path(out) / "meta.json").is_file() and (Path(out) / PARTS).is_dir()


def next_step(out, full: bool = True) -> str:
    """What completes the run in folder ``out`` after a failure (``full``: a full disk):
    ``--resume`` once the run got as far as computing, else starting it again."""
    fix = "free space" if full else "fix that"
    if is_jaxik_folder(out) and is_resumable(out):
        return f"the rows computed so far are kept: {fix}, then --resume {out} completes the run"
    if is_jaxik_folder(out):
        return f"nothing was computed: {fix}, then --out {out} --force starts it again"
    return f"nothing was computed: {fix}, then run the same command again"


def check_reuse(out, *, force: bool = False, resume: bool = False) -> str:
    """What a run may do with folder ``out``: ``"new"``, ``"replace"`` or ``"resume"``.

    Nothing is changed here. A missing or empty folder is ``"new"``; ``--resume`` and
    ``--force`` need jaxik's marker; any other non-empty folder is refused, and so is a
    symbolic link at any name a run writes or deletes (:func:`check_no_links`).
    """
    out = Path(out)
    flag = "--resume" if resume else "--out"
    if force and resume:
        raise FolderError("--force and --resume exclude each other")
    try:
        exists = out.is_dir()
        if exists:
            check_no_links(out)  # a lock-file link alone is no empty folder: it is refused here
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
        if not is_jaxik_folder(out):
            raise FolderError(f"{flag} {out}: the folder exists and is not empty, and was not written by jaxik (no "
                              f"{MARKER} marker): choose another folder (pass --force only to replace a jaxik run)")
        if not is_resumable(out):
            raise FolderError(f"{flag} {out}: the folder exists and is not empty; pass --force to start this jaxik "
                              "run again (it holds no meta.json and parts/: the run never started computing, so "
                              "there is nothing to resume)")
        raise FolderError(f"{flag} {out}: the folder exists and is not empty; pass --force to replace this jaxik "
                          f"run or --resume {out} to complete it")
    if not is_jaxik_folder(out):
        raise FolderError(f"--force {out}: the folder was not written by jaxik (no {MARKER} marker); "
                          "refusing to replace anything in it, nothing was changed")
    return "replace"


# ---------------------------------------------------------------- the lock
@contextlib.contextmanager
def lock_folder(out, again: str = "run the same command again") -> Iterator[Path]:
    """Hold an exclusive OS lock on run folder ``out`` (created if needed) for the block.

    A second writer, in this process or another, gets :class:`LockedError` naming the
    folder and the holder's pid. The kernel drops the lock when the holder exits, even
    by ``kill -9``. A link at the lock file is refused (never followed); a lock that
    cannot be written (a full disk) is a :class:`FolderError` naming it and saying what
    to do then (``again``).
    """
    out = Path(out)
    path = out / LOCK
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | _NOFOLLOW, 0o644)
    except OSError as e:
        if e.errno == errno.ELOOP and os.path.islink(path):
            raise link_error(path) from None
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
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as e:
            raise FolderError(f"{path}: cannot write the lock file ({e.strerror or e}); nothing was computed: "
                              f"free space, then {again}") from None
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
    first = check_reuse(out, force=force, resume=resume)
    again = {"resume": f"--resume {out} completes the run", "replace": f"--out {out} --force starts it again"}.get(
        first, "run the same command again")
    with lock_folder(out, again):
        mode = check_reuse(out, force=force, resume=resume)
        if mode != "resume":
            write_marker(out)
        yield mode
