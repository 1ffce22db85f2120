"""The parts of a run folder: what each must hold, its manifest entry, and their verification.

``parts/manifest/<part>.json`` holds one manifest entry per part (chunk, family, row
count, id range, size, SHA-256), written atomically after the part. One file per part,
not one manifest per folder, because in a multi-process run every process writes its
own parts into a shared folder: with one writer per file no two processes ever touch
the same file, which needs no inter-process lock (``flock`` is not reliable on every
network file system) and no read-modify-write of a shared manifest. :class:`RowCheck`
checks a merged table streaming by: exactly one row per (family, setting, trajectory).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from jaxik.runs._folder import FolderError, atomic_write

MANIFEST = "manifest"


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
    atomic_write(parts_dir / MANIFEST / f"{spec.name}.json", json.dumps(entry, sort_keys=True) + "\n")
    return entry


def _check_part(parts_dir: Path, spec: PartSpec) -> str | None:
    """Why the part of ``spec`` cannot be trusted, or ``None`` if it can."""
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

    Setting ``s`` has trajectories ``0..counts[s]-1`` (default: ``n_trajectories`` each).
    One byte per expected row, so the check of a merge never holds the table itself.
    """

    def __init__(self, families: Iterable[str], n_settings: int, n_trajectories: int,
                 counts: Iterable[int] | None = None):
        self.families = {str(f): i for i, f in enumerate(families)}
        self.n_settings, self.n_trajectories = int(n_settings), int(n_trajectories)
        self.counts = (np.full(self.n_settings, self.n_trajectories, np.int64) if counts is None
                       else np.asarray(list(counts), np.int64))
        # A family's rows in setting order, as the plan lays them out (jaxik.batch.BatchPlan).
        self.offsets = np.concatenate([[0], np.cumsum(self.counts)]).astype(np.int64)
        self.per_family = int(self.offsets[-1])
        self.seen = np.zeros(len(self.families) * self.per_family, np.uint8)

    def add(self, family, setting, trajectory) -> None:
        family = np.asarray(family, dtype=object)
        setting = np.asarray(setting, np.int64)
        trajectory = np.asarray(trajectory, np.int64)
        names = set(family.tolist())
        unknown = names - set(self.families)
        if unknown:
            raise FolderError(f"runs table: unexpected family {sorted(map(str, unknown))[0]!r}; expected {list(self.families)}")
        out = (setting < 0) | (setting >= self.n_settings)
        if np.any(out):
            raise FolderError(f"runs table: setting {int(setting[out][0])} outside [0, {self.n_settings})")
        n = self.counts[setting]
        out = (trajectory < 0) | (trajectory >= n)
        if np.any(out):
            i = int(np.flatnonzero(out)[0])
            raise FolderError(f"runs table: trajectory {int(trajectory[i])} outside [0, {int(n[i])})"
                              + (f" of setting {int(setting[i])}" if not self._equal else ""))
        fam = np.zeros(family.shape, np.int64)
        for name, i in self.families.items():
            fam[family == name] = i
        key = fam * self.per_family + self.offsets[setting] + trajectory
        uniq, counts = np.unique(key, return_counts=True)
        dup = uniq[(counts > 1) | (self.seen[uniq] > 0)]
        if dup.size:
            raise FolderError(f"runs table: row {self._describe(int(dup[0]))} appears more than once")
        self.seen[uniq] = 1

    @property
    def _equal(self) -> bool:
        return bool(np.all(self.counts == self.n_trajectories))

    def _describe(self, key: int) -> str:
        f, rest = divmod(key, self.per_family)
        s = int(np.searchsorted(self.offsets, rest, side="right") - 1)
        return f"(family {list(self.families)[f]!r}, setting {s}, trajectory {rest - int(self.offsets[s])})"

    def finish(self) -> int:
        """The row count, or :class:`FolderError` naming the first missing row."""
        missing = np.flatnonzero(self.seen == 0)
        if missing.size:
            raise FolderError(f"runs table: {missing.size} row(s) missing, e.g. {self._describe(int(missing[0]))}")
        return int(self.seen.size)
