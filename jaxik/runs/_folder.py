"""The output folder's guarantees: a safe name, one writer, jaxik's marker, verified parts, a size check.

A run folder holds, besides the products the runner writes:

- ``.jaxik-run``: the marker. ``--force`` replaces only a folder that holds it, so a
  folder jaxik did not write is never changed (not even by a lock file);
- ``.jaxik.lock``: the lock file. An exclusive ``flock`` on it is held for the whole run
  and released by the kernel when the process ends, however it ends (``kill -9``
  included), so a killed run can be resumed at once. The file itself stays: deleting it
  would let a second writer lock a new inode while the first still holds the old one;
- ``parts/manifest/<part>.json``: one manifest entry per part (chunk, family, row count,
  id range, size, SHA-256), written atomically after the part. One file per part, not
  one manifest per folder, because in a multi-process run every process writes its own
  parts into a shared folder: with one writer per file no two processes ever touch the
  same file, which needs no inter-process lock (``flock`` is not reliable on every
  network file system) and no read-modify-write of a shared manifest.

Every refusal is a :class:`FolderError` (a ``ValueError``) whose message names the
key or flag and the value; the CLI prints it and exits 2.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MARKER = ".jaxik-run"
LOCK = ".jaxik.lock"
PARTS = "parts"
MANIFEST = "manifest"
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


class SizeError(FolderError):
    """The run's plan is too large for the limit (free memory or ``--max-rows``)."""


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
    _atomic_write(Path(out) / MARKER, json.dumps({"format": _MARKER_FORMAT, "version": 1}) + "\n")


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


# ---------------------------------------------------------------- the parts manifest
@dataclass(frozen=True)
class PartSpec:
    """What a part must hold: chunk ``chunk`` of family ``family``, rows ``first..last``."""

    name: str
    family: str
    chunk: int
    first: int
    last: int

    @property
    def rows(self) -> int:
        return self.last - self.first + 1


def expected_parts(families: Iterable[str], n_rows: int, chunk_size: int) -> list[PartSpec]:
    """The parts of a plan: chunk ``c`` of every family holds rows ``[c·chunk, (c+1)·chunk)``."""
    n_chunks = math.ceil(n_rows / chunk_size)
    return [PartSpec(f"{fam}-{c:05d}.parquet", fam, c, c * chunk_size, min((c + 1) * chunk_size, n_rows) - 1)
            for fam in families for c in range(n_chunks)]


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def record_part(parts_dir, spec: PartSpec) -> dict:
    """Record the finished part ``parts_dir/spec.name`` in the manifest; returns the entry.

    Call it after the part file is in place (renamed from its temporary name): a part
    without an entry is recomputed on resume, an entry without its part is "missing".
    """
    parts_dir = Path(parts_dir)
    path = parts_dir / spec.name
    entry = {"part": spec.name, "family": spec.family, "chunk": spec.chunk, "rows": spec.rows,
             "first": spec.first, "last": spec.last, "bytes": path.stat().st_size, "sha256": file_sha256(path)}
    (parts_dir / MANIFEST).mkdir(exist_ok=True)
    _atomic_write(parts_dir / MANIFEST / f"{spec.name}.json", json.dumps(entry, sort_keys=True) + "\n")
    return entry


def _check_part(parts_dir: Path, spec: PartSpec) -> str | None:
    """Why the part of ``spec`` cannot be trusted, or ``None`` if it can."""
    import pyarrow.parquet as pq

    path = parts_dir / spec.name
    if not path.is_file():
        return "missing"
    size = path.stat().st_size
    if size == 0:
        return "empty file"
    try:
        entry = json.loads((parts_dir / MANIFEST / f"{spec.name}.json").read_text())
    except OSError:
        return "not in the manifest (written before it, or interrupted before it was recorded)"
    except ValueError:
        return "unreadable manifest entry"
    want = {"part": spec.name, "family": spec.family, "chunk": spec.chunk, "rows": spec.rows,
            "first": spec.first, "last": spec.last}
    got = {k: entry.get(k) if isinstance(entry, dict) else None for k in want}
    if got != want:
        diff = ", ".join(f"{k} {got[k]!r} (expected {v!r})" for k, v in want.items() if got[k] != v)
        return f"manifest entry does not match the plan: {diff}"
    if size != entry.get("bytes"):
        return f"truncated or replaced: {size} bytes, the manifest recorded {entry.get('bytes')}"
    if file_sha256(path) != entry.get("sha256"):
        return "content hash differs from the manifest (changed or copied)"
    try:
        table = pq.read_table(path, columns=["row", "family"])
    except Exception as e:  # noqa: BLE001 - any reader failure means the part is unusable
        return f"unreadable parquet ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
    rows = table.column("row").to_numpy()
    if rows.size != spec.rows or not np.array_equal(rows, np.arange(spec.first, spec.last + 1)):
        lo, hi = (int(rows.min()), int(rows.max())) if rows.size else (None, None)
        return f"holds {rows.size} rows with ids {lo}..{hi}, expected ids {spec.first}..{spec.last} once each"
    fams = set(table.column("family").to_pylist())
    if fams != {spec.family}:
        return f"holds family {sorted(map(str, fams))}, expected {spec.family!r}"
    return None


def verify_parts(parts_dir, specs: Iterable[PartSpec]) -> tuple[list[PartSpec], list[tuple[PartSpec, str]]]:
    """Check every expected part against the manifest and its own content.

    Returns ``(good, bad)``; ``bad`` pairs each untrusted part with the reason (missing,
    empty, truncated, hash mismatch, unreadable, wrong or duplicated ids, wrong family).
    The caller recomputes the bad ones (deleting the file and its entry first) and warns
    naming them.
    """
    parts_dir = Path(parts_dir)
    good, bad = [], []
    for spec in specs:
        why = _check_part(parts_dir, spec)
        (good.append(spec) if why is None else bad.append((spec, why)))
    return good, bad


def forget_part(parts_dir, spec: PartSpec) -> None:
    """Remove a part and its manifest entry (before recomputing it)."""
    parts_dir = Path(parts_dir)
    (parts_dir / MANIFEST / f"{spec.name}.json").unlink(missing_ok=True)
    (parts_dir / spec.name).unlink(missing_ok=True)


class RowCheck:
    """Counts the rows of a table as it streams by: exactly one per (family, setting, trajectory).

    One byte per expected row, so the check of a merge never holds the table itself.
    """

    def __init__(self, families: Iterable[str], n_settings: int, n_trajectories: int):
        self.families = {str(f): i for i, f in enumerate(families)}
        self.n_settings, self.n_trajectories = int(n_settings), int(n_trajectories)
        self.seen = np.zeros(len(self.families) * self.n_settings * self.n_trajectories, np.uint8)

    def add(self, family, setting, trajectory) -> None:
        family = np.asarray(family, dtype=object)
        setting = np.asarray(setting, np.int64)
        trajectory = np.asarray(trajectory, np.int64)
        names = set(family.tolist())
        unknown = names - set(self.families)
        if unknown:
            raise FolderError(f"runs table: unexpected family {sorted(map(str, unknown))[0]!r}; expected {list(self.families)}")
        for what, v, n in (("setting", setting, self.n_settings), ("trajectory", trajectory, self.n_trajectories)):
            out = (v < 0) | (v >= n)
            if np.any(out):
                raise FolderError(f"runs table: {what} {int(v[out][0])} outside [0, {n})")
        fam = np.zeros(family.shape, np.int64)
        for name, i in self.families.items():
            fam[family == name] = i
        key = (fam * self.n_settings + setting) * self.n_trajectories + trajectory
        uniq, counts = np.unique(key, return_counts=True)
        dup = uniq[(counts > 1) | (self.seen[uniq] > 0)]
        if dup.size:
            raise FolderError(f"runs table: row {self._describe(int(dup[0]))} appears more than once")
        self.seen[uniq] = 1

    def _describe(self, key: int) -> str:
        f, rest = divmod(key, self.n_settings * self.n_trajectories)
        s, t = divmod(rest, self.n_trajectories)
        return f"(family {list(self.families)[f]!r}, setting {s}, trajectory {t})"

    def finish(self) -> int:
        """The row count, or :class:`FolderError` naming the first missing row."""
        missing = np.flatnonzero(self.seen == 0)
        if missing.size:
            raise FolderError(f"runs table: {missing.size} row(s) missing, e.g. {self._describe(int(missing[0]))}")
        return int(self.seen.size)


def check_unique_rows(table, families: Iterable[str], n_settings: int, n_trajectories: int) -> int:
    """That ``table`` (a DataFrame, Arrow table or mapping of columns ``family``, ``setting``,
    ``trajectory``) holds exactly one row per (family, setting, trajectory); returns the count."""
    col = (lambda k: table.column(k).to_numpy(zero_copy_only=False)) if hasattr(table, "column") else (lambda k: np.asarray(table[k]))
    check = RowCheck(families, n_settings, n_trajectories)
    check.add(col("family"), col("setting"), col("trajectory"))
    return check.finish()


# ---------------------------------------------------------------- size estimate and limit
# Measured by benchmarks/bench_scaling.py (docs/performance.md): a run peaks near
# 370-600 MB while computing chunks of 4096 rows, and loading the table at the end adds
# ~0.7 KB per row (460 MB at 10^5 rows, 1.1 GB at 10^6). A setting costs a Python dict
# and ~45 stacked numbers: SETTING_BYTES is measured by tests/test_folder.py.
BASE_BYTES = 600 * 2**20
ROW_BYTES = 1024
SETTING_BYTES = 4096
# Trajectory-steps per second on the 2-core development CPU (docs/performance.md).
STEPS_PER_S = {"float32": 2.66e6, "float64": 0.71e6}
# Trajectory ids and setting indices enter the kernel as int32.
MAX_IDS = 2**31 - 1


@dataclass(frozen=True)
class Estimate:
    """A run's size from its plan, before anything is allocated."""

    rows: int  # (family, setting, trajectory) rows
    settings: int
    steps: int
    dtype: str
    memory_bytes: int  # peak, at the end of the run when the table is loaded
    seconds: float  # compute time at STEPS_PER_S

    def describe(self) -> str:
        return (f"{self.rows:,} rows ({self.settings:,} settings) × {self.steps:,} steps, {self.dtype}: "
                f"~{_bytes(self.memory_bytes)} of memory, ~{_duration(self.seconds)} at "
                f"{STEPS_PER_S.get(self.dtype, STEPS_PER_S['float64']) / 1e6:.2f} M steps/s")


def _bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if n < 1024 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PB"


def _duration(s: float) -> str:
    for unit, size in (("years", 365 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if s >= size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.3g} s"


def estimate(n_trajectories: int, n_settings: int, steps: int, dtype: str = "float32", *,
             n_families: int = 1) -> Estimate:
    """Rows, memory and time of a run from its plan (plain integer arithmetic, no arrays)."""
    rows = int(n_trajectories) * int(n_settings) * int(n_families)
    memory = BASE_BYTES + rows * ROW_BYTES + int(n_settings) * SETTING_BYTES
    rate = STEPS_PER_S.get(dtype, STEPS_PER_S["float64"])
    return Estimate(rows, int(n_settings), int(steps), dtype, memory, rows * int(steps) / rate)


def available_memory() -> int | None:
    """Bytes of memory available to a new run (``MemAvailable``), or ``None`` if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_size(est: Estimate, *, max_rows: int | None = None, memory: int | None = None,
               n_trajectories: int | None = None) -> Estimate:
    """``est`` if the run fits, else :class:`SizeError` saying the estimate and the limit.

    The limit is ``max_rows`` when given (``--max-rows``, which the user can raise),
    else 80 % of ``memory`` (default: the machine's available memory).
    """
    if n_trajectories is not None and n_trajectories > MAX_IDS:
        raise SizeError(f"trajectories = {n_trajectories:,}: at most {MAX_IDS:,} per setting (ids are int32)")
    if est.settings > MAX_IDS:
        raise SizeError(f"settings: {est.settings:,}: at most {MAX_IDS:,} (indices are int32)")
    if max_rows is not None:
        if est.rows > max_rows:
            raise SizeError(f"the run is too large for --max-rows {max_rows:,}: {est.describe()}; "
                            "raise --max-rows or make the sweep smaller")
        return est
    memory = available_memory() if memory is None else memory
    if memory is not None and est.memory_bytes > 0.8 * memory:
        raise SizeError(f"the run is too large for this machine ({_bytes(memory)} available): {est.describe()}; "
                        "make the sweep smaller, or pass --max-rows to set the limit yourself")
    return est


def count_settings(doc: Mapping) -> int:
    """The number of settings a parsed sweep document expands to, without expanding it.

    Reads only the shapes (lengths of grid lists, ``count`` of random axes) of the
    top-level or ``[[group]]`` tables; values are validated later by the parser. Call it
    right after ``tomllib.loads`` and refuse before any axis is drawn or multiplied.
    """
    def group_count(g) -> int:
        if not isinstance(g, Mapping):
            return 1
        n = 1
        grid = g.get("grid", {})
        if isinstance(grid, Mapping):
            for v in grid.values():
                n *= len(v) if isinstance(v, list) else 1
        rand = g.get("random", {})
        if isinstance(rand, Mapping):
            for spec in rand.values():
                c = spec.get("count", 1) if isinstance(spec, Mapping) else 1
                n *= c if isinstance(c, int) and not isinstance(c, bool) and c > 0 else 1
        return n

    groups = doc.get("group")
    if isinstance(groups, list):
        return sum(group_count(g) for g in groups)
    return group_count(doc)

